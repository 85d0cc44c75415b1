// The conventional pinhole stereo model: OpenCV calibration, rectification, reconstruction.
#include "pipeline/calibration/pinhole_calibration.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/calibration/stage_distance.hpp"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {
namespace {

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

// The plate the model reconstructs from one pair: its distance (mm) from the left and the right
// perspective centres, from a least-squares plane through the points (once more without those
// beyond 3 robust standard deviations: mismatches at the plate's edge).
void PlateDistances(const PinholeStereo& s, const cv::Mat& left, const cv::Mat& right,
                    const SgbmOptions& sgbm, double* to_left, double* to_right) {
  const PinholeDepth d = ReconstructPinhole(s, MakeRectifyMaps(s), left, right, sgbm);
  std::vector<Eigen::Vector3d> pts;
  for (int y = 0; y < d.xyz.rows; y += 2) {
    const cv::Vec3f* p = d.xyz.ptr<cv::Vec3f>(y);
    for (int x = 0; x < d.xyz.cols; x += 2)
      if (std::isfinite(p[x][2])) pts.emplace_back(p[x][0], p[x][1], p[x][2]);
  }
  if (pts.size() < 1000) {
    throw InputError(fmt::format(
        "stage images: the boards' model reconstructs only {} points of the plate (need 1000)",
        pts.size()));
  }
  Eigen::Vector3d c, n;
  auto fit = [&](const std::vector<Eigen::Vector3d>& v) {
    c.setZero();
    for (const auto& p : v) c += p;
    c /= static_cast<double>(v.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto& p : v) cov += (p - c) * (p - c).transpose();
    n = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvectors().col(0);
  };
  fit(pts);
  std::vector<double> res;
  for (const auto& p : pts) res.push_back(std::abs(n.dot(p - c)));
  std::vector<double> sorted = res;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double limit = 3 * 1.4826 * sorted[sorted.size() / 2];
  std::vector<Eigen::Vector3d> kept;
  for (size_t i = 0; i < pts.size(); ++i)
    if (res[i] <= limit) kept.push_back(pts[i]);
  fit(kept);
  // The right perspective centre in the rectified left frame: R1 (-R^T T).
  Eigen::Matrix3d r, r1;
  Eigen::Vector3d t;
  cv::cv2eigen(s.R, r);
  cv::cv2eigen(s.R1, r1);
  cv::cv2eigen(s.T.reshape(1, 3), t);
  const Eigen::Vector3d right_centre = r1 * (-r.transpose() * t);
  *to_left = std::abs(n.dot(c));
  *to_right = std::abs(n.dot(c - right_centre));
}

// The distortion coefficients that differ from zero by more than 3 standard deviations; the
// others are noise the boards fitted (here: k2 = 12.8 for a lens without distortion), and
// undistorting the stage's images by them moved the plate's measured distance by 0.48 mm.
cv::Mat Significant(const cv::Mat& d, const std::vector<double>& std_dev) {
  cv::Mat out = d.clone();
  for (int i = 0; i < static_cast<int>(out.total()); ++i) {
    double& c = out.at<double>(i);
    if (i >= static_cast<int>(std_dev.size()) || !(std::abs(c) > 3 * std_dev[i])) c = 0;
  }
  return out;
}

// Scales f, T and with them every distance of the model so that it puts the stage's plate where
// the stage's homologies measured it (MeasureStageDistance), iterated because the rays' angles
// change with f too (a second-order effect; at most four rounds).
void ScaleToStage(const StageImages& st, const cv::Vec3d& centroid,
                  const std::function<void(const cv::Vec3d&)>& rectify, PinholeStereo* s) {
  if (st.left.size() != st.heights_mm.size() || st.right.size() != st.heights_mm.size()) {
    throw InputError(fmt::format("stage images: {} left, {} right and {} heights", st.left.size(),
                                 st.right.size(), st.heights_mm.size()));
  }
  std::vector<cv::Mat> ul(st.left.size()), ur(st.right.size());
  for (size_t i = 0; i < st.left.size(); ++i) {
    if (st.left[i].size() != s->image_size || st.right[i].size() != s->image_size) {
      throw InputError(fmt::format("stage images: pair {} is not {}x{}", i, s->image_size.width,
                                   s->image_size.height));
    }
    cv::undistort(st.left[i], ul[i], s->K1, Significant(s->D1, s->D1_std));
    cv::undistort(st.right[i], ur[i], s->K2, Significant(s->D2, s->D2_std));
  }
  // One camera after the other: OpenCV parallelises ECC's warps itself, and the two fits side by
  // side took twice as long (33.7 s against 17.2).
  const StageDistance dl = MeasureStageDistance(ul, st.heights_mm, {}, "stage images (left)");
  const StageDistance dr = MeasureStageDistance(ur, st.heights_mm, {}, "stage images (right)");
  const size_t ref = dl.reference;
  const double href = st.heights_mm[ref];
  s->stage_distance_left_mm = dl.distance_mm;
  s->stage_distance_right_mm = dr.distance_mm;
  double scale = 1, last = 1;
  for (int round = 0; round < 4; ++round) {
    double to_left, to_right;
    PlateDistances(*s, st.left[ref], st.right[ref], st.sgbm, &to_left, &to_right);
    const double sl = dl.distance_mm / (to_left + href), sr = dr.distance_mm / (to_right + href);
    if (round == 0) {
      s->board_distance_left_mm = to_left + href;
      s->board_distance_right_mm = to_right + href;
      if (!(std::abs(sl - 1) <= 0.02 && std::abs(sr - 1) <= 0.02)) {
        throw InputError(fmt::format(
            "stage images: the stage puts the plate at {:.2f} / {:.2f} mm from the cameras at "
            "height 0, the boards at {:.2f} / {:.2f} mm (over 2% apart: heights in the wrong "
            "sense or unit, or a stage that does not move along the plate's normal?)",
            dl.distance_mm, dr.distance_mm, to_left + href, to_right + href));
      }
    }
    const double k = 0.5 * (sl + sr);
    for (cv::Mat* m : {&s->K1, &s->K2}) {
      m->at<double>(0, 0) *= k;
      m->at<double>(1, 1) *= k;
    }
    s->T *= k;
    scale *= k;
    last = k;
    rectify(centroid * scale);
    if (std::abs(k - 1) < 1e-6) break;
  }
  // The last round's change is what the result may still be off by: a scale that has not settled
  // is not reported as a calibration.
  if (!(std::abs(last - 1) < 1e-4)) {
    throw InputError(fmt::format(
        "stage images: the pinhole model's scale did not settle (last change {:.2e})", last - 1));
  }
  s->stage_scale = scale;
}

}  // namespace

PinholeStereo CalibratePinhole(const std::vector<cv::Mat>& left, const std::vector<cv::Mat>& right,
                               const std::vector<std::string>& names, const BoardSpec& board,
                               const StageImages* stage) {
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
                       std::vector<cv::Mat>& r, std::vector<cv::Mat>& t, std::string* source,
                       std::vector<double>* std_dev, double* f_std) {
    cv::Mat std_in, std_ex, per_view;
    double rms = cv::calibrateCamera(obj, img, s.image_size, k, d, r, t, std_in, std_ex, per_view,
                                     cv::CALIB_FIX_K3);
    *source = "calibrateCamera";
    if (!(std_in.at<double>(2) < kPrincipalPointStdPx &&
          std_in.at<double>(3) < kPrincipalPointStdPx)) {
      k.at<double>(0, 2) = (s.image_size.width - 1) / 2.0;
      k.at<double>(1, 2) = (s.image_size.height - 1) / 2.0;
      rms = cv::calibrateCamera(
          obj, img, s.image_size, k, d, r, t, std_in, std_ex, per_view,
          cv::CALIB_FIX_K3 | cv::CALIB_USE_INTRINSIC_GUESS | cv::CALIB_FIX_PRINCIPAL_POINT);
      *source = "image centre";
    }
    // Standard deviations of fx, fy, cx, cy, then the distortion coefficients (k1 k2 p1 p2 k3).
    std_dev->clear();
    for (int i = 4; i < static_cast<int>(std_in.total()) && i < 4 + static_cast<int>(d.total());
         ++i)
      std_dev->push_back(std_in.at<double>(i));
    *f_std = std_in.at<double>(0);
    return rms;
  };
  s.rms_left = calibrate(pl, s.K1, s.D1, rv, tv, &s.principal_point_source_left, &s.D1_std,
                         &s.f_std_left_px);
  cv::Vec3d centroid(0, 0, 0);  // of every board corner, left camera frame
  for (size_t v = 0; v < rv.size(); ++v) {
    cv::Matx33d r;
    cv::Rodrigues(rv[v], r);
    const cv::Vec3d t(tv[v]);
    for (const cv::Point3f& p : pts)
      centroid += (r * cv::Vec3d(p.x, p.y, p.z) + t) / double(rv.size() * pts.size());
  }
  s.rms_right = calibrate(pr, s.K2, s.D2, rv_right, tv_right, &s.principal_point_source_right,
                          &s.D2_std, &s.f_std_right_px);
  cv::Mat e, f;
  s.rms = cv::stereoCalibrate(obj, pl, pr, s.K1, s.D1, s.K2, s.D2, s.image_size, s.R, s.T, e, f,
                              cv::CALIB_FIX_INTRINSIC);
  // No CALIB_ZERO_DISPARITY: turning a 7 degree toe-in parallel moves each view by f tan(7 deg),
  // about 800 px here, so each view needs its own principal point to stay in the frame.
  auto rectify = [&s](const cv::Vec3d& zero_disparity_at) {
    cv::stereoRectify(s.K1, s.D1, s.K2, s.D2, s.image_size, s.R, s.T, s.R1, s.R2, s.P1, s.P2, s.Q,
                      0, 0);
    ShiftZeroDisparityTo(zero_disparity_at, &s);
  };
  rectify(centroid);
  if (stage != nullptr) ScaleToStage(*stage, centroid, rectify, &s);
  return s;
}

PinholeStereo PinholeFromCameras(const cv::Mat& K1, const cv::Mat& D1, const cv::Mat& K2,
                                 const cv::Mat& D2, const cv::Mat& R, const cv::Mat& T,
                                 cv::Size image_size, const cv::Vec3d& zero_disparity_at) {
  // Matrices by shape; vectors (D, T) by their element count, as a row or a column.
  auto check = [](const cv::Mat& m, int rows, int cols, const char* name) {
    const bool vector = rows == 1 || cols == 1;
    const bool shape = vector ? static_cast<int>(m.total()) * m.channels() == rows * cols &&
                                    (m.rows == 1 || m.cols == 1)
                              : m.rows == rows && m.cols == cols && m.channels() == 1;
    if (m.empty() || !shape || !cv::checkRange(m))
      throw InputError(fmt::format("{}: expected a finite {}x{} matrix", name, rows, cols));
  };
  check(K1, 3, 3, "K1");
  check(K2, 3, 3, "K2");
  check(D1, 1, 5, "D1");
  check(D2, 1, 5, "D2");
  check(R, 3, 3, "R");
  check(T, 3, 1, "T");
  if (image_size.width < 1 || image_size.height < 1)
    throw InputError(fmt::format("image size {}x{}", image_size.width, image_size.height));
  PinholeStereo s;
  K1.convertTo(s.K1, CV_64F);
  K2.convertTo(s.K2, CV_64F);
  D1.reshape(1, 1).convertTo(s.D1, CV_64F);
  D2.reshape(1, 1).convertTo(s.D2, CV_64F);
  R.convertTo(s.R, CV_64F);
  T.reshape(1, 3).convertTo(s.T, CV_64F);
  s.image_size = image_size;
  s.principal_point_source_left = s.principal_point_source_right = "given";
  cv::stereoRectify(s.K1, s.D1, s.K2, s.D2, s.image_size, s.R, s.T, s.R1, s.R2, s.P1, s.P2, s.Q, 0,
                    0);
  ShiftZeroDisparityTo(zero_disparity_at, &s);
  return s;
}

RectifyMaps MakeRectifyMaps(const PinholeStereo& s) {
  RectifyMaps m;
  cv::initUndistortRectifyMap(s.K1, s.D1, s.R1, s.P1, s.image_size, CV_32FC1, m.left_x, m.left_y);
  cv::initUndistortRectifyMap(s.K2, s.D2, s.R2, s.P2, s.image_size, CV_32FC1, m.right_x, m.right_y);
  return m;
}
PinholeDepth ReconstructPinhole(const PinholeStereo& s, const RectifyMaps& maps,
                                const cv::Mat& left, const cv::Mat& right,
                                const SgbmOptions& sgbm) {
  if (left.size() != s.image_size || right.size() != s.image_size) {
    throw InputError(fmt::format("the pinhole calibration is for {}x{} images, the pair is {}x{}",
                                 s.image_size.width, s.image_size.height, left.cols, left.rows));
  }
  PinholeDepth d;
  cv::remap(left, d.rectified_left, maps.left_x, maps.left_y, cv::INTER_LINEAR);
  cv::remap(right, d.rectified_right, maps.right_x, maps.right_y, cv::INTER_LINEAR);
  d.disparity = ComputeDisparity(d.rectified_left, d.rectified_right, sgbm);
  cv::reprojectImageTo3D(d.disparity, d.xyz, s.Q, false, CV_32F);
  const cv::Vec3f nan = cv::Vec3f::all(std::numeric_limits<float>::quiet_NaN());
  for (int y = 0; y < d.xyz.rows; ++y) {
    const float* disp = d.disparity.ptr<float>(y);
    cv::Vec3f* p = d.xyz.ptr<cv::Vec3f>(y);
    for (int x = 0; x < d.xyz.cols; ++x) {
      if (!std::isfinite(disp[x]) || !std::isfinite(p[x][2])) p[x] = nan;
    }
  }
  return d;
}

io::ColoredCloud PinholeCloud(const PinholeDepth& d) {
  io::ColoredCloud cloud;
  const cv::Mat& rl = d.rectified_left;
  for (int y = 0; y < d.xyz.rows; ++y) {
    for (int x = 0; x < d.xyz.cols; ++x) {
      const cv::Vec3f p = d.xyz.at<cv::Vec3f>(y, x);
      if (!std::isfinite(p[2])) continue;
      cloud.points_mm.emplace_back(p[0], p[1], p[2]);
      const cv::Vec3b c =
          rl.channels() == 3 ? rl.at<cv::Vec3b>(y, x) : cv::Vec3b::all(rl.at<uint8_t>(y, x));
      cloud.rgb.emplace_back(c[2], c[1], c[0]);
    }
  }
  return cloud;
}

}  // namespace twin::pipeline
