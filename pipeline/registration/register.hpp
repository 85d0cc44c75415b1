// The paper's registration scheme: a pre-operative model cloud (source; Cloud A, its points
// painted in their class's label colour, e.g. in the skull frame) aligned to a label-coloured
// reconstructed cloud (target; Cloud B, e.g. in the linear model's lm frame). A RANSAC start over
// FPFH correspondences (PCL), restricted to points of the same class and to orientations the head
// holder allows, then colored ICP (Park et al. 2017). Millimetres; the result maps source
// coordinates into the target's frame, whatever those frames are.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <string>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/icp.hpp"

namespace twin::pipeline {

// The orientation the model can have in the target frame: a nominal rotation (target_from_source)
// and bounds on the deviation D = R nominal^T, split into a twist about the target's z axis (the
// optical axis for a camera-like frame: the model's 2-D orientation in the image) and a tilt of
// the z axis.
struct OrientationConstraint {
  bool enabled = false;
  Eigen::Matrix3d nominal = Eigen::Matrix3d::Identity();
  double max_twist_deg = 30;
  double max_tilt_deg = 20;

  bool Allows(const Eigen::Matrix3d& target_from_source) const;
  // Twist about z and tilt of z of the deviation from nominal, degrees.
  static void Decompose(const Eigen::Matrix3d& deviation, double* twist_deg, double* tilt_deg);
};

struct RansacOptions {
  double voxel_mm = 0.2;           // both clouds are thinned to this grid first
  double normal_radius_mm = 0.6;   // for the normals FPFH needs
  double feature_radius_mm = 1.5;  // FPFH support
  bool same_class = true;          // correspondences only between points of equal label
  int iterations = 5000;           // hypotheses drawn (3 correspondences each)
  double inlier_mm = 0.3;          // a correspondence agrees with a hypothesis within this
  double edge_similarity = 0.9;    // prerejection: sampled edge lengths agree within 10%
  uint64_t seed = 1;               // the draws depend on nothing else
  OrientationConstraint constraint;
};

struct RegistrationOptions {
  RansacOptions ransac;
  // Colored ICP with correspondences inside each class, the photometric term weighted 0.1: on
  // the twin's skull sequence this beat Open3D's default 0.968 and class-blind correspondences
  // (README, registration).
  IcpOptions icp{.colored = true, .lambda_geometric = 0.9, .same_class = true};
  double icp_voxel_mm = 0.1;  // grid of the clouds ICP works on
  double icp_normal_radius_mm = 0.4;
  // Coarse to fine: ICP runs with each of these correspondence distances in turn.
  std::vector<double> icp_max_correspondence_mm = {0.8, 0.3, 0.15};
  // Region of interest (source frame, mm; radius 0: none): after the global ICP, a last ICP on
  // the target points that fall within it, so that a model of another individual fits best
  // where it matters (e.g. bregma and a planned craniotomy).
  Eigen::Vector3d roi_center_mm = Eigen::Vector3d::Zero();
  double roi_radius_mm = 0;
  // The region's ICP weighs the class borders (the photometric term) more: few borders remain in
  // a small region, and the geometric term alone slides along the vault in grid steps.
  double roi_lambda_geometric = 0.5;
  // ICP turning its start by more than this means the start was wrong ("divergence"), deg.
  double max_icp_turn_deg = 45;
  size_t min_points = 30;    // fewer after thinning: failure "too few points"
  double min_fitness = 0.3;  // final fitness below this: failure "no consensus"
  // Normals of each cloud point towards its viewpoint (its own frame): the model's outside and
  // the camera's side of the reconstruction.
  Eigen::Vector3d source_viewpoint = Eigen::Vector3d(0, 0, 1e6);
  Eigen::Vector3d target_viewpoint = Eigen::Vector3d(0, 0, -1e6);
};

// The source (model) prepared once for many targets (a sequence): thinned clouds, normals, FPFH
// features per class and the ICP structures. Throws InputError for a cloud that is empty or has
// non-finite points.
class PreparedModel {
 public:
  PreparedModel(const io::ColoredCloud& source, const RegistrationOptions& options);
  ~PreparedModel();
  PreparedModel(PreparedModel&&) noexcept;

  struct Impl;
  const Impl& impl() const { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

struct RegistrationResult {
  bool success = false;
  std::string reason;  // why it failed: too few points, no consensus, divergence
  Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d initial_target_from_source = Eigen::Isometry3d::Identity();  // RANSAC's
  double fitness = 0;         // fraction of target points with a model point within reach
  double inlier_rmse_mm = 0;  // of those pairs
  int ransac_inliers = 0, correspondences = 0, ransac_iterations = 0, icp_iterations = 0;
  int starts_tried = 0;  // RANSAC hypotheses ICP refined until one held (up to 3)
  size_t source_points = 0, target_points = 0;  // after thinning for RANSAC
  double ransac_ms = 0, icp_ms = 0, total_ms = 0;
};

// Never throws on small, empty or hopeless targets: success false and a reason instead. Throws
// InputError only for non-finite points.
RegistrationResult Register(const PreparedModel& model, const io::ColoredCloud& target,
                            const RegistrationOptions& options);

// Points on a grid of `voxel_mm`: the centroid of each occupied cell, its mean colour and its most
// frequent label. Deterministic (cells in sorted order).
io::ColoredCloud VoxelDownsample(const io::ColoredCloud& cloud, double voxel_mm);

// Reads a PLY point cloud (ASCII or binary, any property order; via PCL): x y z, colour (red
// green blue, or none: grey), and `label` when present. Throws InputError naming the file.
io::ColoredCloud ReadPly(const std::filesystem::path& path);

}  // namespace twin::pipeline
