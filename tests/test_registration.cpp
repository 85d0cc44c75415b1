// Registration (pipeline only, rule 1): RANSAC start with classes and the orientation constraint,
// colored ICP, masked clouds and PLY reading, on synthetic clouds with exactly known poses.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <pcl/console/print.h>
#include <tbb/global_control.h>

#include <Eigen/Geometry>
#include <cmath>
#include <numbers>
#include <random>

#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/registration/register.hpp"
#include "pose_matchers.hpp"
#include "test_util.hpp"

namespace twin::pipeline {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using twin::testing::PoseNear;
using twin::testing::TempDir;
using twin::testing::WriteText;

constexpr double kDeg = std::numbers::pi / 180;
// With 0.01 mm of noise on ~10k points, the registration's pose error is a few micrometres;
// these bounds leave a margin of about 5x.
constexpr double kPoseTolMm = 0.02;
constexpr double kPoseTolDeg = 0.2;
constexpr double kDecomposeTolDeg = 1e-9;

// A vault-like labelled surface in its own frame (z up): a dome with a midline "suture" (label
// 2), a transverse one (3) and two surfaces either side (5 left, 6 right), 0.05 mm apart.
io::ColoredCloud Vault(double half_x = 5, double half_y = 7) {
  io::ColoredCloud c;
  for (double y = -half_y; y <= half_y; y += 0.05) {
    for (double x = -half_x; x <= half_x; x += 0.05) {
      const double z = -0.04 * x * x - 0.015 * y * y + 0.1 * std::sin(0.7 * y);
      uint8_t label = x < 0 ? 5 : 6;
      if (std::abs(x) < 0.12) label = 2;
      if (std::abs(y - 0.02 * x * x - 1.0) < 0.12) label = 3;
      c.points_mm.emplace_back(x, y, z);
      c.labels.push_back(label);
      c.rgb.push_back(io::LabelColor8(label));
    }
  }
  return c;
}

Eigen::Isometry3d Pose(double twist_deg, double tilt_deg, const Eigen::Vector3d& t) {
  Eigen::Isometry3d p = Eigen::Isometry3d::Identity();
  p.linear() = (Eigen::AngleAxisd(twist_deg * kDeg, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(tilt_deg * kDeg, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(std::numbers::pi, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  p.translation() = t;
  return p;
}

// The part a camera sees (a window of the model), moved by `target_from_source`, with noise.
io::ColoredCloud View(const io::ColoredCloud& model, const Eigen::Isometry3d& target_from_source,
                      double noise_mm, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, noise_mm);
  io::ColoredCloud v;
  for (size_t i = 0; i < model.points_mm.size(); ++i) {
    const Eigen::Vector3f& p = model.points_mm[i];
    if (p.x() < -3.5 || p.x() > 4.0 || p.y() < -5 || p.y() > 4) continue;
    // Drawn z, y, x in statements of their own: the order GCC evaluated the three arguments of
    // one constructor in (which the test was made with); clang's is the other way round.
    const double nz = n(rng), ny = n(rng), nx = n(rng);
    const Eigen::Vector3d q = target_from_source * p.cast<double>() + Eigen::Vector3d(nx, ny, nz);
    v.points_mm.push_back(q.cast<float>());
    v.rgb.push_back(model.rgb[i]);
    v.labels.push_back(model.labels[i]);
  }
  return v;
}

// The skull's settings (validation's method presets), given explicitly: the Vault is sampled
// like Cloud A, 0.05 mm apart.
RegistrationOptions SkullSettings() {
  RegistrationOptions o;
  o.model = {.descriptor = Descriptor::kLabelContext,
             .voxel_mm = 0.2,
             .normal_radius_mm = 0.6,
             .feature_radius_mm = 1.5,
             .icp_voxel_mm = 0.1,
             .icp_normal_radius_mm = 0.4,
             .fpfh_colour_weight = 0};
  o.ransac.inlier_mm = 0.3;
  o.icp_max_correspondence_mm = {0.8, 0.3, 0.15};
  o.icp_geometric_scale_mm = 1;
  o.min_fitness = 0.3;
  o.icp_classes = ClassRule::kOn;
  o.target_viewpoint = Eigen::Vector3d(0, 0, -1e6);
  return o;
}

RegistrationOptions Scheme() {
  RegistrationOptions o = SkullSettings();
  o.icp.colored = true;
  o.constraint.enabled = true;
  o.constraint.nominal = Pose(0, 0, Eigen::Vector3d::Zero()).linear();
  return o;
}

TEST(Orientation, DecomposesTwistAndTiltExactly) {
  double twist = 0, tilt = 0;
  const Eigen::Matrix3d d = (Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 1, 0).normalized()) *
                             Eigen::AngleAxisd(25 * kDeg, Eigen::Vector3d::UnitZ()))
                                .toRotationMatrix();
  OrientationConstraint::Decompose(d, &twist, &tilt);
  EXPECT_NEAR(twist, 25, kDecomposeTolDeg);
  EXPECT_NEAR(tilt, 0.3 / kDeg, kDecomposeTolDeg);
  OrientationConstraint c;
  c.enabled = true;
  c.nominal = Pose(0, 0, Eigen::Vector3d::Zero()).linear();
  EXPECT_TRUE(c.Allows(Pose(29, 19, Eigen::Vector3d::Zero()).linear()));
  EXPECT_FALSE(c.Allows(Pose(31, 0, Eigen::Vector3d::Zero()).linear()));
  EXPECT_FALSE(c.Allows(Pose(0, 21, Eigen::Vector3d::Zero()).linear()));
  EXPECT_FALSE(c.Allows(Pose(180, 0, Eigen::Vector3d::Zero()).linear()));  // the flipped skull
}

TEST(Registration, RecoversAKnownPoseFromAPartialNoisyView) {
  const io::ColoredCloud model = Vault();
  const Eigen::Isometry3d truth = Pose(12, 6, {1.5, -2.0, 3.0});
  const io::ColoredCloud view = View(model, truth, 0.01, 1);
  const RegistrationOptions o = Scheme();
  const PreparedModel prepared(model, o);
  const RegistrationResult r = Register(prepared, view, o);
  ASSERT_TRUE(r.success) << r.reason;
  EXPECT_THAT(r.target_from_source, PoseNear(truth, kPoseTolDeg, kPoseTolMm));
  EXPECT_GT(r.fitness, 0.95);
  EXPECT_LT(r.inlier_rmse_mm, 0.05);
  std::printf("RANSAC %.1f ms (%d inliers of %d), ICP %.1f ms (%d iterations), total %.1f ms\n",
              r.ransac_ms, r.ransac_inliers, r.correspondences, r.icp_ms, r.icp_iterations,
              r.total_ms);
  // Seeded: the same input gives the same bits, for any thread count (RANSAC's hypotheses and
  // ICP's blocks run in parallel and are combined in a fixed order).
  for (int threads : {1, 2, 3}) {
    tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
    const RegistrationResult again = Register(prepared, view, o);
    EXPECT_EQ(again.target_from_source.matrix(), r.target_from_source.matrix())
        << threads << " threads";
    EXPECT_EQ(again.ransac_iterations, r.ransac_iterations);
    EXPECT_EQ(again.icp_iterations, r.icp_iterations);
    EXPECT_EQ(again.second_distance_mm, r.second_distance_mm);
  }
}

// The paper's four combinations: with labels (Co) the start is right with or without the
// constraint (Cs); geometry alone (FPFH, point-to-plane ICP) on a smooth vault finds the pose only
// roughly or not at all, which is why the scheme colours its clouds by class.
TEST(Registration, LabelsMakeTheStartGeometryAloneDoesNot) {
  const io::ColoredCloud model = Vault();
  const Eigen::Isometry3d truth = Pose(-8, 4, Eigen::Vector3d(-0.5, 1.0, 2.0));
  const io::ColoredCloud view = View(model, truth, 0.01, 2);
  double labelled_error = 0;
  for (int variant = 3; variant >= 0; --variant) {  // labelled first, as the reference
    RegistrationOptions o = Scheme();
    o.constraint.enabled = variant & 1;
    const bool labels = variant & 2;
    o.icp.colored = labels;
    o.model.descriptor = labels ? Descriptor::kLabelContext : Descriptor::kFpfh;
    o.icp_classes = labels ? ClassRule::kOn : ClassRule::kOff;
    if (!labels) {  // the wide FPFH settings of the R methods
      o.model.feature_radius_mm = 2.5;
      o.ransac.inlier_mm = 0.5;
      o.ransac.iterations = 50000;
    }
    const PreparedModel prepared(model, o);
    const RegistrationResult r = Register(prepared, view, o);
    const double e_t = (r.target_from_source.translation() - truth.translation()).norm();
    std::printf("variant labels=%d constraint=%d: success %d e_t %.4f mm (%s; second opinion %s)\n",
                labels, variant & 1, r.success, e_t, r.reason.c_str(),
                SecondOpinionName(r.second_opinion));
    if (labels) {
      ASSERT_TRUE(r.success) << variant << ": " << r.reason;
      EXPECT_THAT(r.target_from_source, PoseNear(truth, kPoseTolDeg, kPoseTolMm)) << variant;
      labelled_error = std::max(labelled_error, e_t);
    } else if (r.success) {
      // Point-to-plane ICP slides along the smooth vault (measured: 24x the labelled error).
      EXPECT_THAT(r.target_from_source, Not(PoseNear(truth, 180.0, 10 * labelled_error)))
          << variant;
    }
  }
}

TEST(Registration, SmallEmptyAndHopelessTargetsAreResultsNotCrashes) {
  const io::ColoredCloud model = Vault();
  const RegistrationOptions o = Scheme();
  const PreparedModel prepared(model, o);
  const RegistrationResult empty = Register(prepared, io::ColoredCloud{}, o);
  EXPECT_FALSE(empty.success);
  EXPECT_THAT(empty.reason, HasSubstr("too few points"));
  io::ColoredCloud tiny;
  for (int i = 0; i < 5; ++i) {
    tiny.points_mm.emplace_back(i, 0, 0);
    tiny.rgb.push_back(io::LabelColor8(5));
    tiny.labels.push_back(5);
  }
  EXPECT_FALSE(Register(prepared, tiny, o).success);
  // A flat plane of one of the model's classes carries nothing to match: no consensus, or a fit
  // that ICP rejects.
  io::ColoredCloud plane;
  for (double y = 0; y < 6; y += 0.05) {
    for (double x = 0; x < 6; x += 0.05) {
      plane.points_mm.emplace_back(x + 50, y, 0);
      plane.rgb.push_back(io::LabelColor8(5));
      plane.labels.push_back(5);
    }
  }
  const RegistrationResult hopeless = Register(prepared, plane, o);
  EXPECT_FALSE(hopeless.success);
  EXPECT_GT(hopeless.correspondences, 3);  // it got as far as RANSAC
  EXPECT_TRUE(hopeless.reason.rfind("no consensus", 0) == 0 ||
              hopeless.reason.rfind("divergence", 0) == 0 ||
              hopeless.reason.rfind("out of the orientation bounds", 0) == 0)
      << hopeless.reason;
  // Non-finite points and tiny models are input errors.
  io::ColoredCloud bad = tiny;
  bad.points_mm[0].x() = NAN;
  EXPECT_THROW(Register(prepared, bad, o), InputError);
  EXPECT_THROW(PreparedModel(tiny, o), InputError);
}

// A wrong value is an error naming its field, at the boundary, never a "failure" or a clamp.
TEST(Registration, OptionsAreCheckedAtTheBoundary) {
  const io::ColoredCloud model = Vault();
  const RegistrationOptions good = Scheme();
  const PreparedModel prepared(model, good);
  const io::ColoredCloud view = View(model, Pose(5, 3, {0.5, 0.5, 1}), 0.01, 3);
  auto expect_error = [&](const RegistrationOptions& o, const std::string& field) {
    try {
      Register(prepared, view, o);
      ADD_FAILURE() << field << ": no error";
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(field));
    }
  };
  RegistrationOptions o = good;
  o.ransac.iterations = 0;
  expect_error(o, "RansacOptions.iterations");
  o = good;
  o.ransac.inlier_mm = -1;
  expect_error(o, "RansacOptions.inlier_mm must be >= 0 (0: derived), got -1");
  o = good;
  o.ransac.shortlist = 0;
  expect_error(o, "RansacOptions.shortlist");
  o = good;
  o.icp.lambda_geometric = 1.5;
  expect_error(o, "IcpOptions.lambda_geometric");
  o = good;
  o.icp_max_correspondence_mm = {0.8, 0};
  expect_error(o, "RegistrationOptions.icp_max_correspondence_mm");
  o = good;
  o.min_fitness = 2;
  expect_error(o, "RegistrationOptions.min_fitness");
  o = good;
  o.max_starts = 0;
  expect_error(o, "RegistrationOptions.max_starts");
  o = good;
  o.constraint.max_tilt_deg = -5;
  expect_error(o, "OrientationConstraint.max_tilt_deg");
  o = good;
  o.constraint.nominal *= 2;
  expect_error(o, "OrientationConstraint.nominal");
  o = good;
  o.model.voxel_mm = -1;
  expect_error(o, "ModelOptions.voxel_mm");  // checked even though Register does not use it
  try {
    PreparedModel(model, o);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("ModelOptions.voxel_mm must be >= 0 (0: derived), got -1"));
  }
  for (int bad : {-2, 1, 3}) {
    o = good;
    o.model.icp_gradient_neighbours = bad;
    expect_error(o, "ModelOptions.icp_gradient_neighbours must be -1 (all), 0 (derived) or >= 4");
  }
  EXPECT_EQ(Register(prepared, view, good).used.icp_gradient_neighbours, 16);
  // Label context needs labels on both clouds.
  io::ColoredCloud plain = view;
  plain.labels.clear();
  EXPECT_THROW(Register(prepared, plain, good), InputError);
  io::ColoredCloud plain_model = model;
  std::fill(plain_model.labels.begin(), plain_model.labels.end(), 0);
  EXPECT_THROW(PreparedModel(plain_model, good), InputError);
  // The model keeps what it was prepared with: options whose model part differs are refused, and
  // the options it was prepared with or the default model part register alike.
  RegistrationOptions other = good;
  other.model.voxel_mm = 0.5;
  other.model.descriptor = Descriptor::kFpfh;
  expect_error(other, "RegistrationOptions.model differs from the options the model was prepared");
  RegistrationOptions unset = good, derived = good;
  unset.model = ModelOptions{};
  derived.model = prepared.options();  // the derived lengths filled in
  const RegistrationResult a = Register(prepared, view, good), b = Register(prepared, view, unset),
                           c = Register(prepared, view, derived);
  ASSERT_TRUE(a.success) << a.reason;
  EXPECT_EQ(a.target_from_source.matrix(), b.target_from_source.matrix());
  EXPECT_EQ(a.target_from_source.matrix(), c.target_from_source.matrix());
  EXPECT_EQ(b.used.voxel_mm, 0.2);
}

// Lengths derived from the model (nothing given): the labelled Vault registers as with the
// skull's settings, and the derived values are reported.
TEST(Registration, DerivesItsScaleFromTheModel) {
  const io::ColoredCloud model = Vault();
  const Eigen::Isometry3d truth = Pose(12, 6, {1.5, -2.0, 3.0});
  const io::ColoredCloud view = View(model, truth, 0.01, 1);
  const PreparedModel prepared(model, ModelOptions{});
  EXPECT_EQ(prepared.options().descriptor, Descriptor::kAuto);  // both kinds prepared
  const RegistrationResult r = Register(prepared, view, RegistrationOptions{});
  ASSERT_TRUE(r.success) << r.reason;
  EXPECT_THAT(r.target_from_source, PoseNear(truth, kPoseTolDeg, kPoseTolMm));
  EXPECT_EQ(r.used.descriptor, Descriptor::kLabelContext);  // both clouds carry labels
  EXPECT_TRUE(r.used.icp_same_class);
  EXPECT_NEAR(r.used.model_spacing_mm, 0.05, 1e-3);
  // v = max(extent / 70, 2 x median spacing) (register.hpp, "Scale").
  EXPECT_DOUBLE_EQ(r.used.voxel_mm,
                   std::max(r.used.model_extent_mm / 70, 2 * r.used.model_spacing_mm));
  EXPECT_DOUBLE_EQ(r.used.feature_radius_mm, 5 * r.used.voxel_mm);
  ASSERT_EQ(r.used.icp_max_correspondence_mm.size(), 3u);
  EXPECT_DOUBLE_EQ(r.used.icp_max_correspondence_mm.back(), 0.75 * r.used.voxel_mm);
  std::printf("derived: extent %.2f mm, spacing %.3f mm, voxel %.3f mm; second opinion %s\n",
              r.used.model_extent_mm, r.used.model_spacing_mm, r.used.voxel_mm,
              SecondOpinionName(r.second_opinion));
  // Without labels on the target the same model takes the label-free path by itself.
  io::ColoredCloud plain = view;
  std::fill(plain.labels.begin(), plain.labels.end(), 0);
  const RegistrationResult f = Register(prepared, plain, RegistrationOptions{});
  EXPECT_EQ(f.used.descriptor, Descriptor::kFpfh);
  EXPECT_FALSE(f.used.icp_same_class);
}

// The constraint bounds the final pose, not only the start: a truth just outside the bounds is
// never reported as a success outside them.
TEST(Registration, ConstraintBoundsTheFinalPose) {
  const io::ColoredCloud model = Vault();
  for (const double tilt_deg : {20.5, 24.0}) {
    const Eigen::Isometry3d truth = Pose(5, tilt_deg, {0.5, -1.0, 2.0});
    const io::ColoredCloud view = View(model, truth, 0.01, 4);
    RegistrationOptions o = Scheme();
    o.constraint.max_tilt_deg = 20;
    const PreparedModel prepared(model, o);
    const RegistrationResult r = Register(prepared, view, o);
    std::printf("truth tilted %.1f deg, bound 20: success %d (%s)\n", tilt_deg, r.success,
                r.reason.c_str());
    EXPECT_TRUE(!r.success || o.constraint.Allows(r.target_from_source.linear())) << tilt_deg;
    o.constraint.max_tilt_deg = 30;  // within the bounds now
    const RegistrationResult in = Register(prepared, view, o);
    ASSERT_TRUE(in.success) << in.reason;
    EXPECT_THAT(in.target_from_source, PoseNear(truth, kPoseTolDeg, kPoseTolMm));
  }
}

// A two-fold symmetric object (invariant under (x, y) -> (-x, -y), a half turn about z) and its
// view through a symmetric window, moved by `truth`.
struct SymmetricScene {
  io::ColoredCloud model, view;
  Eigen::Isometry3d truth = Eigen::Isometry3d::Identity();
};
SymmetricScene Symmetric() {
  SymmetricScene s;
  for (double y = -6; y <= 6; y += 0.05) {
    for (double x = -6; x <= 6; x += 0.05) {
      // Bumps at +-(2, 1) and +-(-1, 3).
      auto bump = [&](double cx, double cy) {
        return 0.6 * std::exp(-((x - cx) * (x - cx) + (y - cy) * (y - cy)) / 1.5);
      };
      const double z = 0.02 * x * x - 0.05 * y * y + 0.03 * x * y + bump(2, 1) + bump(-2, -1) +
                       bump(-1, 3) + bump(1, -3);
      s.model.points_mm.emplace_back(x, y, z);
      s.model.rgb.emplace_back(128, 128, 128);
    }
  }
  s.truth.linear() = Eigen::AngleAxisd(10 * kDeg, Eigen::Vector3d(1, 2, 3).normalized()).matrix();
  s.truth.translation() = Eigen::Vector3d(0.3, -0.2, 0.4);
  for (size_t i = 0; i < s.model.points_mm.size(); ++i) {
    const Eigen::Vector3f& p = s.model.points_mm[i];
    if (std::abs(p.x()) > 4 || std::abs(p.y()) > 4.5) continue;  // symmetric too
    s.view.points_mm.push_back((s.truth * p.cast<double>()).cast<float>());
    s.view.rgb.push_back(s.model.rgb[i]);
  }
  return s;
}

// Two poses fit equally well. The second opinion finds the other one and reports the pose as
// ambiguous instead of guessing.
TEST(Registration, SymmetricObjectIsAmbiguousNotASuccess) {
  const SymmetricScene s = Symmetric();
  const PreparedModel prepared(s.model, ModelOptions{});
  const RegistrationResult r = Register(prepared, s.view, RegistrationOptions{});
  std::printf("symmetric: success %d, %s (second opinion %s, fitness %.3f / %.3f)\n", r.success,
              r.reason.c_str(), SecondOpinionName(r.second_opinion), r.fitness, r.second_fitness);
  EXPECT_FALSE(r.success);
  EXPECT_EQ(r.second_opinion, SecondOpinion::kAmbiguous);
  EXPECT_THAT(r.reason, HasSubstr("ambiguous"));
  // Without the second opinion it would have been a guess.
  RegistrationOptions o;
  o.second_opinion = false;
  EXPECT_TRUE(Register(prepared, s.view, o).success);
}

// The orientation constraint settles the same symmetry: the half-turned pose fits as well but
// twists 180 deg from the nominal rotation, so the pose within the bounds is kept, and the result
// records the other as rejected, with why.
TEST(Registration, TheOrientationConstraintSettlesASymmetry) {
  const SymmetricScene s = Symmetric();
  const PreparedModel prepared(s.model, ModelOptions{});
  RegistrationOptions o;
  o.constraint.enabled = true;
  o.constraint.nominal = s.truth.linear();
  const RegistrationResult r = Register(prepared, s.view, o);
  std::printf("constrained: success %d, %s (second opinion %s from %s: %s)\n", r.success,
              r.reason.c_str(), SecondOpinionName(r.second_opinion), r.second_origin.c_str(),
              r.second_rejection.c_str());
  ASSERT_TRUE(r.success) << r.reason;
  EXPECT_FALSE(r.ambiguous);
  EXPECT_THAT(r.target_from_source, PoseNear(s.truth, kPoseTolDeg, kPoseTolMm));
  EXPECT_EQ(r.second_opinion, SecondOpinion::kRejected);
  EXPECT_THAT(r.second_rejection, HasSubstr("out of the orientation bounds"));
  // The rejected pose is the half-turned one: 180 deg from the kept pose.
  const double apart_deg = Eigen::AngleAxisd(r.second_target_from_source.linear() *
                                             r.target_from_source.linear().transpose())
                               .angle() /
                           kDeg;
  EXPECT_NEAR(apart_deg, 180, 5);
}

TEST(Registration, VoxelDownsampleAveragesAndVotes) {
  io::ColoredCloud c;
  c.points_mm = {
      {0.01f, 0.01f, 0.01f}, {0.03f, 0.05f, 0.07f}, {0.05f, 0.03f, 0.05f}, {0.25f, 0.01f, 0.01f}};
  c.rgb = {{10, 20, 30}, {20, 30, 40}, {30, 40, 50}, {0, 0, 0}};
  c.labels = {2, 3, 3, 4};
  const io::ColoredCloud d = VoxelDownsample(c, 0.1);
  ASSERT_EQ(d.points_mm.size(), 2u);
  EXPECT_NEAR(d.points_mm[0].x(), 0.03f, 1e-6);
  EXPECT_NEAR(d.points_mm[0].z(), 0.13f / 3, 1e-6);
  EXPECT_EQ(d.rgb[0], (Eigen::Matrix<uint8_t, 3, 1>(20, 30, 40)));
  EXPECT_EQ(d.labels[0], 3);
  EXPECT_EQ(d.labels[1], 4);
  EXPECT_THROW(VoxelDownsample(c, 0), InputError);
}

// Library code leaves global state alone (DESIGN.md): reading clouds and registering them once
// set PCL's console verbosity for the whole process.
TEST(Registration, LeavesPclsGlobalVerbosityAlone) {
  const pcl::console::VERBOSITY_LEVEL before = pcl::console::getVerbosityLevel();
  pcl::console::setVerbosityLevel(pcl::console::L_DEBUG);
  TempDir dir;
  const io::ColoredCloud model = Vault(3, 3);
  io::WritePly(dir / "a.ply", model);
  const io::ColoredCloud back = ReadPly(dir / "a.ply");
  WriteText(dir / "not.ply", "not a ply file\n");
  EXPECT_THROW(ReadPly(dir / "not.ply"), InputError);
  RegistrationOptions o;
  o.model.descriptor = Descriptor::kFpfh;  // through PCL's normals and FPFH
  const PreparedModel prepared(back, o);
  Register(prepared, View(back, Pose(10, 5, {0.2, 0.1, 0}), 0.0, 1), o);
  EXPECT_EQ(pcl::console::getVerbosityLevel(), pcl::console::L_DEBUG);
  pcl::console::setVerbosityLevel(before);
}

TEST(Ply, ReadsWhatWeWriteAndOtherLayouts) {
  TempDir dir;
  io::ColoredCloud c = Vault(0.5, 0.5);
  io::WritePly(dir / "a.ply", c);
  const io::ColoredCloud back = ReadPly(dir / "a.ply");
  ASSERT_EQ(back.points_mm.size(), c.points_mm.size());
  EXPECT_EQ(back.points_mm, c.points_mm);
  EXPECT_EQ(back.rgb, c.rgb);
  EXPECT_EQ(back.labels, c.labels);
  // ASCII, doubles, properties in another order, no label.
  WriteText(dir / "b.ply",
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty uchar red\nproperty uchar green\n"
            "property uchar blue\nproperty double x\nproperty double y\nproperty double z\n"
            "end_header\n255 0 128 1.5 2.5 3.5\n1 2 3 -1 -2 -3\n");
  const io::ColoredCloud b = ReadPly(dir / "b.ply");
  ASSERT_EQ(b.points_mm.size(), 2u);
  EXPECT_EQ(b.points_mm[0], Eigen::Vector3f(1.5f, 2.5f, 3.5f));
  EXPECT_EQ(b.rgb[0], (Eigen::Matrix<uint8_t, 3, 1>(255, 0, 128)));
  EXPECT_TRUE(b.labels.empty());
  try {
    ReadPly(dir / "missing.ply");
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("missing.ply"));
  }
  WriteText(dir / "junk.ply", "not a ply file\n");
  EXPECT_THROW(ReadPly(dir / "junk.ply"), InputError);
}

TEST(MaskedCloud, KeepsFeaturePixelsInTheirLabelColours) {
  LinearModel m;
  m.p_rho_x_mm_per_px = m.p_rho_y_mm_per_px = 0.1;
  m.cx_px = 4;
  m.cy_px = 3;
  m.h_rho_px_per_mm = -2;
  m.width_px = 8;
  m.height_px = 6;
  cv::Mat d(6, 8, CV_32F, cv::Scalar(4.0f)), labels(6, 8, CV_8U, cv::Scalar(0));
  labels(cv::Rect(0, 0, 4, 6)).setTo(5);
  labels.at<uint8_t>(1, 6) = 2;
  d.at<float>(2, 1) = NAN;  // no disparity: left out
  const io::ColoredCloud c = MaskedCloud(m, d, labels, {false, false});
  ASSERT_EQ(c.points_mm.size(), 24u);  // 4 x 6 of class 5 less one, plus one of class 2
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    EXPECT_EQ(c.rgb[i], io::LabelColor8(c.labels[i]));
    EXPECT_FLOAT_EQ(c.points_mm[i].z(), -2.0f);  // d / h_rho
  }
  EXPECT_FLOAT_EQ(c.points_mm[0].x(), -0.4f);  // (0 - 4) 0.1
  // Desheared: x from the mean of the left and right columns, x - d / 2.
  const io::ColoredCloud s = MaskedCloud(m, d, labels, {false, true});
  EXPECT_FLOAT_EQ(s.points_mm[0].x(), -0.6f);
  EXPECT_THROW(MaskedCloud(m, d, labels(cv::Rect(0, 0, 4, 4)).clone(), {}), InputError);
}

}  // namespace
}  // namespace twin::pipeline
