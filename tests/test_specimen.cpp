// Specimens from meshes, against the procedural skull's exact surface: the dorsal vault map and
// its thickness measured on the mesh, and the skull frame found from landmarks and symmetry.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>

#include "pipeline/io/errors.hpp"
#include "sim/dorsal_map.hpp"
#include "sim/specimen.hpp"

namespace twin::sim {
namespace {

// The mesh samples the analytic surface every 0.03 mm across and 0.06 mm along; on the vault its
// chords sag by under a micrometre. The suture grooves (0.04 mm deep, 0.09 mm wide: curvature
// about 10/mm at their floor) are cut by the triangles and by the map's 0.05 mm bilinear cells
// by curvature x spacing^2 / 8 each, 0.0045 + 0.003 mm.
constexpr double kSutureZoneMm = 0.4;  // within this of a suture line: its groove
constexpr double kMeshHeightTolMm = 2e-3;
constexpr double kGrooveHeightTolMm = 0.008;
// Thickness: the mesh's inner vertices lie along the exact normal; the ray follows the height
// map's normal over +-0.25 mm, the bone plate's rather than the groove's. Away from sutures the
// two agree. Within 0.4 mm of one the two are different measures: the generator's normal
// follows the groove's walls (up to 25 degrees) while the thickness rises from 0.33 to 0.66 mm
// over 0.27 mm, so its inner surface is displaced sideways; there the map's thickness is only
// held to the generator's range.
constexpr double kThicknessTolMm = 0.01;
// A bridged gap's height is a weighted mean of its rim's: on a vault curving by about 0.35/mm,
// off by curvature x radius^2 / 2 = 0.011 mm at the centre of a 0.25 mm hole.
constexpr double kBridgeTolMm = 0.02;
// The template is mirror-symmetric but for its sutures' meander (0.04 mm grooves).
constexpr double kFrameTolDeg = 0.1;

TEST(DorsalMap, MeasuresTheProceduralVaultExactly) {
  const Skull skull = GenerateSkull(3, 320, 64);
  const SkullModel model(skull.params);
  const DorsalMap map(skull.mesh, skull.params);
  int inside = 0, checked_thickness = 0;
  for (double y = -6; y <= 9; y += 0.37) {
    for (double x = -3.5; x <= 3.5; x += 0.29) {
      if (std::abs(x) > model.HalfWidth(y) - 0.5) continue;  // the rim's edge
      ASSERT_TRUE(map.Contains(x, y)) << x << ", " << y;
      ++inside;
      const bool groove = model.SutureDistance(x, y) <= kSutureZoneMm;
      EXPECT_NEAR(map.OuterHeight(x, y), model.OuterHeight(x, y),
                  groove ? kGrooveHeightTolMm : kMeshHeightTolMm)
          << x << ", " << y;
      const double t = map.Thickness(x, y);
      if (std::isfinite(t)) {
        if (model.SutureDistance(x, y) > kSutureZoneMm) {
          EXPECT_NEAR(t, model.Thickness(x, y), kThicknessTolMm) << x << ", " << y;
        } else {
          EXPECT_GE(t, 0.27 - kThicknessTolMm) << x << ", " << y;
          EXPECT_LE(t, 0.70 + kThicknessTolMm) << x << ", " << y;
        }
        ++checked_thickness;
      }
      EXPECT_EQ(map.Label(x, y), model.Label(x, y)) << x << ", " << y;
    }
  }
  EXPECT_GT(checked_thickness, 0.95 * inside);
  // Off the footprint: nothing.
  EXPECT_FALSE(map.Contains(0, skull.params.y_max_mm + 1));
  EXPECT_FALSE(map.Contains(model.HalfWidth(0) + 0.5, 0));
  EXPECT_EQ(map.gap_cells(), 0u);
}

TEST(DorsalMap, BridgesSmallGapsAndKeepsThemUnmeasured) {
  Skull skull = GenerateSkull(3, 200, 64);
  const SkullModel model(skull.params);
  // A hole of about 0.5 mm across in the outer and inner surfaces at (2, -2).
  std::vector<Eigen::Vector3i> kept;
  for (const Eigen::Vector3i& f : skull.mesh.faces) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int k = 0; k < 3; ++k) c += skull.mesh.vertices_mm[f[k]].cast<double>() / 3;
    if ((c.head<2>() - Eigen::Vector2d(2, -2)).norm() > 0.25) kept.push_back(f);
  }
  skull.mesh.faces = kept;
  const DorsalMap map(skull.mesh, skull.params);
  EXPECT_GT(map.gap_cells(), 50u);
  ASSERT_TRUE(map.Contains(2, -2));
  EXPECT_NEAR(map.OuterHeight(2, -2), model.OuterHeight(2, -2), kBridgeTolMm);  // bridged
  EXPECT_TRUE(std::isnan(map.Thickness(2, -2)));                                // but not bone
  // The ray from above falls through the hole (to nothing, NaN, or far below).
  EXPECT_FALSE(map.TopHeight(2, -2) > model.OuterHeight(2, -2) - 1);
}

TEST(Specimen, FrameFromLandmarksAndSymmetryUndoesAnyPose) {
  const Skull skull = GenerateSkull(0, 120, 64);
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = (Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.3, -1, 0.4).normalized()) *
                   Eigen::AngleAxisd(-0.6, Eigen::Vector3d::UnitY()))
                      .toRotationMatrix();
  pose.translation() = Eigen::Vector3d(-3, 11, 250);
  LandmarkedMesh in;
  in.source = "moved template";
  in.mesh = skull.mesh;
  for (Eigen::Vector3f& v : in.mesh.vertices_mm) v = (pose * v.cast<double>()).cast<float>();
  for (Eigen::Vector3f& n : in.mesh.normals) n = (pose.linear() * n.cast<double>()).cast<float>();
  in.bregma = pose * skull.landmarks.at("bregma");
  in.lambda = pose * skull.landmarks.at("lambda");
  const Eigen::Vector3d dorsal = DorsalDirection(in.mesh, in.bregma, in.lambda);
  const Eigen::Vector3d truth = pose.linear() * Eigen::Vector3d::UnitZ();
  // The template's bregma-lambda line is level, so the skull's +z is the dorsal direction.
  const Eigen::Vector3d y = (in.bregma - in.lambda).normalized();
  const Eigen::Vector3d truth_perp = (truth - truth.dot(y) * y).normalized();
  EXPECT_LT(std::acos(std::min(1.0, dorsal.dot(truth_perp))) * 180 / M_PI, kFrameTolDeg);
  const SkullSpecimen s = MeshSpecimen(in);
  // Back in the skull frame: lambda where the generator put it (relative to bregma).
  const Eigen::Vector3d l = skull.landmarks.at("lambda") - skull.landmarks.at("bregma");
  EXPECT_NEAR(s.landmarks.at("lambda").y(), l.y(), 0.01);
  EXPECT_NEAR(s.landmarks.at("lambda").x(), 0, 1e-6);
}

TEST(Specimen, DegenerateInputIsAnInputError) {
  LandmarkedMesh in;
  in.source = "empty";
  EXPECT_THROW(MeshSpecimen(in), InputError);
  const Skull skull = GenerateSkull(0, 40, 64);
  in.mesh = skull.mesh;
  in.bregma = skull.landmarks.at("bregma");
  in.lambda = in.bregma;  // coincide
  EXPECT_THROW(MeshSpecimen(in), InputError);
  in.lambda = skull.landmarks.at("lambda") + Eigen::Vector3d(0, 0, 3);  // 3 mm off the bone
  EXPECT_THROW(MeshSpecimen(in), InputError);
  EXPECT_THROW(FolderSpecimen("/nonexistent/skull"), InputError);
}

}  // namespace
}  // namespace twin::sim
