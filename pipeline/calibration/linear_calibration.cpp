// The linear model's calibration (paper: "Model Calibration and Distortion Rectification").
#include "pipeline/calibration/linear_calibration.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::pipeline {

LineFit FitLine(const std::vector<double>& x, const std::vector<double>& y) {
  if (x.size() != y.size() || x.size() < 2)
    throw InputError("a line fit needs at least two points");
  const double n = static_cast<double>(x.size());
  const double mx = std::accumulate(x.begin(), x.end(), 0.0) / n;
  const double my = std::accumulate(y.begin(), y.end(), 0.0) / n;
  double sxx = 0, sxy = 0, syy = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    sxx += (x[i] - mx) * (x[i] - mx);
    sxy += (x[i] - mx) * (y[i] - my);
    syy += (y[i] - my) * (y[i] - my);
  }
  if (sxx <= 0) throw InputError("a line fit needs at least two distinct x values");
  LineFit f;
  f.n = x.size();
  f.slope = sxy / sxx;
  f.intercept = my - f.slope * mx;
  double ss_res = 0, abs_sum = 0;
  for (size_t i = 0; i < x.size(); ++i) {
    const double r = y[i] - (f.slope * x[i] + f.intercept);
    ss_res += r * r;
    abs_sum += std::abs(r);
  }
  f.r2 = syy > 0 ? 1 - ss_res / syy : 1;
  f.rmse = std::sqrt(ss_res / n);
  f.mae = abs_sum / n;
  return f;
}

PixelSize EstimatePixelSize(const std::vector<cv::Mat>& images,
                            const std::vector<std::string>& names, const BoardSpec& board) {
  PixelSize out;
  std::vector<std::vector<cv::Point2f>> image_points;
  std::vector<std::vector<cv::Point3f>> object_points;
  const std::vector<cv::Point3f> pts = BoardPoints(board);
  double sum_x = 0, sum_y = 0;
  cv::Size size;
  for (size_t k = 0; k < images.size(); ++k) {
    if (k > 0 && images[k].size() != size) {
      throw InputError(fmt::format("'{}' is {}x{}, unlike the first board image ({}x{})", names[k],
                                   images[k].cols, images[k].rows, size.width, size.height));
    }
    size = images[k].size();
    std::vector<cv::Point2f> corners;
    if (!DetectCorners(images[k], board.inner_corners, &corners)) {
      out.failed.push_back(names[k]);
      continue;
    }
    // Affine fit pixel = A [X Y]^T + t over all corners.
    Eigen::MatrixXd a(2 * corners.size(), 6);
    Eigen::VectorXd b(2 * corners.size());
    a.setZero();
    for (size_t i = 0; i < corners.size(); ++i) {
      a.row(2 * i) << pts[i].x, pts[i].y, 1, 0, 0, 0;
      a.row(2 * i + 1) << 0, 0, 0, pts[i].x, pts[i].y, 1;
      b(2 * i) = corners[i].x;
      b(2 * i + 1) = corners[i].y;
    }
    const Eigen::VectorXd p = a.colPivHouseholderQr().solve(b);
    Eigen::Matrix2d m;
    m << p(0), p(1), p(3), p(4);
    const Eigen::Matrix2d inv = m.inverse();
    sum_x += inv.col(0).norm();
    sum_y += inv.col(1).norm();
    out.used.push_back(names[k]);
    image_points.push_back(corners);
    object_points.push_back(pts);
  }
  if (out.used.empty()) {
    throw InputError(fmt::format("no checkerboard of {}x{} inner corners found in: {}",
                                 board.inner_corners.width, board.inner_corners.height,
                                 fmt::join(names, ", ")));
  }
  out.p_rho_x_mm_per_px = sum_x / out.used.size();
  out.p_rho_y_mm_per_px = sum_y / out.used.size();
  out.cx_px = (size.width - 1) / 2.0;
  out.cy_px = (size.height - 1) / 2.0;
  out.principal_point_source = "image centre";
  if (out.used.size() >= 3) {
    cv::Mat k, d, std_intrinsics, std_extrinsics, per_view;
    std::vector<cv::Mat> rv, tv;
    const double rms =
        cv::calibrateCamera(object_points, image_points, size, k, d, rv, tv, std_intrinsics,
                            std_extrinsics, per_view, cv::CALIB_FIX_K3);
    const double cx = k.at<double>(0, 2), cy = k.at<double>(1, 2);
    // Near-orthographic optics and boards facing the camera pin the principal point down poorly:
    // keep calibrateCamera's only when its standard deviation is small.
    const double sx = std_intrinsics.at<double>(2), sy = std_intrinsics.at<double>(3);
    if (std::isfinite(rms) && sx < kPrincipalPointStdPx && sy < kPrincipalPointStdPx) {
      out.cx_px = cx;
      out.cy_px = cy;
      out.principal_point_source = "calibrateCamera";
    }
  }
  return out;
}

double MedianDisparity(const cv::Mat& disparity, const cv::Rect& roi) {
  std::vector<float> v;
  const cv::Rect r = roi & cv::Rect(0, 0, disparity.cols, disparity.rows);
  v.reserve(r.area());
  for (int y = r.y; y < r.y + r.height; ++y) {
    const float* d = disparity.ptr<float>(y);
    for (int x = r.x; x < r.x + r.width; ++x) {
      if (std::isfinite(d[x])) v.push_back(d[x]);
    }
  }
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

cv::Rect CentralRoi(cv::Size s) { return {s.width / 4, s.height / 4, s.width / 2, s.height / 2}; }

DepthResponse FitDepthResponse(const std::vector<double>& disparities,
                               const std::vector<double>& heights) {
  if (disparities.size() != heights.size()) {
    throw InputError(
        fmt::format("{} step images but {} stage heights", disparities.size(), heights.size()));
  }
  for (size_t i = 0; i < disparities.size(); ++i) {
    if (!std::isfinite(disparities[i])) {
      throw InputError(fmt::format("step image {} has no valid disparity in its centre", i));
    }
  }
  DepthResponse r;
  r.fit = FitLine(heights, disparities);
  r.h_rho_px_per_mm = -r.fit.slope;  // depth = -height
  if (r.fit.slope == 0) throw InputError("disparity does not change with the stage height");
  double s2 = 0, sa = 0;
  for (size_t i = 0; i < heights.size(); ++i) {
    const double predicted = (disparities[i] - r.fit.intercept) / r.fit.slope;
    s2 += (predicted - heights[i]) * (predicted - heights[i]);
    sa += std::abs(predicted - heights[i]);
  }
  r.rmse_mm = std::sqrt(s2 / heights.size());
  r.mae_mm = sa / heights.size();
  return r;
}

CompensationMap FitCompensation(const cv::Mat& z, int degree, double cx, double cy) {
  CompensationMap c;
  c.degree = degree;
  c.cx_px = cx;
  c.cy_px = cy;
  c.scale_px = std::max(z.cols, z.rows) / 2.0;
  CompensationMap::CheckDegree(degree, 2, "compensation degree");
  const int terms = CompensationMap::TermCount(degree);
  std::vector<Eigen::Vector3d> samples;  // (u, v, z)
  for (int y = 0; y < z.rows; y += 4) {
    for (int x = 0; x < z.cols; x += 4) {
      const float v = z.at<float>(y, x);
      if (std::isfinite(v)) samples.emplace_back((x - cx) / c.scale_px, (y - cy) / c.scale_px, v);
    }
  }
  if (static_cast<int>(samples.size()) < 4 * terms) {
    throw InputError(
        fmt::format("the flat board gives {} valid samples, too few for a degree-{} map",
                    samples.size(), degree));
  }
  // Plane first (the board's tilt is unknown), then the polynomial of the residual. Two steps
  // equal one fit of the polynomial with the plane removed, which keeps r free of tilt.
  Eigen::MatrixXd a(samples.size(), 3);
  Eigen::VectorXd b(samples.size());
  for (size_t i = 0; i < samples.size(); ++i) {
    a.row(i) << 1, samples[i].x(), samples[i].y();
    b(i) = samples[i].z();
  }
  // Row-major so that each row's monomials are written contiguously.
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> pr(samples.size(), terms);
  for (size_t i = 0; i < samples.size(); ++i) {
    CompensationMap::Terms(degree, samples[i].x(), samples[i].y(), pr.row(i).data());
  }
  const Eigen::Vector3d plane = a.colPivHouseholderQr().solve(b);
  const Eigen::VectorXd residual = b - a * plane;
  const Eigen::VectorXd coeffs = Eigen::MatrixXd(pr).colPivHouseholderQr().solve(residual);
  c.coeffs.assign(coeffs.data(), coeffs.data() + coeffs.size());
  return c;
}

namespace {

// Least-squares polynomial of `degree` through (u, v) -> value samples, u and v normalised.
std::vector<double> FitPolynomial(const std::vector<Eigen::Vector3d>& samples, int degree) {
  const int terms = CompensationMap::TermCount(degree);
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> a(samples.size(), terms);
  Eigen::VectorXd b(samples.size());
  for (size_t i = 0; i < samples.size(); ++i) {
    CompensationMap::Terms(degree, samples[i].x(), samples[i].y(), a.row(i).data());
    b(i) = samples[i].z();
  }
  const Eigen::VectorXd c = Eigen::MatrixXd(a).colPivHouseholderQr().solve(b);
  return {c.data(), c.data() + c.size()};
}

}  // namespace

CompensationMap FitVerticalParallax(const cv::Mat& left, const cv::Mat& right, int degree) {
  CompensationMap::CheckDegree(degree, 1, "vertical parallax degree");
  if (left.size() != right.size())
    throw InputError("vertical parallax: left and right images differ in size");
  const cv::Mat l = ToGray8(left, "left image"), r = ToGray8(right, "right image");
  std::vector<cv::Point2f> pts, next;
  const int step = 16, margin = 24;
  for (int y = margin; y < l.rows - margin; y += step) {
    for (int x = margin; x < l.cols - margin; x += step)
      pts.emplace_back(static_cast<float>(x), static_cast<float>(y));
  }
  std::vector<uint8_t> status;
  std::vector<float> err;
  cv::calcOpticalFlowPyrLK(
      l, r, pts, next, status, err, cv::Size(21, 21), 3,
      cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 50, 1e-3));
  CompensationMap c;
  c.degree = degree;
  c.cx_px = (l.cols - 1) / 2.0;
  c.cy_px = (l.rows - 1) / 2.0;
  c.scale_px = std::max(l.cols, l.rows) / 2.0;
  std::vector<Eigen::Vector3d> samples;
  for (size_t i = 0; i < pts.size(); ++i) {
    if (!status[i] || next[i].x < 0 || next[i].x >= l.cols || next[i].y < 0 || next[i].y >= l.rows)
      continue;
    samples.emplace_back((next[i].x - c.cx_px) / c.scale_px, (pts[i].y - c.cy_px) / c.scale_px,
                         next[i].y - pts[i].y);
  }
  const int terms = CompensationMap::TermCount(degree);
  if (static_cast<int>(samples.size()) < 4 * terms) {
    throw InputError(fmt::format("vertical parallax: only {} points tracked, too few for degree {}",
                                 samples.size(), degree));
  }
  for (int pass = 0; pass < 2; ++pass) {
    c.coeffs = FitPolynomial(samples, degree);
    if (pass == 1) break;
    double s2 = 0;
    for (const auto& s : samples) {
      const double e = s.z() - c.At(s.x() * c.scale_px + c.cx_px, s.y() * c.scale_px + c.cy_px);
      s2 += e * e;
    }
    const double sigma = std::sqrt(s2 / samples.size());
    std::vector<Eigen::Vector3d> kept;
    for (const auto& s : samples) {
      if (std::abs(s.z() - c.At(s.x() * c.scale_px + c.cx_px, s.y() * c.scale_px + c.cy_px)) <=
          3 * sigma) {
        kept.push_back(s);
      }
    }
    if (static_cast<int>(kept.size()) >= 4 * terms) samples = std::move(kept);
  }
  return c;
}
void LinearCalibrationOptions::Check() const {
  CompensationMap::CheckDegree(compensation_degree, 2,
                               "LinearCalibrationOptions.compensation_degree");
  CompensationMap::CheckDegree(parallax_degree, 1, "LinearCalibrationOptions.parallax_degree");
  if (!std::isfinite(d_e_mm))
    throw InputError(fmt::format("LinearCalibrationOptions.d_e_mm must be finite, got {}", d_e_mm));
  sgbm.Check();
}

namespace {

void CheckImage(const NamedImage& im, cv::Size size) {
  if (im.image.empty()) throw InputError(fmt::format("'{}': empty image", im.name));
  if (im.image.depth() != CV_8U) throw InputError(fmt::format("image '{}' is not 8-bit", im.name));
  if (im.image.size() != size) {
    throw InputError(fmt::format("'{}' is {}x{}, unlike the board images ({}x{})", im.name,
                                 im.image.cols, im.image.rows, size.width, size.height));
  }
}

}  // namespace

LinearCalibration CalibrateLinear(const LinearCalibrationInputs& in,
                                  const LinearCalibrationOptions& o) {
  o.Check();
  if (in.boards.empty()) throw InputError("the linear calibration needs at least one board image");
  if (in.step_left.size() != in.step_right.size() || in.step_left.size() != in.heights_mm.size()) {
    throw InputError(fmt::format(
        "step images left, right and stage heights must have equal counts (got {}, {}, {})",
        in.step_left.size(), in.step_right.size(), in.heights_mm.size()));
  }
  if (in.step_left.size() < 2)
    throw InputError("the step-height sequence needs at least two steps");
  for (double h : in.heights_mm) {
    if (!std::isfinite(h)) throw InputError("a stage height is not finite");
  }
  const bool flat = !in.flat_left.image.empty() || !in.flat_right.image.empty();
  const cv::Size size = in.boards[0].image.size();
  for (const NamedImage& b : in.boards) CheckImage(b, size);
  for (size_t i = 0; i < in.step_left.size(); ++i) {
    CheckImage(in.step_left[i], size);
    CheckImage(in.step_right[i], size);
  }
  if (flat) {
    CheckImage(in.flat_left, size);
    CheckImage(in.flat_right, size);
  }

  LinearCalibration c;
  std::vector<cv::Mat> boards;
  std::vector<std::string> names;
  for (const NamedImage& b : in.boards) {
    boards.push_back(b.image);
    names.push_back(b.name);
  }
  c.pixel_size = EstimatePixelSize(boards, names, in.board);
  LinearModel& m = c.model;
  m.p_rho_x_mm_per_px = c.pixel_size.p_rho_x_mm_per_px;
  m.p_rho_y_mm_per_px = c.pixel_size.p_rho_y_mm_per_px;
  m.cx_px = c.pixel_size.cx_px;
  m.cy_px = c.pixel_size.cy_px;
  m.d_e_mm = o.d_e_mm;
  m.width_px = size.width;
  m.height_px = size.height;
  if (flat) {
    m.vertical_parallax =
        FitVerticalParallax(in.flat_left.image, in.flat_right.image, o.parallax_degree);
  }
  const RowAlignment align = MakeRowAlignment(m);
  for (size_t i = 0; i < in.step_left.size(); ++i) {
    c.step_disparities_px.push_back(MedianDisparity(
        ComputeDisparity(in.step_left[i].image, align.Apply(in.step_right[i].image), o.sgbm),
        CentralRoi(size)));
  }
  c.response = FitDepthResponse(c.step_disparities_px, in.heights_mm);
  m.h_rho_px_per_mm = c.response.h_rho_px_per_mm;
  if (flat) {
    const cv::Mat z = DepthMap(
        m, ComputeDisparity(in.flat_left.image, align.Apply(in.flat_right.image), o.sgbm), false);
    m.compensation = FitCompensation(z, o.compensation_degree, m.cx_px, m.cy_px);
  }
  m.Check();
  return c;
}

nlohmann::json CalibrationReport(const LinearCalibration& c) {
  const LinearModel& m = c.model;
  return {
      {"P_rho_x_mm_per_px", m.p_rho_x_mm_per_px},
      {"P_rho_y_mm_per_px", m.p_rho_y_mm_per_px},
      {"principal_point_px", {m.cx_px, m.cy_px}},
      {"principal_point_source", c.pixel_size.principal_point_source},
      {"boards_used", c.pixel_size.used},
      {"boards_failed", c.pixel_size.failed},
      {"h_rho_px_per_mm", m.h_rho_px_per_mm},
      {"d_e_mm", m.d_e_mm},
      {"step_fit",
       {{"r2", c.response.fit.r2}, {"rmse_mm", c.response.rmse_mm}, {"mae_mm", c.response.mae_mm}}},
      {"compensation_degree", m.compensation.degree},
      {"vertical_parallax_degree", m.vertical_parallax.degree}};
}

}  // namespace twin::pipeline
