#include "pipeline/calibration/lm_to_camera.hpp"

#include <Eigen/Dense>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {

Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

LmToCamera FitLmToCamera(const PinholeStereo& s, const LinearModel& lm, bool deshear,
                         double half_depth_mm, cv::Rect region) {
  if (region.empty()) region = cv::Rect(cv::Point(0, 0), s.image_size);
  if (s.K1.empty() || s.K2.empty() || s.R.empty() || s.T.empty()) {
    throw InputError("pinhole calibration lacks K1, K2, R or T");
  }
  lm.Check();
  if (s.image_size.width <= 0 || s.image_size.height <= 0) {
    throw InputError("pinhole calibration has no image size");
  }
  if (s.image_size != cv::Size(lm.width_px, lm.height_px)) {
    throw InputError(
        fmt::format("pinhole calibration is for {}x{} images, the linear model for {}x{}",
                    s.image_size.width, s.image_size.height, lm.width_px, lm.height_px));
  }
  Eigen::Matrix3d r;
  Eigen::Vector3d t;
  cv::Mat r64, t64;
  s.R.convertTo(r64, CV_64F);
  s.T.convertTo(t64, CV_64F);
  cv::cv2eigen(r64, r);
  cv::cv2eigen(t64.reshape(1, 3), t);
  // Where the axes meet: closest points of the left axis (0, 0, z) and the right one.
  const Eigen::Vector3d cr = -r.transpose() * t, ar = r.transpose() * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d al = Eigen::Vector3d::UnitZ();
  const double b = al.dot(ar), d = al.dot(-cr), e = ar.dot(-cr);
  const double z0 = (b * e - d) / (1 - b * b);
  if (!(z0 > 0) || !std::isfinite(z0)) {
    throw InputError("pinhole calibration: the optical axes do not cross in front of the cameras");
  }
  // Sample the working volume along left-image rays.
  cv::Mat k1;
  s.K1.convertTo(k1, CV_64F);
  std::vector<cv::Point3d> pts;
  for (int iy = 0; iy < 9; ++iy) {
    for (int ix = 0; ix < 9; ++ix) {
      const double u = region.x + (0.05 + 0.9 * ix / 8.0) * region.width,
                   v = region.y + (0.05 + 0.9 * iy / 8.0) * region.height;
      const double x = (u - k1.at<double>(0, 2)) / k1.at<double>(0, 0),
                   y = (v - k1.at<double>(1, 2)) / k1.at<double>(1, 1);
      for (int iz = -3; iz <= 3; ++iz) {
        const double z = z0 + half_depth_mm * iz / 3.0;
        pts.emplace_back(x * z, y * z, z);
      }
    }
  }
  std::vector<cv::Point2d> pl, pr;
  cv::Mat rvec;
  cv::Rodrigues(r64, rvec);
  cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), s.K1, s.D1, pl);
  cv::projectPoints(pts, rvec, t64, s.K2, s.D2, pr);
  // Least squares: cam = A lm + c, 12 unknowns, one row block per point.
  Eigen::MatrixXd a(pts.size(), 4);
  Eigen::MatrixXd rhs(pts.size(), 3);
  for (size_t i = 0; i < pts.size(); ++i) {
    const double disp = pl[i].x - pr[i].x;
    const Eigen::Vector3d q = LmPoint(lm, pl[i].x, pl[i].y, disp, {true, deshear});
    a.row(static_cast<Eigen::Index>(i)) << q.x(), q.y(), q.z(), 1;
    rhs.row(static_cast<Eigen::Index>(i)) << pts[i].x, pts[i].y, pts[i].z;
  }
  const Eigen::MatrixXd sol = a.colPivHouseholderQr().solve(rhs);  // 4 x 3
  LmToCamera out;
  out.cam_left_from_lm.linear() = sol.topRows<3>().transpose();
  out.cam_left_from_lm.translation() = sol.row(3).transpose();
  out.fit_rms_mm = std::sqrt((a * sol - rhs).squaredNorm() / static_cast<double>(pts.size()));
  out.convergence_z_mm = z0;
  if (!out.cam_left_from_lm.matrix().allFinite()) {
    throw InputError("pinhole and linear calibrations give no usable lm-to-camera map");
  }
  return out;
}

}  // namespace twin::pipeline
