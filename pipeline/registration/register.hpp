// Registration of a model cloud (source; e.g. the skull's Cloud A, its points coloured by class,
// in the skull frame) to a reconstructed or scanned cloud (target; e.g. Cloud B in the linear
// model's lm frame, or any other coloured scan). A RANSAC start over descriptor correspondences
// (label context when both clouds carry class labels, FPFH by PCL otherwise), optionally
// restricted to orientations a holder allows, then colored ICP (Park et al. 2017), then a
// verification of the pose. Millimetres throughout; the result maps source coordinates into the
// target's frame, whatever those frames are.
//
// Scale. Every length that is not given (0, or an empty list) is derived from the model: the
// RANSAC grid `voxel` v = max(extent / 70, 2 x median point spacing), where the extent is the
// diagonal of the box holding the model's points (1st to 99th percentile on each axis); the
// other lengths are multiples of v: normal radius 3 v, feature radius 5 v, ICP grid 0.35 v, ICP
// normal radius 2 v, ICP reaches {4, 1.5, 0.75} v, RANSAC inlier distance 1.5 v, the colored
// ICP's geometric scale 15 v. The skull's settings (v = 0.2 mm, validation's method presets)
// have these ratios but for a feature radius of 7.5 v, an ICP grid of 0.5 v and a geometric
// scale of 5 v (1 mm). A 5 mm and a 5 m object thus register with the same defaults
// (test_register_generality.cpp). RegistrationResult::used reports what a run used.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/icp.hpp"

namespace twin::pipeline {

// The orientation the model may have in the target frame: a nominal rotation (target_from_source)
// and bounds on the deviation D = R nominal^T, split into a twist about the target's z axis (the
// optical axis for a camera-like frame: the model's 2-D orientation in the image) and a tilt of
// the z axis. When enabled it bounds the RANSAC hypotheses and the final pose (after ICP and the
// region's ICP).
struct OrientationConstraint {
  bool enabled = false;
  Eigen::Matrix3d nominal = Eigen::Matrix3d::Identity();  // a rotation
  double max_twist_deg = 30;                              // [0, 180]
  double max_tilt_deg = 20;                               // [0, 180]

  bool Allows(const Eigen::Matrix3d& target_from_source) const;
  // Twist about z and tilt of z of the deviation from nominal, degrees.
  static void Decompose(const Eigen::Matrix3d& deviation, double* twist_deg, double* tilt_deg);
  // Throws InputError naming the field for a value out of its range (also when disabled).
  void Check() const;
};

// A cloud "carries labels" when it has a label per point and at least one of them is not 0.
bool CarriesLabels(const io::ColoredCloud& cloud);

// The RANSAC start's descriptors.
enum class Descriptor {
  // Label context when both clouds carry labels, FPFH otherwise (decided per target).
  kAuto,
  // Label context: the share of each class among a point's neighbours in three shells (a quarter,
  // half and all of the feature radius); correspondences and the hypotheses' check inside each
  // class. Both clouds must carry labels.
  kLabelContext,
  // FPFH (PCL) on normals oriented towards each cloud's viewpoint, and a colour context
  // (ModelOptions::fpfh_colour_weight); class-blind.
  kFpfh,
};
const char* DescriptorName(Descriptor d);  // "auto", "label context", "FPFH"

// Whether ICP pairs points only within a class.
enum class ClassRule {
  kAuto,  // when both clouds carry labels
  kOn,    // both clouds must carry labels
  kOff,
};

// What shapes the prepared model: its grids, normals and descriptors. Lengths in mm, in the
// model's frame; 0 derives the value from the model (see the top of this file).
struct ModelOptions {
  // kAuto prepares label context (when the model carries labels) and FPFH, and each Register
  // picks by its target.
  Descriptor descriptor = Descriptor::kAuto;
  double voxel_mm = 0;              // RANSAC grid both clouds are thinned to; 0: derived (v)
  double normal_radius_mm = 0;      // neighbourhood of the normals FPFH needs; 0: 3 v
  double feature_radius_mm = 0;     // descriptor support; 0: 5 v
  double icp_voxel_mm = 0;          // grid of the clouds ICP works on; 0: 0.35 v
  double icp_normal_radius_mm = 0;  // neighbourhood of the ICP normals and gradients; 0: 2 v
  // The ICP target's intensity gradients from only the nearest this many points of that
  // neighbourhood (the point included); 0: 16 (docs/registration.md); -1: all of them.
  int icp_gradient_neighbours = 0;
  // Weight of the colour context appended to FPFH (the mean colour of the neighbours in the
  // label context's three shells): holes and paint on a plane are invisible to FPFH. 0: geometry
  // alone (the skull's R methods).
  double fpfh_colour_weight = 1;
  // The model's normals point towards this (model frame, mm): e.g. its outside, or the side its
  // scanner saw. FPFH needs the target's normals oriented alike (RegistrationOptions).
  Eigen::Vector3d viewpoint = Eigen::Vector3d(0, 0, 1e6);

  void Check() const;  // throws InputError naming the field
  bool operator==(const ModelOptions&) const = default;
};

// What IcpTarget's gradient_neighbours gets from these options (0 derived to 16, -1 to 0: all).
size_t IcpGradientNeighbours(const ModelOptions& o);

struct RansacOptions {
  int iterations = 5000;  // hypotheses drawn (3 correspondences each), >= 1
  // A correspondence agrees with a hypothesis within this (mm; 0: 1.5 v).
  double inlier_mm = 0;
  double edge_similarity = 0.9;  // prerejection: sampled edge lengths agree within 10%; (0, 1]
  // The best hypotheses by correspondences explained, checked against the model itself: the
  // share of (up to verify_samples, evenly strided) target points with a model point (of their
  // class, with label context) within verify_reach_mm. The best checked ones are ICP's starts.
  int shortlist = 16;
  int verify_samples = 400;
  double verify_reach_mm = 0;  // 0: 2 inlier_mm
  uint64_t seed = 1;           // the draws depend on nothing else

  void Check() const;  // throws InputError naming the field
};

// Per call: nothing here changes the prepared model.
struct RegistrationOptions {
  // What PreparedModel(source, options) prepares the model with. Register uses the model's own
  // (model.options()) and refuses options whose `model` is none of the default, what the model
  // was given (model.given()) and what it was prepared with (model.options()): a change here
  // has no effect without preparing the model again.
  ModelOptions model;
  RansacOptions ransac;
  OrientationConstraint constraint;
  // Colored ICP, the photometric term weighted 0.1: on the twin's skull sequence this beat
  // Open3D's default 0.968 (docs/registration.md). Register sets icp.same_class from
  // icp_classes, icp.geometric_scale_mm from icp_geometric_scale_mm and icp.max_correspondence_mm
  // from the stages below. The stages before the last stop at a relative change of 1e-3: on the
  // skull sequence that saves a third of the iterations and moves no pose by more than 0.001 mm
  // (docs/registration.md).
  IcpOptions icp{.colored = true, .lambda_geometric = 0.9, .coarse_relative = 1e-3};
  ClassRule icp_classes = ClassRule::kAuto;
  // Sets icp.geometric_scale_mm, the length the colored ICP's geometric residuals are measured
  // in, so that its balance with the photometric term does not depend on the object's size (mm;
  // 0: 15 v; the skull's: 1 mm).
  double icp_geometric_scale_mm = 0;
  // Coarse to fine: ICP runs with each of these correspondence distances in turn (mm; empty:
  // {4, 1.5, 0.75} v).
  std::vector<double> icp_max_correspondence_mm;
  // Region of interest (source frame, mm; radius 0: none): after the global ICP, a last ICP on
  // the target points that fall within it, so that a model of another individual fits best
  // where it matters (e.g. bregma and a planned craniotomy).
  Eigen::Vector3d roi_center_mm = Eigen::Vector3d::Zero();
  double roi_radius_mm = 0;
  // The region's ICP weighs the class borders (the photometric term) more: few borders remain in
  // a small region, and the geometric term alone slides along the vault in grid steps.
  double roi_lambda_geometric = 0.5;
  // Its reaches (mm; empty: the last two of icp_max_correspondence_mm).
  std::vector<double> roi_max_correspondence_mm;
  // The region's ICP also runs with the first of icp_max_correspondence_mm before its own
  // reaches, and the start that ends with the higher fitness at the last reach is kept. The
  // global fit of another individual can be far off at the site (0.9 mm at bregma on the
  // micro-CT strains), and from there the region's short reaches alone can stop in a local
  // minimum (0.7 mm off, 0.05 lower fitness: docs/registration.md, "Registration on real skulls").
  bool roi_wide_start = true;
  // ICP turning its start by more than this means the start was wrong ("divergence"), deg.
  double max_icp_turn_deg = 45;
  int max_starts = 3;      // checked RANSAC hypotheses ICP refines until one passes the gates
  size_t min_points = 30;  // fewer target points after thinning: failure "too few points"
  // Final fitness below this: the start fails ("no consensus"). Half the target's points must
  // lie on the model; lower it for targets with much besides the model (the skull's: 0.3).
  double min_fitness = 0.5;
  // Final inlier RMSE above this fraction of the last ICP reach: the start fails ("no
  // consensus"). Pairs lie within the reach, so RMSE near it means the clouds touch only by
  // chance.
  double max_rmse_fraction = 0.5;
  // The second opinion. RANSAC also keeps its best distinct hypotheses (one per cluster of
  // hypotheses within the first ICP reach of each other, as many as the shortlist), checked like
  // the shortlist. After a start passes, the best-checked of them that lies more than the first
  // ICP reach (RMS over the target's points) from the accepted pose is refined too, if its check
  // score is at least second_opinion_score of the accepted start's. It agrees when an ICP stage
  // brings it within agreement_mm (RMS; 0: the last ICP reach) of the accepted pose. If it passes
  // the gates and ends farther with a fitness within ambiguity_fitness of the accepted one's, the
  // pose is ambiguous (failure); if its fitness is higher by more than that, it becomes the
  // result; at comparable fitness, colours that agree clearly better with one pose pick it
  // (agreement >= 0.3 for one and 0.1 above the other's). Where the colours do not agree at the
  // fit (< 0.3: geometry alone decides), up to 8 modes are refined whatever their score. Then,
  // unless the colours agree closely at the accepted pose (>= 0.8), its half turns about the
  // model's principal axes that score as well are refined and judged alike (those rejected by a
  // gate, or that rejoin the pose, are no rivals); and a pose the geometry leaves free (a plane,
  // a sphere: FitQuality::conditioning below 1e-4) with colours that do not fix it is ambiguous
  // too, the other pose being the accepted one slid along the free motion. Off: none of this.
  bool second_opinion = true;
  double second_opinion_score = 0.5;
  double agreement_mm = 0;
  double ambiguity_fitness = 0.05;
  // The target's normals point towards this (target frame, mm; for FPFH). Empty: the model's
  // viewpoint turned by the constraint's nominal rotation when the constraint is enabled, else
  // the model's viewpoint as it is (clouds seen from corresponding sides).
  std::optional<Eigen::Vector3d> target_viewpoint;

  // Throws InputError naming the field (also checks model, ransac, constraint and icp).
  void Check() const;
};

// The source (model) prepared once for many targets (a sequence): thinned clouds, normals,
// descriptors per class and the ICP structures. Throws InputError for bad options, a cloud that
// is empty, has fewer than 10 points or non-finite points, and for label-context descriptors on
// a model that carries no labels.
class PreparedModel {
 public:
  PreparedModel(const io::ColoredCloud& source, const ModelOptions& options);
  PreparedModel(const io::ColoredCloud& source, const RegistrationOptions& options)
      : PreparedModel(source, options.model) {}
  ~PreparedModel();
  PreparedModel(PreparedModel&&) noexcept;

  // What it was prepared with, every derived length filled in; descriptor: kLabelContext or kFpfh
  // when only that one was prepared, kAuto when both were.
  const ModelOptions& options() const;
  // The options as they were given (0 where a length was to be derived).
  const ModelOptions& given() const;

  struct Impl;
  const Impl& impl() const { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

// The values a run used, given or derived (mm).
struct UsedSettings {
  Descriptor descriptor = Descriptor::kFpfh;  // kLabelContext or kFpfh
  bool icp_same_class = false;
  double voxel_mm = 0, normal_radius_mm = 0, feature_radius_mm = 0, icp_voxel_mm = 0,
         icp_normal_radius_mm = 0, inlier_mm = 0, verify_reach_mm = 0, agreement_mm = 0,
         max_rmse_mm = 0, icp_geometric_scale_mm = 0;
  int icp_gradient_neighbours = 0;  // as ModelOptions' after deriving: N, or -1: all
  // roi_wide: the region's reaches with the wide first stage (empty: no such start).
  std::vector<double> icp_max_correspondence_mm, roi_max_correspondence_mm,
      roi_wide_max_correspondence_mm;
  Eigen::Vector3d target_viewpoint = Eigen::Vector3d::Zero();
  double model_extent_mm = 0, model_spacing_mm = 0;  // spacing 0: not measured
};

// What the second opinion found (RegistrationOptions::second_opinion).
enum class SecondOpinion {
  kNotRun,     // registration failed before, or second_opinion off
  kNone,       // no rival was refined (none lies apart from the accepted pose, or scores enough)
  kRejected,   // the rival failed a gate (diverged, out of bounds, low fitness or RMSE)
  kAgrees,     // an ICP stage brought it within agreement_mm of the accepted pose
  kWorse,      // it converged elsewhere with a fitness lower by more than ambiguity_fitness, or
               // comparable and its colours agree clearly less
  kBetter,     // ... higher by more than that, or comparable and its colours agree clearly more:
               // it is the result
  kAmbiguous,  // ... comparable in fitness and colours (or a motion left free): failure
};
// With several rivals (RANSAC modes, half turns) the result records the one that says most:
// ambiguous, then better, worse, rejected, agrees.
const char* SecondOpinionName(SecondOpinion s);  // "not run", "none", "rejected", ...

// success true guarantees: a RANSAC start refined by ICP to a finite pose that ICP turned by at
// most max_icp_turn_deg from its start, within the orientation bounds (when enabled), with final
// fitness >= min_fitness and inlier RMSE <= max_rmse_fraction of the last reach, no other
// checked hypothesis or half turn that converges elsewhere to a comparable fitness and colour
// agreement, and no motion the geometry leaves free (second_opinion). It does not guarantee the
// pose is right where the model has a symmetry no checked start explored, or where the target
// barely overlaps the model: the registration table (`mscs-twin bench register-table`) measures
// how often that happens.
struct RegistrationResult {
  bool success = false;
  // Why it failed: "too few points: ...", "no consensus: ...", "divergence: ...",
  // "ambiguous: ...".
  std::string reason;
  Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d initial_target_from_source = Eigen::Isometry3d::Identity();  // RANSAC's
  double fitness = 0;         // fraction of target points with a model point within the last reach
  double inlier_rmse_mm = 0;  // of those pairs
  // The region's ICP (roi_radius_mm > 0): its target points, their fitness at its last reach and
  // whether the wide start won (-1, 0, false: it did not run). `fitness` stays the global one.
  double roi_fitness = -1;
  size_t roi_points = 0;
  bool roi_wide = false;
  int ransac_inliers = 0, correspondences = 0, ransac_iterations = 0, icp_iterations = 0;
  // RANSAC starts refined by ICP, in checked order, up to max_starts (on failure too), not
  // counting the second opinion's.
  int starts_tried = 0;
  size_t source_points = 0, target_points = 0;  // after thinning for RANSAC
  // The second opinion: its outcome, the other start's fitness and inlier RMSE (at its last ICP
  // stage: a wider one than the accepted pose's when it agreed early) and the RMS distance (over
  // the target's ICP points) between the two poses, mm. -1 where no other start was refined.
  SecondOpinion second_opinion = SecondOpinion::kNotRun;
  double second_fitness = -1, second_inlier_rmse_mm = -1, second_distance_mm = -1;
  // Why the other start failed its gates (second_opinion kRejected): e.g. out of the orientation
  // bounds, which then settles a shape's symmetry in favour of the accepted pose.
  std::string second_rejection;
  // Where the other start came from: "RANSAC" (the best distinct mode), "half turn about the
  // model's ... axis" or "free motion" (a continuous symmetry); empty where none was refined.
  std::string second_origin;
  // The accepted pose's FitQuality at the last reach: conditioning of the geometry and colour
  // agreement (icp.hpp), and the other pose's colour agreement (-1: not compared).
  double conditioning = 0, colour_agreement = 0, second_colour_agreement = -1;
  // The colored ICP's last reach ran again on geometry alone: the colours did not agree at the
  // fit (agreement below 0.3: random colours, or one colour everywhere).
  bool geometric_last_reach = false;
  // The other start's refined pose (identity where none was refined).
  Eigen::Isometry3d second_target_from_source = Eigen::Isometry3d::Identity();
  // Two poses far apart both pass verification with comparable fitness and colours: success is
  // false, and target_from_source and second_target_from_source are the two (the accepted start's
  // first). For a motion the geometry leaves free, the second is the first slid along it (not
  // refined: any pose along it fits as well).
  bool ambiguous = false;
  UsedSettings used;
  double ransac_ms = 0, icp_ms = 0, total_ms = 0;
};

// Registers `target` to the prepared model. Throws InputError for bad options (Check), a target
// with non-finite points or point, colour and label counts that differ, and for label-context
// descriptors or ClassRule::kOn on a target that carries no labels (checked once the target has
// enough points). Never throws on small, empty or hopeless targets: success false and a reason.
RegistrationResult Register(const PreparedModel& model, const io::ColoredCloud& target,
                            const RegistrationOptions& options);

// Points on a grid of `voxel_mm`: the centroid of each occupied cell, its mean colour and its most
// frequent label. Deterministic (cells in sorted order).
io::ColoredCloud VoxelDownsample(const io::ColoredCloud& cloud, double voxel_mm);

// Reads a PLY point cloud (ASCII or binary, any property order; via PCL): x y z, colour (red
// green blue, or none: grey), and `label` when present. Throws InputError naming the file.
io::ColoredCloud ReadPly(const std::filesystem::path& path);

}  // namespace twin::pipeline
