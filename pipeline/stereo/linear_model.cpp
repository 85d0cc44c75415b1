#include "pipeline/stereo/linear_model.hpp"

#include <cmath>
#include <limits>
#include <opencv2/core/persistence.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::pipeline {

void CompensationMap::Terms(int degree, double u, double v, double* out) {
  int k = 0;
  for (int n = 0; n <= degree; ++n) {
    for (int j = 0; j <= n; ++j) out[k++] = std::pow(u, n - j) * std::pow(v, j);
  }
}

double CompensationMap::At(double x_px, double y_px) const {
  if (coeffs.empty()) return 0;
  double terms[128];
  Terms(degree, (x_px - cx_px) / scale_px, (y_px - cy_px) / scale_px, terms);
  double r = 0;
  for (size_t i = 0; i < coeffs.size(); ++i) r += coeffs[i] * terms[i];
  return r;
}

void LinearModel::Check() const {
  for (const auto& [name, v] :
       {std::pair{"P_rho_x", p_rho_x_mm_per_px}, std::pair{"P_rho_y", p_rho_y_mm_per_px},
        std::pair{"h_rho", h_rho_px_per_mm}}) {
    if (!std::isfinite(v) || v == 0)
      throw InputError(fmt::format("linear model: {} is {}", name, v));
  }
  if (!compensation.empty() && static_cast<int>(compensation.coeffs.size()) !=
                                   CompensationMap::TermCount(compensation.degree)) {
    throw InputError(
        "linear model: compensation has the wrong number of coefficients for its degree");
  }
  if (compensation.degree < 0 || compensation.degree > 14) {
    throw InputError(
        fmt::format("linear model: compensation degree {} is not in [0, 14]", compensation.degree));
  }
}

Eigen::Vector3d LinearModel::Point(double x_px, double y_px, double h, bool compensate) const {
  double z = d_e_mm + h / h_rho_px_per_mm;
  if (compensate) z -= compensation.At(x_px, y_px);
  return {(x_px - cx_px) * p_rho_x_mm_per_px, (y_px - cy_px) * p_rho_y_mm_per_px, z};
}

RowAlignment MakeRowAlignment(const LinearModel& m) {
  RowAlignment a;
  if (m.vertical_parallax.empty()) return a;
  a.map_x.create(m.height_px, m.width_px, CV_32F);
  a.map_y.create(m.height_px, m.width_px, CV_32F);
  for (int y = 0; y < m.height_px; ++y) {
    for (int x = 0; x < m.width_px; ++x) {
      a.map_x.at<float>(y, x) = static_cast<float>(x);
      a.map_y.at<float>(y, x) = static_cast<float>(y + m.vertical_parallax.At(x, y));
    }
  }
  return a;
}

cv::Mat RowAlignment::Apply(const cv::Mat& right) const {
  if (empty()) return right;
  if (right.size() != map_x.size()) {
    throw InputError(fmt::format("right image is {}x{} but the calibration is for {}x{}",
                                 right.cols, right.rows, map_x.cols, map_x.rows));
  }
  cv::Mat out;
  cv::remap(right, out, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  return out;
}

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

}  // namespace

LinearModel ReadLinearModel(const std::filesystem::path& path) {
  const std::string text = io::ReadFile(path);
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  } catch (const cv::Exception& e) {
    throw InputError(
        fmt::format("calibration file '{}' is not OpenCV YAML: {}", path.string(), e.what()));
  }
  if (!fs.isOpened())
    throw InputError(fmt::format("calibration file '{}' cannot be parsed", path.string()));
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

cv::Mat DepthMap(const LinearModel& m, const cv::Mat& disparity, bool compensate) {
  cv::Mat z(disparity.size(), CV_32F);
  const CompensationMap& c = m.compensation;
  const bool comp = compensate && !c.empty();
  const int deg = c.degree;
  // Powers of u per column and of v per row, so that each pixel costs one multiply-add per term.
  std::vector<double> upow, vpow;
  if (comp) {
    upow.resize(static_cast<size_t>(disparity.cols) * (deg + 1));
    vpow.resize(static_cast<size_t>(disparity.rows) * (deg + 1));
    for (int x = 0; x < disparity.cols; ++x) {
      double p = 1;
      for (int i = 0; i <= deg; ++i, p *= (x - c.cx_px) / c.scale_px) upow[x * (deg + 1) + i] = p;
    }
    for (int y = 0; y < disparity.rows; ++y) {
      double p = 1;
      for (int j = 0; j <= deg; ++j, p *= (y - c.cy_px) / c.scale_px) vpow[y * (deg + 1) + j] = p;
    }
  }
  const double inv_h = 1 / m.h_rho_px_per_mm;
  cv::parallel_for_(cv::Range(0, disparity.rows), [&](const cv::Range& rows) {
    std::vector<double> row_coeff(deg + 1);  // sum_j c_ij v^j for each power i of u
    for (int y = rows.start; y < rows.end; ++y) {
      if (comp) {
        std::fill(row_coeff.begin(), row_coeff.end(), 0.0);
        int k = 0;
        for (int n = 0; n <= deg; ++n) {
          for (int j = 0; j <= n; ++j) row_coeff[n - j] += c.coeffs[k++] * vpow[y * (deg + 1) + j];
        }
      }
      const float* d = disparity.ptr<float>(y);
      float* out = z.ptr<float>(y);
      for (int x = 0; x < disparity.cols; ++x) {
        if (!std::isfinite(d[x])) {
          out[x] = std::numeric_limits<float>::quiet_NaN();
          continue;
        }
        double v = m.d_e_mm + d[x] * inv_h;
        if (comp) {
          const double* up = &upow[x * (deg + 1)];
          for (int i = 0; i <= deg; ++i) v -= row_coeff[i] * up[i];
        }
        out[x] = static_cast<float>(v);
      }
    }
  });
  return z;
}

io::ColoredCloud ReconstructCloud(const LinearModel& m, const cv::Mat& disparity,
                                  const cv::Mat& left_bgr, bool compensate) {
  const cv::Mat z = DepthMap(m, disparity, compensate);
  // Rows are filled in parallel at offsets from a prefix sum of their valid counts.
  std::vector<size_t> offset(z.rows + 1, 0);
  for (int y = 0; y < z.rows; ++y) {
    const float* zr = z.ptr<float>(y);
    size_t n = 0;
    for (int x = 0; x < z.cols; ++x) n += std::isfinite(zr[x]);
    offset[y + 1] = offset[y] + n;
  }
  io::ColoredCloud cloud;
  cloud.points_mm.resize(offset.back());
  cloud.rgb.resize(offset.back());
  const bool color = left_bgr.type() == CV_8UC3 && left_bgr.size() == z.size();
  const bool gray = left_bgr.type() == CV_8UC1 && left_bgr.size() == z.size();
  cv::parallel_for_(cv::Range(0, z.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const float* zr = z.ptr<float>(y);
      size_t i = offset[y];
      const auto py = static_cast<float>((y - m.cy_px) * m.p_rho_y_mm_per_px);
      for (int x = 0; x < z.cols; ++x) {
        if (!std::isfinite(zr[x])) continue;
        cloud.points_mm[i] = {static_cast<float>((x - m.cx_px) * m.p_rho_x_mm_per_px), py, zr[x]};
        if (color) {
          const cv::Vec3b c = left_bgr.at<cv::Vec3b>(y, x);
          cloud.rgb[i] = {c[2], c[1], c[0]};
        } else {
          const uint8_t g = gray ? left_bgr.at<uint8_t>(y, x) : 255;
          cloud.rgb[i] = {g, g, g};
        }
        ++i;
      }
    }
  });
  return cloud;
}

}  // namespace twin::pipeline
