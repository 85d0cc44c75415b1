// Calibration files: OpenCV FileStorage YAML, written atomically, read strictly.
#include "pipeline/calibration/calibration_io.hpp"

#include <opencv2/core.hpp>
#include <opencv2/core/persistence.hpp>
#include <stdexcept>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::pipeline {

void WritePinholeStereo(const std::filesystem::path& path, const PinholeStereo& s) {
  cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "model"
     << "pinhole";
  fs << "image_width" << s.image_size.width << "image_height" << s.image_size.height;
  fs << "K1" << s.K1 << "D1" << s.D1 << "K2" << s.K2 << "D2" << s.D2 << "R" << s.R << "T" << s.T;
  fs << "R1" << s.R1 << "R2" << s.R2 << "P1" << s.P1 << "P2" << s.P2 << "Q" << s.Q;
  fs << "rms" << s.rms << "rms_left" << s.rms_left << "rms_right" << s.rms_right;
  // Provenance of the absolute scale (1: the boards' alone); not read back.
  fs << "stage_scale" << s.stage_scale;
  io::WriteFileAtomic(path, fs.releaseAndGetString());
}

namespace {

cv::FileStorage ParseCalibration(const std::string& text, const std::filesystem::path& path) {
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  } catch (const std::exception&) {  // cv::Exception, or std::length_error on some garbage
    throw InputError(fmt::format("calibration file '{}' is not OpenCV YAML", path.string()));
  }
  if (!fs.isOpened())
    throw InputError(fmt::format("calibration file '{}' cannot be parsed", path.string()));
  // Fields are looked up by name: any other document (a list, a scalar) has none, and OpenCV
  // throws on a name looked up in a list.
  if (!fs.root().isMap())
    throw InputError(fmt::format("calibration file '{}' is not a map of fields", path.string()));
  return fs;
}

cv::FileStorage OpenCalibration(const std::filesystem::path& path) {
  const std::string text = io::ReadFile(path);
  // OpenCV 4.6's YAML parser loops forever on some malformed files (a line of five dashes, then
  // a block sequence; found by fuzzing): it parses the text once in a child process with a time
  // limit (10 s and 2 s a MB; a calibration file is a few KB), then here, where it will finish.
  io::RunIsolated(
      [&] {
        ParseCalibration(text, path);
        return std::string("parsed");
      },
      fmt::format("calibration file '{}' cannot be parsed", path.string()),
      10 + 2 * static_cast<double>(text.size()) / 1e6);
  return ParseCalibration(text, path);
}

// Runs a reader: OpenCV's own exceptions from a malformed node (a wrong type where the field's
// lookup did not check) become one line naming the file.
template <typename F>
auto Guarded(const std::filesystem::path& path, F&& read) {
  try {
    return read();
  } catch (const cv::Exception& e) {
    throw InputError(fmt::format("calibration file '{}' is malformed: {}", path.string(), e.err));
  } catch (const std::length_error&) {  // OpenCV's parser on some garbage
    throw InputError(fmt::format("calibration file '{}' is malformed", path.string()));
  }
}

PinholeStereo ReadPinholeStereoFields(const std::filesystem::path& path) {
  cv::FileStorage fs = OpenCalibration(path);
  PinholeStereo s;
  // Each matrix's shape is checked before OpenCV reads it: it allocates rows x cols as the file
  // says before it looks at the data (a garbled `rows` asked for 48 GB). D may have 4 to 14
  // coefficients, as a row or a column.
  auto mat = [&](const char* key, int rows, int cols) {
    const cv::FileNode n = fs[key];
    if (n.empty())
      throw InputError(fmt::format("calibration file '{}' has no field '{}'", path.string(), key));
    auto fail = [&](const std::string& why) {
      return InputError(
          fmt::format("calibration file '{}': field '{}' {}", path.string(), key, why));
    };
    if (!n.isMap() || !n["rows"].isInt() || !n["cols"].isInt() || !n["data"].isSeq())
      throw fail("is not a matrix (rows, cols, dt, data)");
    const int r = static_cast<int>(n["rows"]), c = static_cast<int>(n["cols"]);
    const bool coefficients = rows == 0;  // distortion: 1 x N or N x 1
    const bool shape = coefficients
                           ? (r == 1 || c == 1) && r * c >= 4 && r * c <= 14
                           : (r == rows && c == cols) || (cols == 1 && r == 1 && c == rows);
    if (r < 1 || c < 1 || !shape) {
      throw fail(coefficients ? fmt::format("is {}x{}; need 4 to 14 coefficients", r, c)
                              : fmt::format("is {}x{}; need {}x{}", r, c, rows, cols));
    }
    if (n["data"].size() != static_cast<size_t>(r * c))
      throw fail(fmt::format("has {} values for {}x{}", n["data"].size(), r, c));
    cv::Mat m;
    try {
      n >> m;
    } catch (const cv::Exception&) {
      throw fail("is not a matrix");
    }
    if (m.empty() || m.rows != r || m.cols != c) throw fail("is not a matrix");
    m.convertTo(m, CV_64F);
    if (cols == 1) m = m.reshape(1, rows);  // a vector given as a row
    if (!cv::checkRange(m)) throw fail("has a NaN or infinite value");
    return m;
  };
  s.K1 = mat("K1", 3, 3);
  s.D1 = mat("D1", 0, 0);
  s.K2 = mat("K2", 3, 3);
  s.D2 = mat("D2", 0, 0);
  s.R = mat("R", 3, 3);
  s.T = mat("T", 3, 1);
  s.R1 = mat("R1", 3, 3);
  s.R2 = mat("R2", 3, 3);
  s.P1 = mat("P1", 3, 4);
  s.P2 = mat("P2", 3, 4);
  s.Q = mat("Q", 4, 4);
  if (fs["image_width"].empty() || fs["image_height"].empty()) {
    throw InputError(fmt::format("calibration file '{}' has no field 'image_width'/'image_height'",
                                 path.string()));
  }
  fs["image_width"] >> s.image_size.width;
  fs["image_height"] >> s.image_size.height;
  if (s.image_size.width < 1 || s.image_size.height < 1 || s.image_size.width > 65536 ||
      s.image_size.height > 65536) {
    throw InputError(fmt::format("calibration file '{}': image size {}x{} is not 1..65536 pixels",
                                 path.string(), s.image_size.width, s.image_size.height));
  }
  fs["rms"] >> s.rms;
  return s;
}

std::string CalibrationKindField(const std::filesystem::path& path) {
  cv::FileStorage fs = OpenCalibration(path);
  std::string model;
  if (!fs["model"].empty()) fs["model"] >> model;
  if (model == "linear") return model;
  // Files from other tools with OpenCV's stereo names count as pinhole.
  if (model == "pinhole" || (!fs["Q"].empty() && !fs["P1"].empty())) return "pinhole";
  throw InputError(fmt::format("calibration file '{}' holds neither a linear nor a pinhole model",
                               path.string()));
}

}  // namespace

namespace {

void WriteMap(cv::FileStorage& fs, const char* name, const CompensationMap& c) {
  fs << name << "{";
  fs << "degree" << c.degree << "cx_px" << c.cx_px << "cy_px" << c.cy_px << "scale_px"
     << c.scale_px;
  fs << "coeffs" << c.coeffs;
  fs << "}";
}

}  // namespace

void WriteLinearModel(const std::filesystem::path& path, const LinearModel& m) {
  cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "model"
     << "linear";
  fs << "P_rho_x_mm_per_px" << m.p_rho_x_mm_per_px << "P_rho_y_mm_per_px" << m.p_rho_y_mm_per_px;
  fs << "cx_px" << m.cx_px << "cy_px" << m.cy_px;
  fs << "h_rho_px_per_mm" << m.h_rho_px_per_mm << "d_e_mm" << m.d_e_mm;
  fs << "width_px" << m.width_px << "height_px" << m.height_px;
  WriteMap(fs, "compensation", m.compensation);
  WriteMap(fs, "vertical_parallax", m.vertical_parallax);
  io::WriteFileAtomic(path, fs.releaseAndGetString());
}

namespace {

template <typename T>
T Field(const cv::FileNode& node, const char* key, const std::filesystem::path& path) {
  const cv::FileNode n = node[key];
  if (n.empty())
    throw InputError(fmt::format("calibration file '{}' has no field '{}'", path.string(), key));
  T v;
  try {
    n >> v;
  } catch (const cv::Exception&) {
    throw InputError(
        fmt::format("calibration file '{}': field '{}' has the wrong type", path.string(), key));
  }
  return v;
}

LinearModel ReadLinearModelFields(const std::filesystem::path& path) {
  cv::FileStorage fs = OpenCalibration(path);
  const cv::FileNode root = fs.root();
  if (Field<std::string>(root, "model", path) != "linear") {
    throw InputError(fmt::format("calibration file '{}' is not a linear model", path.string()));
  }
  LinearModel m;
  m.p_rho_x_mm_per_px = Field<double>(root, "P_rho_x_mm_per_px", path);
  m.p_rho_y_mm_per_px = Field<double>(root, "P_rho_y_mm_per_px", path);
  m.cx_px = Field<double>(root, "cx_px", path);
  m.cy_px = Field<double>(root, "cy_px", path);
  m.h_rho_px_per_mm = Field<double>(root, "h_rho_px_per_mm", path);
  m.d_e_mm = Field<double>(root, "d_e_mm", path);
  m.width_px = Field<int>(root, "width_px", path);
  m.height_px = Field<int>(root, "height_px", path);
  for (auto [name, map] : {std::pair{"compensation", &m.compensation},
                           std::pair{"vertical_parallax", &m.vertical_parallax}}) {
    const cv::FileNode c = root[name];
    if (c.empty())
      throw InputError(fmt::format("calibration file '{}' has no field '{}'", path.string(), name));
    map->degree = Field<int>(c, "degree", path);
    map->cx_px = Field<double>(c, "cx_px", path);
    map->cy_px = Field<double>(c, "cy_px", path);
    map->scale_px = Field<double>(c, "scale_px", path);
    c["coeffs"] >> map->coeffs;
  }
  try {
    m.Check();
  } catch (const InputError& e) {
    throw InputError(fmt::format("calibration file '{}': {}", path.string(), e.what()));
  }
  return m;
}

}  // namespace

PinholeStereo ReadPinholeStereo(const std::filesystem::path& path) {
  return Guarded(path, [&] { return ReadPinholeStereoFields(path); });
}

std::string CalibrationKind(const std::filesystem::path& path) {
  return Guarded(path, [&] { return CalibrationKindField(path); });
}

LinearModel ReadLinearModel(const std::filesystem::path& path) {
  return Guarded(path, [&] { return ReadLinearModelFields(path); });
}

}  // namespace twin::pipeline
