// Fine registration: colored ICP after Park, Zhou and Koltun, "Colored Point Cloud Registration
// Revisited" (ICCV 2017), and plain point-to-plane ICP as its geometric special case. Eigen and a
// nanoflann k-d tree; no PCL. All clouds in millimetres; frames are the caller's.
#pragma once

#include <Eigen/Geometry>
#include <memory>
#include <vector>

#include "pipeline/io/ply.hpp"

namespace twin::pipeline {

struct IcpOptions {
  bool colored = true;              // joint geometric + photometric term; false: point-to-plane
  double lambda_geometric = 0.968;  // weight of the geometric term, [0, 1] (Park et al., Open3D)
  // The geometric residual is measured in units of this length (> 0): Park et al.'s objective
  // adds squared distances (mm^2 here) to squared intensity differences (unitless), so the
  // balance lambda_geometric sets depends on the length unit. 1: their objective in mm, as the
  // skull's settings were chosen; a cloud 1000x larger keeps the balance with 1000x this.
  double geometric_scale_mm = 1;
  // Correspondences only between points of equal label (when both clouds have labels; else
  // ignored). With label colours of equal intensity the photometric term alone cannot tell
  // classes apart.
  bool same_class = false;
  double max_correspondence_mm = 0.5;  // pairs farther apart are not used; > 0
  int max_iterations = 30;             // >= 0
  // Stop when both the inlier RMSE and the fitness change by less than these (relative; finite,
  // negative: never stop early).
  double relative_rmse = 1e-6, relative_fitness = 1e-6;
  // RunIcpStages: the stages before the last stop when both change by less than this instead
  // (relative; negative: as the last). They only bring the pose within the next, shorter reach.
  double coarse_relative = -1;

  void Check() const;  // throws InputError naming the field
};

// Open3D's threshold: a colour gradient needs the point and at least 3 neighbours.
inline constexpr size_t kMinIcpGradientNeighbours = 4;

// The fixed cloud of an ICP, prepared once and reused for many sources (e.g. the pre-operative
// model over a sequence): a k-d tree (per class too), normals and the intensity gradient of every
// point in its tangent plane. Intensity is the mean of R, G and B in [0, 1].
class IcpTarget {
 public:
  // normal_radius_mm: neighbourhood for normals and gradients; the gradient uses only the
  // nearest gradient_neighbours points of it (the point itself included; 0: all). Throws
  // InputError when the cloud has fewer than 10 points or gradient_neighbours is 1 to 3. Normals
  // are oriented towards `viewpoint`.
  IcpTarget(const io::ColoredCloud& cloud, double normal_radius_mm,
            const Eigen::Vector3d& viewpoint = Eigen::Vector3d(0, 0, 1e6),
            size_t gradient_neighbours = 0);
  ~IcpTarget();
  IcpTarget(IcpTarget&&) noexcept;
  IcpTarget& operator=(IcpTarget&&) noexcept;

  size_t size() const;
  const std::vector<Eigen::Vector3d>& normals() const;
  const std::vector<Eigen::Vector3d>& gradients() const;  // d intensity / d position, 1/mm

  struct Impl;
  const Impl& impl() const { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

struct IcpResult {
  Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
  double fitness = 0;         // fraction of source points with a correspondence
  double inlier_rmse_mm = 0;  // RMS distance of those correspondences
  int iterations = 0;
  bool converged = false;
};

// Moves `source` onto `target` starting from `init` (target_from_source). Deterministic. Throws
// InputError for bad options (IcpOptions::Check); never throws on small, empty or malformed
// source clouds or a non-finite `init`: fitness 0 and converged false instead.
IcpResult RunIcp(const io::ColoredCloud& source, const IcpTarget& target,
                 const Eigen::Isometry3d& init, const IcpOptions& options);

// How `source` moved by `pose` (target_from_source) lies on `target`: each source point's nearest
// target point within reach_mm (of its class when same_class and both carry labels).
struct FitQuality {
  double fitness = 0, rmse_mm = 0;  // as IcpResult's
  // The smallest eigenvalue of the point-to-plane information matrix over the pairs over its
  // largest, rotations measured by the motion they give at the pairs' RMS radius about their
  // centroid: near 0 where some motion keeps every point on the surface (along a plane, about a
  // sphere's centre), so that the geometry alone does not fix the pose. 0 without pairs.
  double conditioning = 0;
  // Its eigenvector, unit: (rotation vector x radius_mm, translation in mm), in the target's
  // frame, about `centroid`.
  Eigen::Matrix<double, 6, 1> free_motion = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();  // of the moved pairs (target frame)
  double radius_mm = 0;                                // their RMS radius about it
  // 1 - mean squared RGB difference of the pairs / that of unrelated pairs (a source point
  // against an independent target point): near 1 where the colours agree far better than chance,
  // near 0 where they do not (random colours, or one colour everywhere: then 0).
  double colour_agreement = 0;
};
FitQuality EvaluateFit(const io::ColoredCloud& source, const IcpTarget& target,
                       const Eigen::Isometry3d& pose, double reach_mm, bool same_class);

// Coarse to fine: RunIcp at each correspondence reach in turn (options.max_correspondence_mm is
// replaced), each stage starting where the last ended, stopping at a stage without any
// correspondence. The pose is the last one found; fitness and RMSE are the last stage's;
// iterations are summed over the stages. Throws InputError for a reach that is not > 0.
IcpResult RunIcpStages(const io::ColoredCloud& source, const IcpTarget& target,
                       const Eigen::Isometry3d& init, IcpOptions options,
                       const std::vector<double>& reaches_mm);

}  // namespace twin::pipeline
