// Python <-> C++ conversions for mscs_twin._core (convert.hpp says what each takes and gives).
#include "validation/python/convert.hpp"

#include <pybind11/stl.h>

#include <algorithm>
#include <map>
#include <opencv2/imgproc.hpp>
#include <variant>

#include "pipeline/io/errors.hpp"

namespace twin::python {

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

py::array Matrix4(const Eigen::Isometry3d& t) {
  py::array_t<double> a({4, 4});
  auto r = a.mutable_unchecked<2>();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) r(i, j) = t.matrix()(i, j);
  return a;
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

// H x W uint8 class ids as CV_8U (a copy); anything else refused naming the argument.
cv::Mat Labels8(const py::object& o, const char* what) {
  const py::array a = py::array::ensure(o);
  if (!a || a.dtype().kind() != 'u' || a.itemsize() != 1 || a.ndim() != 2)
    throw twin::InputError(std::string(what) + ": expected an H x W uint8 array of class ids");
  const auto c = py::array_t<uint8_t, py::array::c_style>::ensure(a);
  return cv::Mat(static_cast<int>(c.shape(0)), static_cast<int>(c.shape(1)), CV_8U,
                 const_cast<uint8_t*>(c.data()))
      .clone();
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
  for (const auto& item : kw) {
    // Not a structured binding: clang before 16 cannot capture one in the lambda below.
    const py::handle value = item.second;
    const std::string k = py::str(item.first).cast<std::string>();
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

// A 4 x 4 rigid transform from Python (any float array-like); refused unless it is one.
Eigen::Isometry3d Transform(const py::object& o, const char* what) {
  const auto a = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(o);
  if (!a || a.ndim() != 2 || a.shape(0) != 4 || a.shape(1) != 4)
    throw twin::InputError(std::string(what) + ": expected a 4 x 4 matrix");
  Eigen::Matrix4d m;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) m(i, j) = a.at(i, j);
  const Eigen::Matrix3d r = m.topLeftCorner<3, 3>();
  if (!m.allFinite() || (r * r.transpose() - Eigen::Matrix3d::Identity()).norm() > 1e-6 ||
      r.determinant() < 0 || (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9)
    throw twin::InputError(std::string(what) +
                           ": not a rigid transform (rotation and translation)");
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = r;
  t.translation() = m.topRightCorner<3, 1>();
  return t;
}

// A cloud as Python sees it: {"points": N x 3 float32 (mm), "colors": N x 3 uint8 RGB, "labels":
// N uint8 class ids (only when the cloud has them)}.
py::dict CloudToPython(const twin::io::ColoredCloud& c) {
  const auto n = static_cast<py::ssize_t>(c.points_mm.size());
  py::array_t<float> points({n, py::ssize_t{3}});
  py::array_t<uint8_t> colors({n, py::ssize_t{3}});
  auto p = points.mutable_unchecked<2>();
  auto q = colors.mutable_unchecked<2>();
  for (py::ssize_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) {
      p(i, k) = c.points_mm[i](k);
      q(i, k) = c.rgb[i](k);
    }
  py::dict d;
  d["points"] = points;
  d["colors"] = colors;
  if (!c.labels.empty()) d["labels"] = py::array_t<uint8_t>(n, c.labels.data());
  return d;
}

twin::io::ColoredCloud CloudFromPython(const py::object& o, const std::string& what) {
  if (!py::isinstance<py::dict>(o))
    throw twin::InputError(what + ": expected a dict with points (N x 3) and colors (N x 3 uint8)");
  const py::dict d = o.cast<py::dict>();
  for (const auto& [k, v] : d) {
    const std::string key = py::str(k).cast<std::string>();
    if (key != "points" && key != "colors" && key != "labels")
      throw twin::InputError(what + ": unknown key '" + key + "' (points, colors, labels)");
  }
  if (!d.contains("points") || !d.contains("colors"))
    throw twin::InputError(what + ": needs points (N x 3, mm) and colors (N x 3 uint8 RGB)");
  const py::array pa = py::array::ensure(d["points"]), ca = py::array::ensure(d["colors"]);
  if (!pa || pa.dtype().kind() != 'f' || pa.ndim() != 2 || pa.shape(1) != 3)
    throw twin::InputError(what + ": points must be an N x 3 float array (mm)");
  if (!ca || ca.dtype().kind() != 'u' || ca.itemsize() != 1 || ca.ndim() != 2 || ca.shape(1) != 3 ||
      ca.shape(0) != pa.shape(0))
    throw twin::InputError(what + ": colors must be an N x 3 uint8 array, one row a point");
  const auto points = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(pa);
  const auto colors = py::array_t<uint8_t, py::array::c_style>::ensure(ca);
  twin::io::ColoredCloud c;
  const py::ssize_t n = points.shape(0);
  c.points_mm.resize(n);
  c.rgb.resize(n);
  for (py::ssize_t i = 0; i < n; ++i) {
    c.points_mm[i] = {points.at(i, 0), points.at(i, 1), points.at(i, 2)};
    c.rgb[i] = {colors.at(i, 0), colors.at(i, 1), colors.at(i, 2)};
  }
  if (d.contains("labels")) {
    const py::array la = py::array::ensure(d["labels"]);
    if (!la || la.dtype().kind() != 'u' || la.itemsize() != 1 || la.ndim() != 1 || la.shape(0) != n)
      throw twin::InputError(what + ": labels must be N uint8 class ids, one a point");
    const auto labels = py::array_t<uint8_t, py::array::c_style>::ensure(la);
    c.labels.assign(labels.data(), labels.data() + n);
  }
  return c;
}

// Keyword arguments as a command's flags: name_with_underscores=value gives --name-with-
// underscores value; True gives the bare flag, False leaves it out, a list or tuple gives its
// values in turn.
std::vector<std::string> Flags(const py::kwargs& kw) {
  std::vector<std::string> out;
  const py::object numpy_bool = py::module_::import("numpy").attr("bool_");
  for (const auto& [key, value] : kw) {
    std::string name = py::str(key).cast<std::string>();
    if (name == "help")
      throw twin::InputError("help: see the docstring, or `mscs-twin ... --help`");
    std::replace(name.begin(), name.end(), '_', '-');
    name = "--" + name;
    if (py::isinstance<py::bool_>(value) || py::isinstance(value, numpy_bool)) {
      if (PyObject_IsTrue(value.ptr()) == 1)
        out.push_back(name);  // False: not given, as on the CLI
      continue;
    }
    out.push_back(name);
    if (py::isinstance<py::list>(value) || py::isinstance<py::tuple>(value)) {
      for (const auto& v : value) out.push_back(py::str(v).cast<std::string>());
    } else {
      out.push_back(py::str(value).cast<std::string>());
    }
  }
  return out;
}

// RGB for Python from OpenCV's BGR (grey and other channel counts as they are).
py::array Rgb(const cv::Mat& bgr, bool writable) {
  if (bgr.channels() != 3) return MatArray<uint8_t>(bgr, writable);
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return MatArray<uint8_t>(rgb, writable);
}

}  // namespace twin::python
