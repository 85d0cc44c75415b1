// Colored and point-to-plane ICP on synthetic clouds with exact ground truth: the source is a
// subset of the target moved by a known transform, so the true pose has zero residual.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <tbb/global_control.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/registration/icp.hpp"
#include "pose_matchers.hpp"

namespace twin::pipeline {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using twin::testing::PoseNear;

// Noise-free data stored as float: 10 mm coordinates round at ~1e-6 mm, so a converged fit is
// three orders better than these.
constexpr double kExactMm = 1e-3;
constexpr double kExactDeg = 0.01;
// Colored ICP where only step edges of colour constrain the plane: a fifth of the 0.1 mm spacing,
// and the turn that moves the patch's edge (4 mm out) by that much.
constexpr double kColoredMm = 0.02;
constexpr double kColoredDeg = 0.3;
// A failed in-plane fit keeps (nearly) all of the initial error.
constexpr double kFailureFraction = 0.9;
// Normals of a flat plane are exact up to float rounding of the samples.
constexpr double kNormalTolerance = 1e-6;
// The test ramp has whole 8-bit levels at every sample, so only float rounding of the positions
// (1e-6 relative) perturbs its fitted slope.
constexpr double kGradientTolerance = 1e-4;
// A source sampled between the target's samples, with 0.01 mm noise: not exact, but far below
// the 0.36 mm and 2 deg initial error.
constexpr double kResampledMm = 0.05;
constexpr double kResampledDeg = 0.5;
// Any rotation: assertions about translation alone.
constexpr double kAnyDeg = 180;
constexpr double kPi = 3.14159265358979323846;

using HeightFn = double (*)(double x, double y);

double Curved(double x, double y) { return 0.05 * x * x - 0.03 * y * y + 0.2 * std::sin(x); }
double Flat(double, double) { return 0; }

// Four classes in 2.5 mm blocks; edges off the 0.1 mm sampling grid so none is ambiguous.
uint8_t BlockLabel(double x, double y) {
  const int bx = std::clamp(int(std::floor((x + 5.05) / 2.5)), 0, 3);
  const int by = std::clamp(int(std::floor((y + 5.05) / 2.5)), 0, 3);
  return uint8_t((bx % 2) + 2 * (by % 2));
}

using Rgb = Eigen::Matrix<uint8_t, 3, 1>;
// Distinct intensities per class (grey 40..220).
const std::array<Rgb, 4> kGreys = {Rgb(40, 40, 40), Rgb(100, 100, 100), Rgb(160, 160, 160),
                                   Rgb(220, 220, 220)};
// Distinct colours of one intensity (R + G + B = 510): invisible to the photometric term.
const std::array<Rgb, 4> kIsoluminant = {Rgb(255, 0, 255), Rgb(0, 255, 255), Rgb(255, 255, 0),
                                         Rgb(170, 170, 170)};

// A square patch [-half, half]^2 sampled on a grid of `cells` x `cells` intervals.
io::ColoredCloud Patch(HeightFn height, const std::array<Rgb, 4>& colours, double half = 5,
                       int cells = 100) {
  io::ColoredCloud c;
  const double step = 2 * half / cells;
  for (int iy = 0; iy <= cells; ++iy) {
    for (int ix = 0; ix <= cells; ++ix) {
      const double x = -half + step * ix, y = -half + step * iy;
      const uint8_t label = BlockLabel(x, y);
      c.points_mm.emplace_back(float(x), float(y), float(height(x, y)));
      c.rgb.push_back(colours[label]);
      c.labels.push_back(label);
    }
  }
  return c;
}

// The points with |x|, |y| <= half moved by `source_from_target`: the true pose is its inverse.
io::ColoredCloud Source(const io::ColoredCloud& target, double half,
                        const Eigen::Isometry3d& source_from_target) {
  io::ColoredCloud s;
  for (size_t i = 0; i < target.points_mm.size(); ++i) {
    const Eigen::Vector3d p = target.points_mm[i].cast<double>();
    if (std::abs(p.x()) > half || std::abs(p.y()) > half) continue;
    s.points_mm.push_back((source_from_target * p).cast<float>());
    s.rgb.push_back(target.rgb[i]);
    s.labels.push_back(target.labels[i]);
  }
  return s;
}

Eigen::Isometry3d Pose(double deg, const Eigen::Vector3d& axis, const Eigen::Vector3d& t_mm) {
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = Eigen::AngleAxisd(deg * kPi / 180, axis.normalized()).toRotationMatrix();
  pose.translation() = t_mm;
  return pose;
}

// Largest displacement between where the estimate and the truth put a source point, mm.
double MaxErrorMm(const io::ColoredCloud& source, const Eigen::Isometry3d& estimate,
                  const Eigen::Isometry3d& truth) {
  double worst = 0;
  for (const Eigen::Vector3f& p : source.points_mm) {
    const Eigen::Vector3d q = p.cast<double>();
    worst = std::max(worst, (estimate * q - truth * q).norm());
  }
  return worst;
}

const Eigen::Isometry3d kIdentity = Eigen::Isometry3d::Identity();

TEST(IcpTarget, FlatPlaneNormalsAndRampGradient) {
  io::ColoredCloud c = Patch(Flat, kGreys);
  // Intensity ramp along x: 20 levels per mm (2 per sample), from 28 to 228.
  constexpr double kSlope = 20.0 / 255;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    const auto v = uint8_t(std::lround(128 + 20 * c.points_mm[i].x()));
    c.rgb[i] = Rgb(v, v, v);
  }
  const IcpTarget target(c, 0.5);
  ASSERT_EQ(target.size(), c.points_mm.size());
  double normal_err = 0, grad_err = 0;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    normal_err = std::max(normal_err, (target.normals()[i] - Eigen::Vector3d::UnitZ()).norm());
    // Border points too: their neighbourhood is one-sided but the ramp is still linear.
    grad_err =
        std::max(grad_err, (target.gradients()[i] - kSlope * Eigen::Vector3d::UnitX()).norm());
  }
  std::printf("flat plane: max normal error %.3g, max gradient error %.3g /mm (slope %.4f)\n",
              normal_err, grad_err, kSlope);
  EXPECT_LT(normal_err, kNormalTolerance);
  EXPECT_LT(grad_err, kGradientTolerance * kSlope);
}

// An intensity step between x = 0 and x = 0.1 on a plane sampled every 0.1 mm: over the nearest
// 9 points (the point, its 4 neighbours at 0.1 mm and 4 at 0.14 mm) the gradient is confined to
// the two columns beside the edge, and exactly the least-squares slope of those 9; over the whole
// 0.5 mm radius it spreads 0.4 mm either side.
TEST(IcpTarget, GradientFromTheNearestNeighboursStaysNearTheEdge) {
  io::ColoredCloud c = Patch(Flat, kGreys);
  constexpr uint8_t kDark = 40, kBright = 220;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    const uint8_t v = c.points_mm[i].x() < 0.05f ? kDark : kBright;
    c.rgb[i] = Rgb(v, v, v);
  }
  const IcpTarget wide(c, 0.5), near(c, 0.5, Eigen::Vector3d(0, 0, 1e6), 9);
  // At (0, 0): 3 of the 6 neighbours offset by 0.1 mm in x are bright, so the slope is
  // sum(dx dI) / sum(dx^2) = 3 * 0.1 * 180 / 255 / (6 * 0.01) = 900 / 255 per mm, 0 in y.
  const double want = 5.0 * (kBright - kDark) / 255;
  size_t checked = 0, wide_spread = 0;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    const Eigen::Vector3f& p = c.points_mm[i];
    if (std::abs(p.y()) > 4) continue;  // away from the patch's border
    const double from_edge = std::abs(p.x() - 0.05);
    if (std::abs(p.x()) < 1e-6f) {
      EXPECT_NEAR(near.gradients()[i].x(), want, kGradientTolerance * want) << p.transpose();
      EXPECT_NEAR(near.gradients()[i].y(), 0, kGradientTolerance * want);
      ++checked;
    }
    if (from_edge > 0.2) {
      EXPECT_EQ(near.gradients()[i].norm(), 0) << p.transpose();
      wide_spread += from_edge < 0.4 && wide.gradients()[i].x() > 0.1 * want;
    }
  }
  EXPECT_EQ(checked, 81u);
  EXPECT_GT(wide_spread, 0u);  // the radius alone reaches farther: the case is worth testing
  EXPECT_THROW(IcpTarget(c, 0.5, Eigen::Vector3d(0, 0, 1e6), 3), InputError);
}

TEST(Icp, PointToPlaneRecoversSmallRigidTransform) {
  const io::ColoredCloud cloud = Patch(Curved, kGreys);
  const IcpTarget target(cloud, 0.3);
  const Eigen::Isometry3d truth = Pose(2, {1, 2, 3}, {0.12, -0.1, 0.12});  // 0.2 mm
  const io::ColoredCloud source = Source(cloud, 4, truth.inverse());
  IcpOptions o;
  o.colored = false;
  const IcpResult r = RunIcp(source, target, kIdentity, o);
  const double err = MaxErrorMm(source, r.target_from_source, truth);
  const double ang = geom::RotationErrorDeg(r.target_from_source.linear(), truth.linear());
  std::printf("point-to-plane: init %.3f mm -> %.3g mm, %.3g deg, %d iterations, fitness %.4f\n",
              MaxErrorMm(source, kIdentity, truth), err, ang, r.iterations, r.fitness);
  EXPECT_TRUE(r.converged);
  EXPECT_THAT(r.target_from_source, PoseNear(truth, kExactDeg, kExactMm));
  EXPECT_DOUBLE_EQ(r.fitness, 1.0);
  EXPECT_LT(r.inlier_rmse_mm, kExactMm);
}

TEST(Icp, ColoredRecoversInPlaneShiftOnFlatPlane) {
  const io::ColoredCloud cloud = Patch(Flat, kGreys);
  const IcpTarget target(cloud, 0.5);
  const Eigen::Isometry3d truth = Pose(1, {0, 0, 1}, {0.23, -0.17, 0});
  const io::ColoredCloud source = Source(cloud, 4, truth.inverse());
  IcpOptions o;
  o.max_iterations = 100;
  const IcpResult colored = RunIcp(source, target, kIdentity, o);
  o.colored = false;
  const IcpResult plane = RunIcp(source, target, kIdentity, o);
  const double init_err = MaxErrorMm(source, kIdentity, truth);
  const double colored_err = MaxErrorMm(source, colored.target_from_source, truth);
  const double plane_err = MaxErrorMm(source, plane.target_from_source, truth);
  std::printf(
      "flat plane, grey blocks: init %.3f mm; colored %.3g mm (%d it, converged %d); "
      "point-to-plane %.3f mm (%d it, converged %d)\n",
      init_err, colored_err, colored.iterations, colored.converged, plane_err, plane.iterations,
      plane.converged);
  EXPECT_THAT(colored.target_from_source, PoseNear(truth, kColoredDeg, kColoredMm));
  EXPECT_THAT(plane.target_from_source, Not(PoseNear(truth, kAnyDeg, 10 * kColoredMm)));
  EXPECT_GT(plane_err, 10 * colored_err);
  // Geometry alone does not constrain in-plane motion: the normal equations are singular.
  EXPECT_FALSE(plane.converged);
}

// Park et al.'s objective adds mm^2 to intensity^2: the same plane 1000x larger, measured in mm,
// loses its photometric term. With the geometric residuals in units of the size
// (geometric_scale_mm) the fit is the small one's, scaled.
TEST(Icp, ColoredBalanceFollowsTheGeometricScale) {
  constexpr double kScale = 1000;
  const io::ColoredCloud small = Patch(Flat, kGreys);
  io::ColoredCloud large = small;
  for (Eigen::Vector3f& p : large.points_mm) p *= static_cast<float>(kScale);
  const Eigen::Isometry3d truth = Pose(1, {0, 0, 1}, {0.23, -0.17, 0});
  Eigen::Isometry3d truth_large = truth;
  truth_large.translation() *= kScale;
  IcpOptions o;
  o.max_iterations = 100;
  const IcpResult a =
      RunIcp(Source(small, 4, truth.inverse()), IcpTarget(small, 0.5), kIdentity, o);
  const IcpTarget target_large(large, 0.5 * kScale);
  const io::ColoredCloud source_large = Source(large, 4 * kScale, truth_large.inverse());
  o.max_correspondence_mm *= kScale;
  const IcpResult in_mm = RunIcp(source_large, target_large, kIdentity, o);
  o.geometric_scale_mm = kScale;
  const IcpResult scaled = RunIcp(source_large, target_large, kIdentity, o);
  std::printf(
      "plane x%g: colored in mm %.3g mm off (converged %d); with geometric_scale_mm %g: "
      "%.3g mm off (converged %d)\n",
      kScale, (in_mm.target_from_source.translation() - truth_large.translation()).norm(),
      in_mm.converged, kScale,
      (scaled.target_from_source.translation() - truth_large.translation()).norm(),
      scaled.converged);
  EXPECT_THAT(a.target_from_source, PoseNear(truth, kColoredDeg, kColoredMm));
  EXPECT_THAT(scaled.target_from_source, PoseNear(truth_large, kColoredDeg, kScale * kColoredMm));
  EXPECT_THAT(
      in_mm.target_from_source,
      Not(PoseNear(truth_large, kAnyDeg, kFailureFraction * truth_large.translation().norm())));
}

TEST(Icp, IsoluminantLabelsHideThePatternFromTheColoredTerm) {
  const io::ColoredCloud cloud = Patch(Flat, kIsoluminant);
  const IcpTarget target(cloud, 0.5);
  const Eigen::Isometry3d truth = Pose(1, {0, 0, 1}, {0.23, -0.17, 0});
  const io::ColoredCloud source = Source(cloud, 4, truth.inverse());
  IcpOptions o;
  o.max_iterations = 100;
  const IcpResult colored = RunIcp(source, target, kIdentity, o);
  o.same_class = true;
  const IcpResult by_class = RunIcp(source, target, kIdentity, o);
  const double init_err = MaxErrorMm(source, kIdentity, truth);
  const double colored_err = MaxErrorMm(source, colored.target_from_source, truth);
  const double class_err = MaxErrorMm(source, by_class.target_from_source, truth);
  std::printf(
      "flat plane, isoluminant labels: init %.3f mm; colored %.3f mm (converged %d); "
      "colored + same_class %.3f mm (converged %d)\n",
      init_err, colored_err, colored.converged, class_err, by_class.converged);
  const double init_t = truth.translation().norm();  // the start is the identity
  EXPECT_THAT(colored.target_from_source, Not(PoseNear(truth, kAnyDeg, kFailureFraction * init_t)));
  EXPECT_GT(colored_err, kFailureFraction * init_err);
  EXPECT_FALSE(colored.converged);
  // Restricting matches to a class does not help here either: both residuals measure only
  // along the normal or the intensity gradient, and on a plane of one intensity both are blind
  // to in-plane motion whatever the correspondences.
  EXPECT_THAT(by_class.target_from_source,
              Not(PoseNear(truth, kAnyDeg, kFailureFraction * init_t)));
  EXPECT_GT(class_err, kFailureFraction * init_err);
  EXPECT_FALSE(by_class.converged);
}

// Where same_class does help: two parallel layers (e.g. tissue over bone) told apart only by
// their labels, and a source of the upper one that starts nearer the lower one.
TEST(Icp, SameClassKeepsCloseLayersApart) {
  constexpr double kGapMm = 0.4;
  io::ColoredCloud cloud = Patch(Curved, kIsoluminant);
  const size_t one_layer = cloud.points_mm.size();
  for (size_t i = 0; i < one_layer; ++i) {
    cloud.labels[i] = 0;
    cloud.points_mm.push_back(cloud.points_mm[i] + Eigen::Vector3f(0, 0, kGapMm));
    cloud.rgb.push_back(cloud.rgb[i]);
    cloud.labels.push_back(1);
  }
  const IcpTarget target(cloud, 0.3);  // below the gap: each layer's normals are its own
  const Eigen::Isometry3d truth = Pose(1, {1, -1, 2}, {0.05, -0.04, 0.3});
  io::ColoredCloud source;
  const io::ColoredCloud both = Source(cloud, 4, truth.inverse());
  for (size_t i = 0; i < both.points_mm.size(); ++i) {
    if (both.labels[i] != 1) continue;
    source.points_mm.push_back(both.points_mm[i]);
    source.rgb.push_back(both.rgb[i]);
    source.labels.push_back(1);
  }
  IcpOptions o;
  o.colored = false;
  const IcpResult mixed = RunIcp(source, target, kIdentity, o);
  o.same_class = true;
  const IcpResult by_class = RunIcp(source, target, kIdentity, o);
  const double mixed_err = MaxErrorMm(source, mixed.target_from_source, truth);
  const double class_err = MaxErrorMm(source, by_class.target_from_source, truth);
  std::printf("two layers %.1f mm apart: init %.3f mm; any class %.3f mm; same_class %.3g mm\n",
              kGapMm, MaxErrorMm(source, kIdentity, truth), mixed_err, class_err);
  EXPECT_GT(mixed_err, 0.5 * kGapMm);  // it snaps onto the lower layer
  EXPECT_THAT(mixed.target_from_source, Not(PoseNear(truth, kAnyDeg, 0.5 * kGapMm)));
  EXPECT_THAT(by_class.target_from_source, PoseNear(truth, kExactDeg, kExactMm));
  EXPECT_TRUE(by_class.converged);
}

TEST(Icp, SourceClassAbsentFromTargetHasNoCorrespondence) {
  io::ColoredCloud cloud = Patch(Curved, kGreys);
  std::fill(cloud.labels.begin(), cloud.labels.end(), 0);
  cloud.labels[50 * 101 + 50] = 9;  // a class of one point, at (0, 0)
  const IcpTarget target(cloud, 0.3);
  io::ColoredCloud source = Source(cloud, 4, kIdentity);
  for (size_t i = 0; i < source.labels.size(); i += 2) {
    if (source.labels[i] == 0) source.labels[i] = 7;  // not in the target
  }
  ASSERT_EQ(source.labels[40 * 81 + 40], 9);  // matches the lone point exactly
  const double absent = double(std::count(source.labels.begin(), source.labels.end(), 7));
  IcpOptions o;
  o.colored = false;
  o.same_class = true;
  const IcpResult r = RunIcp(source, target, kIdentity, o);
  EXPECT_DOUBLE_EQ(r.fitness, 1.0 - absent / double(source.labels.size()));
  EXPECT_TRUE(r.converged);  // at the truth already: an RMSE of zero must not stall convergence
  EXPECT_THAT(r.target_from_source, PoseNear(kIdentity, kExactDeg, kExactMm));
  o.same_class = false;
  EXPECT_DOUBLE_EQ(RunIcp(source, target, kIdentity, o).fitness, 1.0);
}

TEST(Icp, SmallEmptyOrDistantSourceFailsQuietly) {
  const IcpTarget target(Patch(Curved, kGreys), 0.3);
  const Eigen::Isometry3d init = Pose(3, {0, 0, 1}, {0.1, 0, 0});
  auto expect_failure = [&](const io::ColoredCloud& source, const Eigen::Isometry3d& pose,
                            const char* what) {
    IcpResult r;
    EXPECT_NO_THROW(r = RunIcp(source, target, pose, IcpOptions{})) << what;
    EXPECT_EQ(r.fitness, 0) << what;
    EXPECT_FALSE(r.converged) << what;
    EXPECT_TRUE(r.target_from_source.matrix() == pose.matrix()) << what;
  };
  expect_failure(io::ColoredCloud{}, init, "empty");
  io::ColoredCloud two;
  two.points_mm = {{0, 0, 0}, {0.1f, 0, 0}};
  two.rgb = {Rgb(1, 2, 3), Rgb(4, 5, 6)};
  expect_failure(two, init, "two points");
  const io::ColoredCloud far = Source(Patch(Curved, kGreys), 4, Pose(0, {0, 0, 1}, {0, 0, 100}));
  expect_failure(far, init, "far away");
}

// Bad options are errors naming the field, not a quiet failure or a clamp.
// Coarse stages that stop at a looser relative change take fewer iterations and end where the
// strict ones do (within kExact): the last stage converges as strictly either way.
TEST(Icp, CoarseStagesStopEarlierAndEndAlike) {
  const io::ColoredCloud cloud = Patch(Curved, kGreys);
  const IcpTarget target(cloud, 0.3);
  const Eigen::Isometry3d truth = Pose(3, {1, 2, 3}, {0.3, -0.25, 0.1});
  io::ColoredCloud source = Source(cloud, 4, truth.inverse());
  uint32_t seed = 7;
  for (Eigen::Vector3f& p : source.points_mm) {  // +-0.01 mm, deterministic: slow to settle
    seed = seed * 1664525u + 1013904223u;
    p.z() += 0.02f * (float(seed >> 8) / float(1 << 24) - 0.5f);
  }
  const IcpOptions strict;
  IcpOptions coarse = strict;
  coarse.coarse_relative = 1e-2;
  const std::vector<double> reaches = {0.8, 0.3, 0.15};
  const IcpResult a = RunIcpStages(source, target, kIdentity, strict, reaches);
  const IcpResult b = RunIcpStages(source, target, kIdentity, coarse, reaches);
  std::printf("stages: strict %d iterations, coarse %d\n", a.iterations, b.iterations);
  EXPECT_LT(b.iterations, a.iterations);
  EXPECT_THAT(a.target_from_source, PoseNear(truth, kColoredDeg, kColoredMm));
  EXPECT_THAT(b.target_from_source, PoseNear(a.target_from_source, kExactDeg, kExactMm));
  // A single stage is the last one: coarse_relative does not apply.
  EXPECT_EQ(RunIcpStages(source, target, kIdentity, coarse, {0.8}).iterations,
            RunIcpStages(source, target, kIdentity, strict, {0.8}).iterations);
}

TEST(Icp, BadOptionsAreErrors) {
  const IcpTarget target(Patch(Curved, kGreys), 0.3);
  const io::ColoredCloud source = Source(Patch(Curved, kGreys), 4, kIdentity);
  auto expect_error = [&](const IcpOptions& o, const char* field) {
    try {
      RunIcp(source, target, kIdentity, o);
      ADD_FAILURE() << field << ": no error";
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(field));
    }
  };
  IcpOptions o;
  o.lambda_geometric = -0.1;
  expect_error(o, "IcpOptions.lambda_geometric");
  o = IcpOptions{};
  o.max_correspondence_mm = 0;
  expect_error(o, "IcpOptions.max_correspondence_mm");
  o = IcpOptions{};
  o.max_iterations = -1;
  expect_error(o, "IcpOptions.max_iterations");
  o = IcpOptions{};
  o.relative_rmse = NAN;
  expect_error(o, "IcpOptions.relative_rmse");
  o = IcpOptions{};
  o.coarse_relative = INFINITY;
  expect_error(o, "IcpOptions.coarse_relative");
  EXPECT_THROW(RunIcpStages(source, target, kIdentity, IcpOptions{}, {0.5, -1}), InputError);
}

TEST(IcpTarget, RejectsTinyOrNonFiniteClouds) {
  io::ColoredCloud tiny;
  for (int i = 0; i < 3; ++i) {
    tiny.points_mm.emplace_back(float(i), 0, 0);
    tiny.rgb.emplace_back(0, 0, 0);
  }
  try {
    const IcpTarget t(tiny, 0.3);
    ADD_FAILURE() << "no exception";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("3 points"));
  }
  io::ColoredCloud bad = Patch(Flat, kGreys);
  bad.points_mm[5].x() = std::nanf("");
  EXPECT_THROW(IcpTarget(bad, 0.3), InputError);
}

// The same result to the bit for any thread count: the evaluation's blocks are summed in a fixed
// order whichever thread ran them.
TEST(Icp, RunsAreBitIdenticalForAnyThreadCount) {
  const io::ColoredCloud cloud = Patch(Curved, kGreys);
  const IcpTarget target(cloud, 0.3);
  const io::ColoredCloud source = Source(cloud, 4, Pose(2, {1, 2, 3}, {0.12, -0.1, 0.12}));
  ASSERT_GT(source.points_mm.size(), 1000u);  // several blocks of the evaluation
  auto run = [&](int threads) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
    return RunIcp(source, target, kIdentity, IcpOptions{});
  };
  const IcpResult a = run(1);
  for (int threads : {1, 2, 3}) {
    const IcpResult b = run(threads);
    EXPECT_EQ(
        std::memcmp(a.target_from_source.data(), b.target_from_source.data(), sizeof(double) * 16),
        0)
        << threads << " threads";
    EXPECT_EQ(a.fitness, b.fitness);
    EXPECT_EQ(a.inlier_rmse_mm, b.inlier_rmse_mm);
    EXPECT_EQ(a.iterations, b.iterations);
  }
}

// 25k target, 15k source, 30 colored iterations: printed, not asserted (machines differ). The
// source samples the surface between the target's samples, with noise, as a real scan would: a
// subset of the target would let every search end at once.
TEST(Icp, Timing15kSourceOn25kTarget) {
  const io::ColoredCloud cloud = Patch(Curved, kGreys, 5, 157);  // 158^2 = 24964 points
  const IcpTarget target(cloud, 0.3);
  const Eigen::Isometry3d truth = Pose(2, {1, 2, 3}, {0.12, -0.1, 0.12});
  const Eigen::Isometry3d source_from_target = truth.inverse();
  io::ColoredCloud source;
  const double step = 10.0 / 157;
  uint32_t seed = 1;
  for (int iy = 0; iy < 122; ++iy) {  // 122^2 = 14884 points
    for (int ix = 0; ix < 122; ++ix) {
      const double x = -3.88 + (ix + 0.37) * step, y = -3.88 + (iy + 0.61) * step;
      seed = seed * 1664525u + 1013904223u;  // deterministic noise, +-0.01 mm along z
      const double noise = 0.02 * (double(seed >> 8) / double(1 << 24) - 0.5);
      const Eigen::Vector3d p(x, y, Curved(x, y) + noise);
      source.points_mm.push_back((source_from_target * p).cast<float>());
      source.rgb.push_back(kGreys[BlockLabel(x, y)]);
    }
  }
  IcpOptions o;
  o.relative_rmse = o.relative_fitness = -1;  // never stop early: time all 30 iterations
  const auto t0 = std::chrono::steady_clock::now();
  const IcpResult r = RunIcp(source, target, kIdentity, o);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const double err = MaxErrorMm(source, r.target_from_source, truth);
  std::printf(
      "timing: %zu source on %zu target, %d colored iterations: %.1f ms "
      "(init %.3f mm -> %.4f mm, rmse %.4f mm, fitness %.4f)\n",
      source.points_mm.size(), cloud.points_mm.size(), r.iterations, ms,
      MaxErrorMm(source, kIdentity, truth), err, r.inlier_rmse_mm, r.fitness);
  EXPECT_EQ(r.iterations, 30);
  EXPECT_GT(r.fitness, 0.99);
  EXPECT_THAT(r.target_from_source, PoseNear(truth, kResampledDeg, kResampledMm));
}

}  // namespace
}  // namespace twin::pipeline
