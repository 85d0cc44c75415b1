#include "pipeline/stereo/calibration.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/persistence.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>
#include <regex>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::pipeline {
namespace {

constexpr double kPrincipalPointStdPx = 3.0;

std::vector<cv::Point3f> BoardPoints(const BoardSpec& b) {
  std::vector<cv::Point3f> pts;
  for (int j = 0; j < b.inner_corners.height; ++j) {
    for (int i = 0; i < b.inner_corners.width; ++i) {
      pts.emplace_back(static_cast<float>(i * b.square_mm), static_cast<float>(j * b.square_mm),
                       0.0f);
    }
  }
  return pts;
}

// A converged rig rectified to parallel views has disparities of f B / Z, over 1000 px at a
// microscope's working distance. Shifting the right principal point by the disparity of the
// calibration boards' centroid makes the disparity zero where the boards were, so the raw pair's
// small search range serves the rectified pair too; Q is rebuilt to match, so the geometry is
// unchanged. (The crossing of the calibrated optical axes would be the natural choice, but with
// near-orthographic optics the principal points, and so the axes, are too poorly determined.)
void ShiftZeroDisparityTo(const cv::Vec3d& p_left, PinholeStereo* s) {
  const cv::Vec3d p_rect(cv::Mat(s->R1 * cv::Mat(p_left)));
  if (p_rect[2] <= 0) return;
  const double f = s->P1.at<double>(0, 0);
  const double tx =
      s->P2.at<double>(0, 3) / s->P2.at<double>(0, 0);  // baseline, signed, rectified frame
  const double d0 = (s->P1.at<double>(0, 2) - s->P2.at<double>(0, 2)) - f * tx / p_rect[2];
  s->P2.at<double>(0, 2) += d0;
  s->Q.at<double>(3, 3) = (s->P1.at<double>(0, 2) - s->P2.at<double>(0, 2)) / tx;
}

}  // namespace

BoardSpec ParseBoard(const std::string& text, double square_mm) {
  static const std::regex re(R"((\d+)[xX](\d+))");
  std::smatch m;
  if (!std::regex_match(text, m, re)) {
    throw InputError(
        fmt::format("--board '{}': expected COLSxROWS of inner corners, e.g. 9x6", text));
  }
  BoardSpec b{{std::stoi(m[1]), std::stoi(m[2])}, square_mm};
  if (b.inner_corners.width < 2 || b.inner_corners.height < 2) {
    throw InputError(fmt::format("--board '{}': needs at least 2x2 inner corners", text));
  }
  if (!(square_mm > 0)) throw InputError(fmt::format("--square-mm must be > 0, got {}", square_mm));
  return b;
}

bool DetectCorners(const cv::Mat& image, cv::Size inner, std::vector<cv::Point2f>* corners) {
  const cv::Mat gray = ToGray8(image, "checkerboard image");
  if (!cv::findChessboardCorners(gray, inner, *corners,
                                 cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE)) {
    return false;
  }
  // Window: a third of the smallest corner spacing, at least 3 px, so it stays inside a square.
  double spacing = 1e9;
  for (int j = 0; j < inner.height; ++j) {
    for (int i = 0; i + 1 < inner.width; ++i) {
      const cv::Point2f d = (*corners)[j * inner.width + i + 1] - (*corners)[j * inner.width + i];
      spacing = std::min(spacing, static_cast<double>(std::hypot(d.x, d.y)));
    }
  }
  const int win = std::clamp(static_cast<int>(spacing / 3), 3, 15);
  cv::cornerSubPix(gray, *corners, cv::Size(win, win), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 1e-4));
  return true;
}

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
  if (degree < 2)
    throw InputError(fmt::format("--compensation-degree must be >= 2, got {}", degree));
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

PinholeStereo CalibratePinhole(const std::vector<cv::Mat>& left, const std::vector<cv::Mat>& right,
                               const std::vector<std::string>& names, const BoardSpec& board) {
  if (left.size() != right.size()) {
    throw InputError(fmt::format("{} left images but {} right images", left.size(), right.size()));
  }
  PinholeStereo s;
  std::vector<std::vector<cv::Point2f>> pl, pr;
  std::vector<std::vector<cv::Point3f>> obj;
  const std::vector<cv::Point3f> pts = BoardPoints(board);
  for (size_t k = 0; k < left.size(); ++k) {
    if (left[k].size() != right[k].size() || (k > 0 && left[k].size() != s.image_size)) {
      throw InputError(fmt::format("pair '{}': image sizes differ ({}x{} and {}x{})", names[k],
                                   left[k].cols, left[k].rows, right[k].cols, right[k].rows));
    }
    s.image_size = left[k].size();
    std::vector<cv::Point2f> cl, cr;
    if (!DetectCorners(left[k], board.inner_corners, &cl) ||
        !DetectCorners(right[k], board.inner_corners, &cr)) {
      s.failed.push_back(names[k]);
      continue;
    }
    pl.push_back(cl);
    pr.push_back(cr);
    obj.push_back(pts);
    s.used.push_back(names[k]);
  }
  if (s.used.size() < 3) {
    throw InputError(
        fmt::format("the board was found in both images of only {} pairs (need 3); failed: {}",
                    s.used.size(), fmt::join(s.failed, ", ")));
  }
  std::vector<cv::Mat> rv, tv, rv_right, tv_right;
  // k3 fixed at 0, the usual choice for ordinary lenses: it mostly fits noise and extrapolates
  // badly. A principal point the views do not pin down (standard deviation over 3 px: long
  // focal lengths and small fields) is fixed at the image centre rather than left to trade
  // against the extrinsics, which turns the camera frame (measured: 31 px off, 2.4 mm at 500 mm).
  auto calibrate = [&](const std::vector<std::vector<cv::Point2f>>& img, cv::Mat& k, cv::Mat& d,
                       std::vector<cv::Mat>& r, std::vector<cv::Mat>& t, std::string* source) {
    cv::Mat std_in, std_ex, per_view;
    double rms = cv::calibrateCamera(obj, img, s.image_size, k, d, r, t, std_in, std_ex, per_view,
                                     cv::CALIB_FIX_K3);
    *source = "calibrateCamera";
    if (!(std_in.at<double>(2) < kPrincipalPointStdPx &&
          std_in.at<double>(3) < kPrincipalPointStdPx)) {
      k.at<double>(0, 2) = (s.image_size.width - 1) / 2.0;
      k.at<double>(1, 2) = (s.image_size.height - 1) / 2.0;
      rms = cv::calibrateCamera(
          obj, img, s.image_size, k, d, r, t,
          cv::CALIB_FIX_K3 | cv::CALIB_USE_INTRINSIC_GUESS | cv::CALIB_FIX_PRINCIPAL_POINT);
      *source = "image centre";
    }
    return rms;
  };
  s.rms_left = calibrate(pl, s.K1, s.D1, rv, tv, &s.principal_point_source_left);
  cv::Vec3d centroid(0, 0, 0);  // of every board corner, left camera frame
  for (size_t v = 0; v < rv.size(); ++v) {
    cv::Matx33d r;
    cv::Rodrigues(rv[v], r);
    const cv::Vec3d t(tv[v]);
    for (const cv::Point3f& p : pts)
      centroid += (r * cv::Vec3d(p.x, p.y, p.z) + t) / double(rv.size() * pts.size());
  }
  s.rms_right = calibrate(pr, s.K2, s.D2, rv_right, tv_right, &s.principal_point_source_right);
  cv::Mat e, f;
  s.rms = cv::stereoCalibrate(obj, pl, pr, s.K1, s.D1, s.K2, s.D2, s.image_size, s.R, s.T, e, f,
                              cv::CALIB_FIX_INTRINSIC);
  // No CALIB_ZERO_DISPARITY: turning a 7 degree toe-in parallel moves each view by f tan(7 deg),
  // about 800 px here, so each view needs its own principal point to stay in the frame.
  cv::stereoRectify(s.K1, s.D1, s.K2, s.D2, s.image_size, s.R, s.T, s.R1, s.R2, s.P1, s.P2, s.Q, 0,
                    0);
  ShiftZeroDisparityTo(centroid, &s);
  return s;
}

void WritePinholeStereo(const std::filesystem::path& path, const PinholeStereo& s) {
  cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "model"
     << "pinhole";
  fs << "image_width" << s.image_size.width << "image_height" << s.image_size.height;
  fs << "K1" << s.K1 << "D1" << s.D1 << "K2" << s.K2 << "D2" << s.D2 << "R" << s.R << "T" << s.T;
  fs << "R1" << s.R1 << "R2" << s.R2 << "P1" << s.P1 << "P2" << s.P2 << "Q" << s.Q;
  fs << "rms" << s.rms << "rms_left" << s.rms_left << "rms_right" << s.rms_right;
  io::WriteFileAtomic(path, fs.releaseAndGetString());
}

namespace {

cv::FileStorage OpenCalibration(const std::filesystem::path& path) {
  const std::string text = io::ReadFile(path);
  cv::FileStorage fs;
  try {
    fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY);
  } catch (const cv::Exception& e) {
    throw InputError(fmt::format("calibration file '{}' is not OpenCV YAML", path.string()));
  }
  if (!fs.isOpened())
    throw InputError(fmt::format("calibration file '{}' cannot be parsed", path.string()));
  return fs;
}

}  // namespace

PinholeStereo ReadPinholeStereo(const std::filesystem::path& path) {
  cv::FileStorage fs = OpenCalibration(path);
  PinholeStereo s;
  auto mat = [&](const char* key) {
    cv::Mat m;
    try {
      fs[key] >> m;
    } catch (const cv::Exception&) {
      throw InputError(
          fmt::format("calibration file '{}': field '{}' is not a matrix", path.string(), key));
    }
    if (m.empty())
      throw InputError(fmt::format("calibration file '{}' has no field '{}'", path.string(), key));
    return m;
  };
  s.K1 = mat("K1");
  s.D1 = mat("D1");
  s.K2 = mat("K2");
  s.D2 = mat("D2");
  s.R = mat("R");
  s.T = mat("T");
  s.R1 = mat("R1");
  s.R2 = mat("R2");
  s.P1 = mat("P1");
  s.P2 = mat("P2");
  s.Q = mat("Q");
  if (fs["image_width"].empty() || fs["image_height"].empty()) {
    throw InputError(fmt::format("calibration file '{}' has no field 'image_width'/'image_height'",
                                 path.string()));
  }
  fs["image_width"] >> s.image_size.width;
  fs["image_height"] >> s.image_size.height;
  fs["rms"] >> s.rms;
  return s;
}

RectifyMaps MakeRectifyMaps(const PinholeStereo& s) {
  RectifyMaps m;
  cv::initUndistortRectifyMap(s.K1, s.D1, s.R1, s.P1, s.image_size, CV_32FC1, m.left_x, m.left_y);
  cv::initUndistortRectifyMap(s.K2, s.D2, s.R2, s.P2, s.image_size, CV_32FC1, m.right_x, m.right_y);
  return m;
}

std::string CalibrationKind(const std::filesystem::path& path) {
  cv::FileStorage fs = OpenCalibration(path);
  std::string model;
  if (!fs["model"].empty()) fs["model"] >> model;
  if (model == "linear") return model;
  // Files from other tools with OpenCV's stereo names count as pinhole.
  if (model == "pinhole" || (!fs["Q"].empty() && !fs["P1"].empty())) return "pinhole";
  throw InputError(fmt::format("calibration file '{}' holds neither a linear nor a pinhole model",
                               path.string()));
}

}  // namespace twin::pipeline
