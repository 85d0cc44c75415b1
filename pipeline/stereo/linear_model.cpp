#include "pipeline/stereo/linear_model.hpp"

#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {

void CompensationMap::Terms(int degree, double u, double v, double* out) {
  int k = 0;
  for (int n = 0; n <= degree; ++n) {
    for (int j = 0; j <= n; ++j) out[k++] = std::pow(u, n - j) * std::pow(v, j);
  }
}

double CompensationMap::At(double x_px, double y_px) const {
  if (coeffs.empty()) return 0;
  // Term by term in the order of Terms(), with no buffer: the count is bounded by the
  // coefficients, whatever the degree says.
  const double u = (x_px - cx_px) / scale_px, v = (y_px - cy_px) / scale_px;
  double r = 0;
  size_t k = 0;
  for (int n = 0; n <= degree && k < coeffs.size(); ++n) {
    for (int j = 0; j <= n && k < coeffs.size(); ++j) {
      r += coeffs[k++] * (std::pow(u, n - j) * std::pow(v, j));
    }
  }
  return r;
}

void CompensationMap::CheckDegree(int degree, int min_degree, const std::string& what) {
  if (degree < min_degree || degree > kMaxDegree) {
    throw InputError(fmt::format("{} {} is not in [{}, {}]", what, degree, min_degree, kMaxDegree));
  }
}

void CompensationMap::Check(const char* what) const {
  CheckDegree(degree, 0, fmt::format("linear model: {} degree", what));
  if (!empty() && static_cast<int>(coeffs.size()) != TermCount(degree)) {
    throw InputError(fmt::format("linear model: {} has {} coefficients, a degree-{} map has {}",
                                 what, coeffs.size(), degree, TermCount(degree)));
  }
  for (double c : coeffs) {
    if (!std::isfinite(c))
      throw InputError(fmt::format("linear model: {} has a non-finite coefficient", what));
  }
  if (!empty() &&
      !(std::isfinite(cx_px) && std::isfinite(cy_px) && std::isfinite(scale_px) && scale_px > 0)) {
    throw InputError(fmt::format("linear model: {} has a bad centre or scale", what));
  }
}

void LinearModel::Check() const {
  for (const auto& [name, v] :
       {std::pair{"P_rho_x", p_rho_x_mm_per_px}, std::pair{"P_rho_y", p_rho_y_mm_per_px},
        std::pair{"h_rho", h_rho_px_per_mm}}) {
    if (!std::isfinite(v) || v == 0)
      throw InputError(fmt::format("linear model: {} is {}", name, v));
  }
  if (!std::isfinite(d_e_mm) || !std::isfinite(cx_px) || !std::isfinite(cy_px))
    throw InputError("linear model: d_e or the principal point is not finite");
  if (width_px <= 0 || height_px <= 0) {
    throw InputError(
        fmt::format("linear model: image size {}x{} is not positive", width_px, height_px));
  }
  compensation.Check("compensation");
  vertical_parallax.Check("vertical_parallax");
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
