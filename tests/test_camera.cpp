// The camera and rig models against OpenCV's implementation and closed-form geometry.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <numbers>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <vector>

#include "pipeline/io/errors.hpp"
#include "sim/camera.hpp"
#include "sim/rig.hpp"

namespace twin::sim {
namespace {

constexpr double kModelTolPx = 1e-9;   // two implementations of one formula
constexpr double kInverseTol = 1e-12;  // Newton inversion, normalised units
constexpr double kGeometryTolMm = 1e-9;
constexpr double kDeg = std::numbers::pi / 180;

Distortion StrongDistortion() {
  return {.k1 = -0.3, .k2 = 0.12, .k3 = -0.02, .p1 = 1.5e-3, .p2 = -8e-4};
}

TEST(Distortion, UndistortInvertsDistortOverTheImage) {
  const Distortion d = StrongDistortion();
  for (double x = -0.6; x <= 0.6; x += 0.05) {
    for (double y = -0.4; y <= 0.4; y += 0.05) {
      const Eigen::Vector2d u(x, y);
      Eigen::Vector2d back;
      ASSERT_TRUE(Undistort(d, Distort(d, u), &back)) << x << "," << y;
      EXPECT_LT((back - u).norm(), kInverseTol) << x << "," << y;
    }
  }
}

TEST(Distortion, ProjectionMatchesOpenCvProjectPoints) {
  Intrinsics in;
  in.fx_px = 6500;
  in.fy_px = 6480;
  in.cx_px = 481.2;
  in.cy_px = 268.9;
  in.width_px = 960;
  in.height_px = 540;
  in.distortion = {.k1 = 4.0, .k2 = -30.0, .k3 = 100.0, .p1 = 2e-3, .p2 = -1e-3};
  std::vector<cv::Point3d> pts;
  for (double x = -35; x <= 35; x += 7) {
    for (double y = -20; y <= 20; y += 5) pts.emplace_back(x, y, 500 + 0.1 * x);
  }
  cv::Mat k(3, 3, CV_64F);
  cv::eigen2cv(in.K(), k);
  const auto dist = in.distortion.ToOpenCv();
  std::vector<cv::Point2d> cv_px;
  cv::projectPoints(pts, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), k,
                    std::vector<double>(dist.begin(), dist.end()), cv_px);
  for (size_t i = 0; i < pts.size(); ++i) {
    Eigen::Vector2d px;
    ASSERT_TRUE(ProjectToPixel(in, {pts[i].x, pts[i].y, pts[i].z}, &px));
    EXPECT_NEAR(px.x(), cv_px[i].x, kModelTolPx);
    EXPECT_NEAR(px.y(), cv_px[i].y, kModelTolPx);
    // And back: the ray through that pixel passes through the point.
    Eigen::Vector3d ray;
    ASSERT_TRUE(PixelToRay(in, px, &ray));
    EXPECT_NEAR(ray.x() * pts[i].z, pts[i].x, 1e-8);
    EXPECT_NEAR(ray.y() * pts[i].z, pts[i].y, 1e-8);
  }
}

TEST(Rig, PaperDefaultsGiveTheStatedFieldOfView) {
  RigOptions o;
  o.convergence_distance_mm = 499.82;
  const StereoRig rig(o);
  const Intrinsics& in = rig.intrinsics(Side::kLeft);
  EXPECT_EQ(in.width_px, 960);
  EXPECT_EQ(in.height_px, 540);
  EXPECT_NEAR(rig.working_distance_mm(), 75.0 * (1 + 1 / 0.175), 1e-9);
  // The paper's field of view, 73.85 x 41.54 mm, at the working distance.
  EXPECT_NEAR(in.width_px * rig.working_distance_mm() / in.fx_px, 73.85, 0.01);
  EXPECT_NEAR(in.height_px * rig.working_distance_mm() / in.fy_px, 41.54, 0.01);
  // Principal point at the image centre.
  EXPECT_DOUBLE_EQ(in.cx_px, 479.5);
  EXPECT_DOUBLE_EQ(in.cy_px, 269.5);
}

TEST(Rig, FramesFollowDesignMd) {
  RigOptions o;
  o.baseline_mm = 135;
  o.convergence_half_angle_deg = 7;
  const StereoRig rig(o);
  const double phi = 7 * kDeg;
  EXPECT_NEAR(rig.convergence_distance_mm(), 67.5 / std::tan(phi), kGeometryTolMm);  // ~549.7 mm
  const Eigen::Isometry3d& l = rig.rig_from_cam(Side::kLeft);
  const Eigen::Isometry3d& r = rig.rig_from_cam(Side::kRight);
  EXPECT_LT((l.translation() - Eigen::Vector3d(-67.5, 0, 0)).norm(), kGeometryTolMm);
  EXPECT_LT((r.translation() - Eigen::Vector3d(67.5, 0, 0)).norm(), kGeometryTolMm);
  EXPECT_LT((l.linear().col(2) - Eigen::Vector3d(std::sin(phi), 0, std::cos(phi))).norm(),
            kGeometryTolMm);
  EXPECT_LT((r.linear().col(2) - Eigen::Vector3d(-std::sin(phi), 0, std::cos(phi))).norm(),
            kGeometryTolMm);
  EXPECT_NEAR(l.linear().determinant(), 1.0, 1e-12);
  EXPECT_NEAR(r.linear().determinant(), 1.0, 1e-12);
  // The convergence point lies on both optical axes: it projects to both principal points.
  const Eigen::Vector3d conv(0, 0, rig.convergence_distance_mm());
  for (Side s : {Side::kLeft, Side::kRight}) {
    Eigen::Vector2d px;
    ASSERT_TRUE(ProjectToPixel(rig.intrinsics(s), rig.rig_from_cam(s).inverse() * conv, &px));
    EXPECT_NEAR(px.x(), rig.intrinsics(s).cx_px, 1e-9);
    EXPECT_NEAR(px.y(), rig.intrinsics(s).cy_px, 1e-9);
  }
  // The paper's left projection: x_l = (x_o + B/2) cos(phi) - z_o sin(phi), z_l likewise.
  const Eigen::Vector3d p(3.0, -2.0, 540.0);
  const Eigen::Vector3d pl = l.inverse() * p;
  EXPECT_NEAR(pl.x(), (p.x() + 67.5) * std::cos(phi) - p.z() * std::sin(phi), kGeometryTolMm);
  EXPECT_NEAR(pl.z(), (p.x() + 67.5) * std::sin(phi) + p.z() * std::cos(phi), kGeometryTolMm);
}

TEST(Rig, BaselineFollowsFromConvergenceDistance) {
  RigOptions o;
  o.convergence_distance_mm = 500;
  o.convergence_half_angle_deg = 5;
  EXPECT_NEAR(StereoRig(o).baseline_mm(), 2 * 500 * std::tan(5 * kDeg), kGeometryTolMm);
}

TEST(Rig, CheckRejectsBadOptions) {
  RigOptions both;
  both.baseline_mm = 100;
  both.convergence_distance_mm = 500;
  EXPECT_THROW(both.Check(), InputError);
  RigOptions none;
  EXPECT_THROW(none.Check(), InputError);
  RigOptions zero_width;
  zero_width.baseline_mm = 100;
  zero_width.sensor.width_px = 0;
  EXPECT_THROW(zero_width.Check(), InputError);
  RigOptions negative_pitch;
  negative_pitch.baseline_mm = 100;
  negative_pitch.sensor.pixel_pitch_um = -1;
  EXPECT_THROW(negative_pitch.Check(), InputError);
}

}  // namespace
}  // namespace twin::sim
