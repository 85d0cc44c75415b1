// Conversions between Python (NumPy arrays, dicts, keyword arguments) and the bench's C++ types,
// for the module `mscs_twin._core` (module.cpp). Images are RGB on the Python side and OpenCV's
// BGR in C++; points are mm; transforms are 4 x 4 (mm). Each refusal is an InputError naming the
// argument.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <Eigen/Geometry>  // before OpenCV's Eigen header
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "nlohmann/json.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::python {

namespace py = pybind11;

// A NumPy view of a cv::Mat that keeps the Mat's buffer alive (no copy): H x W, or H x W x C.
template <typename T>
py::array MatArray(const cv::Mat& m, bool writable = false) {
  if (m.empty()) return py::array_t<T>(std::vector<py::ssize_t>{0, 0});
  auto* keep = new cv::Mat(m);
  py::capsule owner(keep, [](void* p) { delete static_cast<cv::Mat*>(p); });
  std::vector<py::ssize_t> shape{m.rows, m.cols};
  std::vector<py::ssize_t> strides{static_cast<py::ssize_t>(m.step[0]),
                                   static_cast<py::ssize_t>(m.elemSize())};
  if (m.channels() > 1) {
    shape.push_back(m.channels());
    strides.push_back(static_cast<py::ssize_t>(m.elemSize1()));
  }
  py::array a = py::array_t<T>(shape, strides, reinterpret_cast<const T*>(keep->data), owner);
  // Read-only where the scores compare with these buffers (copy to change them).
  if (!writable) a.attr("setflags")(py::arg("write") = false);
  return a;
}

// `set={"key.path": value}` as the CLI's --set strings; bools as true/false (YAML).
std::vector<std::string> Overrides(const py::object& set);
py::array Matrix4(const Eigen::Isometry3d& t);
// A 2-D float estimate as CV_32F (a copy when it is float64 or not C-contiguous).
cv::Mat FloatImage(const py::array& a, const char* what);
// An 8-bit image, H x W (grey) or H x W x 3 (RGB), as OpenCV's BGR or grey (a copy).
cv::Mat Image8(const py::array& a, const char* what);
// H x W uint8 class ids as CV_8U (a copy).
cv::Mat Labels8(const py::object& o, const char* what);
// SgbmOptions from keyword arguments named as its fields; an unknown name is refused.
pipeline::SgbmOptions Sgbm(const py::kwargs& kw);
// The score's figures as `mscs-twin score` writes them (the same JSON, so the same digits).
py::object JsonToPython(const nlohmann::json& j);
// A 4 x 4 rigid transform from Python (any float array-like); refused unless it is one.
Eigen::Isometry3d Transform(const py::object& o, const char* what);
// A cloud as Python sees it: {"points": N x 3 float32 (mm), "colors": N x 3 uint8 RGB, "labels":
// N uint8 class ids (only when the cloud has them)}.
py::dict CloudToPython(const io::ColoredCloud& c);
io::ColoredCloud CloudFromPython(const py::object& o, const std::string& what);
// Keyword arguments as a command's flags: name_with_underscores=value gives --name-with-
// underscores value; True gives the bare flag, False leaves it out, a list or tuple its values.
std::vector<std::string> Flags(const py::kwargs& kw);
// RGB for Python from OpenCV's BGR (grey and other channel counts as they are).
py::array Rgb(const cv::Mat& bgr, bool writable = false);

}  // namespace twin::python
