// The conventional pinhole stereo model: OpenCV calibration, rectification, reconstruction.
#include "pipeline/calibration/pinhole_calibration.hpp"

#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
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

}  // namespace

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
