// Exact geometry of rendered frames: the ground truth that estimates are scored against
// (DESIGN.md rule 2: ground truth meets estimates only in validation). Frames: rig, cam_left,
// skull (bregma origin), lm and lm' (the linear model's, desheared); mm.
#pragma once

#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <vector>

#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "sim/renderer.hpp"
#include "sim/rig.hpp"
#include "sim/skull.hpp"

namespace twin::validation {

// A rigid transform from the project's JSON form (4 rows of 4 numbers, row-major); throws
// std::invalid_argument saying what is wrong (shape, last row, not a rotation).
Eigen::Isometry3d RigidFromJson(const nlohmann::json& rows);

// The two cameras as a frame's cameras.json gives them. Of(rig) goes through the same JSON, so
// scores computed in memory and from the files use identical numbers.
struct RigCameras {
  sim::Intrinsics left, right;
  Eigen::Isometry3d right_from_left = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d rig_from_left = Eigen::Isometry3d::Identity();
  double convergence_distance_mm = 0;  // d_c: where the optical axes cross, along rig z

  static RigCameras Of(const sim::StereoRig& rig);
  // Throws InputError naming `source` for a missing or malformed entry.
  static RigCameras FromJson(const nlohmann::json& cameras, const std::string& source);
};

// The pinhole model of the two exact cameras (K, distortion and right_from_left through
// pipeline::PinholeFromCameras), rectified as `calibrate pinhole` rectifies, zero disparity at
// `zero_disparity_at` (left camera frame, mm): a calibration without a calibration's errors.
pipeline::PinholeStereo ExactPinhole(const RigCameras& cameras, const cv::Vec3d& zero_disparity_at);

// Rig z (mm) of every left pixel's surface point, from the exact left depth map; NaN where
// nothing was hit. CV_64F.
cv::Mat RigDepthOfLeftPixels(const RigCameras& rig, const cv::Mat& depth_left_mm);

// Where the calibrated linear model puts a left-camera point, given its exact projections in both
// cameras (the exact disparity): lm, or lm' when `deshear`.
struct LmMapper {
  RigCameras rig;
  const pipeline::LinearModel& m;
  bool deshear = false;
  // False when the point does not project into both cameras.
  bool Map(const Eigen::Vector3d& p_in_left, Eigen::Vector3d* p_in_lm) const;
};

// The best rigid lm_from_skull for the exact mapping of the model's labelled points (the classes
// Cloud B holds; every 7th point when the model has no labels); *rms (mm) says how far the lm
// frame is from rigid over them.
Eigen::Isometry3d TruthInLm(const LmMapper& map, const Eigen::Isometry3d& cam_left_from_skull,
                            const io::ColoredCloud& model, double* rms);

// The paper's pre-operative Cloud A of a skull: points every `spacing_mm` on the outer surface
// (skull frame), each in its class's label colour (assets/labels.json) and with its label.
io::ColoredCloud CloudA(const sim::SkullSurface& skull, double spacing_mm);

// A circular craniotomy planned on the skull (skull frame: bregma origin, +x right, +y rostral).
// `mscs-twin skull` writes it to plan.json; the registration experiment scores the rim with it.
struct CraniotomyPlan {
  Eigen::Vector2d center_mm = Eigen::Vector2d(2, -2);  // x, y from bregma
  double radius_mm = 1.5;
  int rim_points = 72;  // evenly spaced from +x, counter-clockwise seen from dorsal

  // Throws InputError naming the field.
  void Check() const;
  // The rim's angle (deg) and point on the outer surface of `skull`, in the skull frame.
  double RimAngleDeg(int k) const { return 360.0 * k / rim_points; }
  std::vector<Eigen::Vector3d> Rim(const sim::SkullSurface& skull) const;
};

// plan.json of `mscs-twin skull`: the craniotomy, and its rim with the bone thickness measured
// on the skull (null where the inner table was not found). Throws InputError when the rim leaves
// the vault.
nlohmann::json PlanJson(const CraniotomyPlan& plan, const sim::SkullSurface& skull);

}  // namespace twin::validation
