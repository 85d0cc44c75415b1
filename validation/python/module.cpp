// The bench from Python (package mscs_twin, module _core): scenes, frames as NumPy arrays.
// Frames and units as the C++ API (validation/api/bench.hpp, DESIGN.md): images are the rig's
// views, depth is z in each camera's frame (mm), disparity x_left - x_right (px) of the left
// view's pixels, poses are 4x4 cam_left_from_<object> (mm).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <variant>
#include <vector>

#include "nlohmann/json.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "validation/api/bench.hpp"
#include "validation/score/score.hpp"

namespace py = pybind11;

namespace {

using twin::bench::Bench;

// `set={"key.path": value}` as the CLI's --set strings; bools as true/false (YAML).
std::vector<std::string> Overrides(const py::object& set) {
  std::vector<std::string> out;
  if (set.is_none()) return out;
  if (!py::isinstance<py::dict>(set)) throw twin::InputError("set: expected a dict of key: value");
  for (const auto& [k, v] : set.cast<py::dict>()) {
    std::string value;
    if (py::isinstance<py::bool_>(v)) {
      value = v.cast<bool>() ? "true" : "false";
    } else {
      value = py::str(v).cast<std::string>();
    }
    out.push_back(py::str(k).cast<std::string>() + "=" + value);
  }
  return out;
}

// A NumPy view of a cv::Mat that keeps the Mat's buffer alive (no copy): H x W, or H x W x C.
template <typename T>
py::array MatArray(const cv::Mat& m) {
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
  // Read-only: the scores compare with these buffers (copy to change them).
  a.attr("setflags")(py::arg("write") = false);
  return a;
}

py::array Matrix4(const Eigen::Isometry3d& t) {
  py::array_t<double> a({4, 4});
  auto r = a.mutable_unchecked<2>();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) r(i, j) = t.matrix()(i, j);
  return a;
}

py::dict Camera(const twin::sim::Intrinsics& in) {
  py::array_t<double> k({3, 3});
  auto r = k.mutable_unchecked<2>();
  const Eigen::Matrix3d km = in.K();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r(i, j) = km(i, j);
  const auto d = in.distortion.ToOpenCv();
  py::dict c;
  c["K"] = k;
  c["dist"] = py::array_t<double>(5, d.data());
  c["size"] = py::make_tuple(in.width_px, in.height_px);
  return c;
}

// A rendered frame: the arrays own (share) the C++ buffers, so a Frame outlives its Bench.
struct PyFrame {
  int index = 0;
  py::array left, right, depth_left, depth_right, disparity, vparallax, normals, normals_right,
      labels_left, labels_right;
  py::dict cameras, poses;
  // What the scores compare with, made on first use (a render need not pay for it).
  std::shared_ptr<const Bench> bench;
  std::shared_ptr<const twin::sim::Frame> frame;
  mutable std::shared_ptr<const twin::validation::FrameTruth> truth;
  const twin::validation::FrameTruth& Truth() const {
    if (!truth) truth = std::make_shared<const twin::validation::FrameTruth>(bench->Truth(*frame));
    return *truth;
  }
};

PyFrame ToPython(const Bench& bench, twin::sim::Frame f) {
  PyFrame p;
  p.index = f.index;
  p.bench = std::make_shared<const Bench>(bench);
  // RGB for Python (the renderer keeps OpenCV's BGR): one conversion into the array's buffer.
  cv::Mat rgb[2];
  for (int s = 0; s < 2; ++s) cv::cvtColor(f.camera[s].rgb, rgb[s], cv::COLOR_BGR2RGB);
  p.left = MatArray<uint8_t>(rgb[0]);
  p.right = MatArray<uint8_t>(rgb[1]);
  p.depth_left = MatArray<float>(f.left().depth_mm);
  p.depth_right = MatArray<float>(f.right().depth_mm);
  p.disparity = MatArray<float>(f.disparity_left);
  p.vparallax = MatArray<float>(f.vparallax_left);
  p.normals = MatArray<float>(f.left().normals);
  p.normals_right = MatArray<float>(f.right().normals);
  p.labels_left = MatArray<uint8_t>(f.left().labels);
  p.labels_right = MatArray<uint8_t>(f.right().labels);
  const twin::sim::StereoRig& rig = bench.rig();
  p.cameras["left"] = Camera(rig.intrinsics(twin::sim::Side::kLeft));
  p.cameras["right"] = Camera(rig.intrinsics(twin::sim::Side::kRight));
  p.cameras["right_from_left"] = Matrix4(rig.right_from_left());
  const auto& objects = bench.scene().objects;
  for (size_t i = 0; i < objects.size() && i < f.cam_left_from_object.size(); ++i)
    p.poses[py::str(objects[i].name)] = Matrix4(f.cam_left_from_object[i]);
  p.frame = std::make_shared<const twin::sim::Frame>(std::move(f));
  return p;
}

// A 2-D float estimate as CV_32F (a copy when it is float64 or not C-contiguous); anything else
// is refused naming the argument.
cv::Mat FloatImage(const py::array& a, const char* what) {
  if (a.dtype().kind() != 'f')
    throw twin::InputError(std::string(what) + ": expected a float array, got dtype " +
                           py::str(a.dtype()).cast<std::string>());
  if (a.ndim() != 2)
    throw twin::InputError(std::string(what) + ": expected an H x W array, got " +
                           std::to_string(a.ndim()) + " dimensions");
  const auto f = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(a);
  return cv::Mat(static_cast<int>(f.shape(0)), static_cast<int>(f.shape(1)), CV_32F,
                 const_cast<float*>(f.data()))
      .clone();
}

// An 8-bit image, H x W (grey) or H x W x 3 (RGB), as OpenCV's BGR or grey (a copy).
cv::Mat Image8(const py::array& a, const char* what) {
  if (a.dtype().kind() != 'u' || a.itemsize() != 1)
    throw twin::InputError(std::string(what) + ": expected a uint8 image, got dtype " +
                           py::str(a.dtype()).cast<std::string>());
  if (!(a.ndim() == 2 || (a.ndim() == 3 && a.shape(2) == 3)))
    throw twin::InputError(std::string(what) + ": expected H x W (grey) or H x W x 3 (RGB)");
  const auto c = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>::ensure(a);
  const cv::Mat view(static_cast<int>(c.shape(0)), static_cast<int>(c.shape(1)),
                     a.ndim() == 2 ? CV_8U : CV_8UC3, const_cast<uint8_t*>(c.data()));
  cv::Mat out;
  if (a.ndim() == 2) {
    out = view.clone();
  } else {
    cv::cvtColor(view, out, cv::COLOR_RGB2BGR);
  }
  return out;
}

// SgbmOptions from keyword arguments named as its fields; an unknown name is refused.
twin::pipeline::SgbmOptions Sgbm(const py::kwargs& kw) {
  using O = twin::pipeline::SgbmOptions;
  using Field = std::variant<int O::*, double O::*, bool O::*, std::string O::*>;
  static const std::map<std::string, Field> fields = {
      {"min_disparity", &O::min_disparity},
      {"num_disparities", &O::num_disparities},
      {"block_size", &O::block_size},
      {"p1", &O::p1},
      {"p2", &O::p2},
      {"uniqueness_ratio", &O::uniqueness_ratio},
      {"speckle_window", &O::speckle_window},
      {"speckle_range", &O::speckle_range},
      {"disp12_max_diff", &O::disp12_max_diff},
      {"mode", &O::mode},
      {"highpass_sigma_px", &O::highpass_sigma_px},
      {"refine", &O::refine},
      {"refine_window", &O::refine_window},
      {"refine_iterations", &O::refine_iterations},
      {"refine_offset", &O::refine_offset},
      {"consistency_max_dn", &O::consistency_max_dn},
      {"consistency_sigma_px", &O::consistency_sigma_px},
      {"fill_invalid", &O::fill_invalid},
      {"full_width", &O::full_width}};
  O o;
  for (const auto& [key, value] : kw) {
    const std::string k = py::str(key).cast<std::string>();
    const auto it = fields.find(k);
    if (it == fields.end()) throw twin::InputError("disparity: unknown option '" + k + "'");
    try {
      std::visit(
          [&](auto member) {
            using T = std::remove_reference_t<decltype(o.*member)>;
            o.*member = value.template cast<T>();
          },
          it->second);
    } catch (const py::cast_error&) {
      throw twin::InputError("disparity: option '" + k + "' has the wrong type (" +
                             py::str(py::type::of(value)).cast<std::string>() + ")");
    }
  }
  o.Check();
  return o;
}

// The score's figures as `mscs-twin score` writes them (the same JSON, so the same digits).
py::object JsonToPython(const nlohmann::json& j) {
  return py::module_::import("json").attr("loads")(j.dump());
}

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "The MSCS digital twin's bench: scenes rendered to NumPy arrays with exact truth.";
  py::register_exception<twin::InputError>(m, "InputError", PyExc_ValueError);

  py::class_<PyFrame>(m, "Frame", R"(One rendered stereo frame and its exact ground truth.

left, right: H x W x 3 uint8, RGB. depth_left, depth_right: H x W float32, z of the surface point
in that camera's frame (mm), NaN where nothing was hit. disparity, vparallax: H x W float32 of the
left view's pixels, x_left - x_right and y_right - y_left (px), NaN where the point is not seen by
both. normals, normals_right: H x W x 3 float32 unit normals in the left (right) camera's frame.
labels_left, labels_right: H x W uint8 class ids (0: nothing hit). cameras: {"left": {"K" 3x3,
"dist" [k1, k2, p1, p2, k3], "size" (w, h)}, "right": ..., "right_from_left": 4x4 (mm)}. poses:
{object name: 4x4 cam_left_from_object (mm)}.)")
      .def_readonly("index", &PyFrame::index)
      .def_readonly("left", &PyFrame::left)
      .def_readonly("right", &PyFrame::right)
      .def_readonly("depth_left", &PyFrame::depth_left)
      .def_readonly("depth_right", &PyFrame::depth_right)
      .def_readonly("disparity", &PyFrame::disparity)
      .def_readonly("vparallax", &PyFrame::vparallax)
      .def_readonly("normals", &PyFrame::normals)
      .def_readonly("normals_right", &PyFrame::normals_right)
      .def_readonly("labels_left", &PyFrame::labels_left)
      .def_readonly("labels_right", &PyFrame::labels_right)
      .def_readonly("cameras", &PyFrame::cameras)
      .def_readonly("poses", &PyFrame::poses)
      .def("__repr__", [](const PyFrame& f) {
        return "<mscs_twin.Frame " + std::to_string(f.index) + " " +
               std::to_string(f.left.shape(1)) + "x" + std::to_string(f.left.shape(0)) + ">";
      });

  py::class_<Bench>(m, "Bench", R"(A scene and its renderer. Frames are byte-identical to the
files `mscs-twin render` writes for the same scene and overrides, for any thread count.)")
      .def_static(
          "default", [](const py::object& set) { return Bench::Default(Overrides(set)); },
          py::arg("set") = py::none(), "The built-in default scene (the dome on the plate).")
      .def_static(
          "skull_sequence",
          [](const py::object& set) { return Bench::SkullSequence(Overrides(set)); },
          py::arg("set") = py::none(), "The built-in 105-frame skull sequence.")
      .def_static(
          "from_file",
          [](const std::string& path, const py::object& set) {
            return Bench::FromFile(path, Overrides(set));
          },
          py::arg("path"), py::arg("set") = py::none(),
          "A scene YAML file; set: {\"key.path\": value} overrides, as --set.")
      .def_static(
          "from_yaml",
          [](const std::string& text, const py::object& set) {
            return Bench::FromString(text, Overrides(set));
          },
          py::arg("text"), py::arg("set") = py::none(), "A scene as YAML text.")
      .def("__len__", &Bench::frames)
      .def(
          "render",
          [](const Bench& b, int i) {
            twin::sim::Frame f;
            {
              // Other Python threads run while this one renders.
              py::gil_scoped_release release;
              f = b.Render(i);
            }
            return ToPython(b, std::move(f));
          },
          py::arg("i"), "Frame i (0 <= i < len(bench)) with its ground truth, as a Frame.");

  py::module_ pipeline = m.def_submodule(
      "pipeline", "The pipeline's steps on NumPy arrays, as the commands run them.");
  pipeline.def(
      "disparity",
      [](const py::array& left, const py::array& right, const py::kwargs& kw) {
        const twin::pipeline::SgbmOptions o = Sgbm(kw);
        const cv::Mat l = Image8(left, "left"), r = Image8(right, "right");
        if (l.size() != r.size() || l.type() != r.type())
          throw twin::InputError("left is " + std::to_string(l.cols) + "x" +
                                 std::to_string(l.rows) + " but right is " +
                                 std::to_string(r.cols) + "x" + std::to_string(r.rows) +
                                 (l.type() != r.type() ? " (or of another kind)" : ""));
        cv::Mat d;
        {
          py::gil_scoped_release release;
          d = twin::pipeline::ComputeDisparity(l, r, o);
        }
        return MatArray<float>(d);
      },
      py::arg("left"), py::arg("right"),
      R"(SGBM disparity of a stereo pair (H x W x 3 uint8 RGB, or H x W grey), as `mscs-twin
disparity`: H x W float32 x_left - x_right (px), NaN where none was found. Keyword options are
SgbmOptions' fields: min_disparity=-24, num_disparities=48, block_size=3, p1, p2 (0: 8 and 32
block^2), uniqueness_ratio=10, speckle_window=150, speckle_range=1, disp12_max_diff=1,
mode="3way", highpass_sigma_px=0, refine=True, refine_window=9, refine_iterations=2,
refine_offset=False, consistency_max_dn=0, consistency_sigma_px=2, fill_invalid=False,
full_width=False.)");

  py::module_ score = m.def_submodule(
      "score", "An estimate against a frame's exact truth: the figures of `mscs-twin score`.");
  score.def(
      "disparity",
      [](const PyFrame& f, const py::array& estimate, const std::string& sign) {
        twin::validation::DisparitySign s = twin::validation::DisparitySign::kLeftMinusRight;
        if (sign == "right-minus-left") {
          s = twin::validation::DisparitySign::kRightMinusLeft;
        } else if (sign != "left-minus-right") {
          throw twin::InputError("sign: '" + sign +
                                 "' is not left-minus-right or right-minus-left");
        }
        const cv::Mat e = FloatImage(estimate, "estimate");
        return JsonToPython(twin::validation::ToJson(ScoreDisparity(f.Truth(), e, s)));
      },
      py::arg("frame"), py::arg("estimate"), py::arg("sign") = "left-minus-right",
      R"(A disparity map (H x W float, px, the left view's pixels; NaN or inf: no estimate) against
the frame's exact disparity: bad-0.5/1/2 px, RMSE, median, valid fraction, as a dict.)");
  score.def(
      "depth",
      [](const PyFrame& f, const py::array& estimate, const std::string& depth_frame,
         const py::object& remove_offset) {
        const twin::validation::DepthFrame d = twin::validation::ParseDepthFrame(depth_frame);
        // As `score depth`: the median error is removed by default in the lm frame only.
        const bool offset = remove_offset.is_none() ? d == twin::validation::DepthFrame::kLm
                                                    : remove_offset.cast<bool>();
        const cv::Mat e = FloatImage(estimate, "estimate");
        return JsonToPython(twin::validation::ToJson(ScoreDepthMap(f.Truth(), e, d, offset)));
      },
      py::arg("frame"), py::arg("estimate"), py::arg("depth_frame") = "cam_left",
      py::arg("remove_offset") = py::none(),
      R"(A depth map (H x W float, mm: z in cam_left, or in the linear model's frame with
depth_frame="lm") against the frame's exact depth: bad-0.05/0.1/0.2 mm, RMSE, median, as a dict.
remove_offset: take out the median error first (default: only for "lm", as `score depth`).)");
}
