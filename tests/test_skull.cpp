// The procedural skull against the anatomy facts of DESIGN.md and the mesh's own invariants.
#include <gtest/gtest.h>

#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "sim/skull.hpp"
#include "test_util.hpp"

namespace twin::sim {
namespace {

using twin::testing::ReadTestScene;

constexpr double kAnatomyTolMm = 0.3;  // the bound for the default seed
constexpr double kOnSurfaceTolMm = 1e-9;

TEST(Skull, ClosedWatertightAndConsistentlyOriented) {
  for (uint64_t seed : {0, 1, 7}) {
    const Skull s = GenerateSkull(seed, 48, 256);
    std::map<std::pair<int, int>, int> directed;
    for (const Eigen::Vector3i& f : s.mesh.faces) {
      for (int k = 0; k < 3; ++k) ++directed[{f[k], f[(k + 1) % 3]}];
    }
    for (const auto& [edge, count] : directed) {
      // Every directed edge once, and its reverse once: closed, manifold, oriented.
      ASSERT_EQ(count, 1) << "seed " << seed;
      ASSERT_EQ(directed.count({edge.second, edge.first}), 1u) << "seed " << seed << ": open edge";
    }
    // Euler characteristic of a sphere.
    std::set<std::pair<int, int>> undirected;
    for (const auto& [e, c] : directed)
      undirected.insert({std::min(e.first, e.second), std::max(e.first, e.second)});
    EXPECT_EQ(static_cast<long>(s.mesh.vertices_mm.size()) - static_cast<long>(undirected.size()) +
                  static_cast<long>(s.mesh.faces.size()),
              2);
    // Outward: the signed volume is positive.
    double volume = 0;
    for (const Eigen::Vector3i& f : s.mesh.faces) {
      volume +=
          s.mesh.vertices_mm[f[0]].cast<double>().dot(s.mesh.vertices_mm[f[1]].cast<double>().cross(
              s.mesh.vertices_mm[f[2]].cast<double>())) /
          6;
    }
    EXPECT_GT(volume, 0) << "seed " << seed;
  }
}

TEST(Skull, ThicknessWithinTheAnatomicalRangeAndThickerAlongSutures) {
  const SkullModel m(SkullParams::FromSeed(3));
  const Skull s = GenerateSkull(3, 64, 256);
  const size_t n = s.mesh.vertices_mm.size() / 2;  // outer then inner vertices
  for (size_t i = 0; i < n; ++i) {
    const double t = (s.mesh.vertices_mm[i] - s.mesh.vertices_mm[n + i]).cast<double>().norm();
    ASSERT_GE(t, 0.27 - 1e-5);
    ASSERT_LE(t, 0.70 + 1e-5);
  }
  const Eigen::Vector3d l = m.Lambda();
  EXPECT_GT(m.Thickness(0, -2), m.Thickness(2.5, -2) + 0.15);  // sagittal suture vs parietal
  EXPECT_GT(m.Thickness(l.x(), l.y()), 0.55);
  EXPECT_LT(m.Thickness(2.5, -2), 0.45);
}

TEST(Skull, LandmarksLieOnTheSurface) {
  for (uint64_t seed : {0, 2}) {
    const SkullModel m(SkullParams::FromSeed(seed));
    const Skull s = GenerateSkull(seed, 32, 64);
    for (const auto& [name, p] : s.landmarks) {
      EXPECT_NEAR(p.z(), m.OuterHeight(p.x(), p.y()), kOnSurfaceTolMm) << name;
    }
    EXPECT_EQ(m.Label(s.landmarks.at("bregma").x() + 0.01, 0), 3);  // bregma: on the coronal suture
    EXPECT_NEAR(s.landmarks.at("lambda").y(), m.params().lambda_y_mm, 1e-12);
  }
}

// The template is the mean vault of the six strains of the Maga et al. 2017 micro-CT atlas
// (`experiment fidelity`, README; their midline drops more steeply rostrally than the stereotaxic
// figures of DESIGN.md, 2.8 mm rather than 1.3 mm at 8 mm).
TEST(Skull, DorsalProfileMatchesTheAnatomyOfTheTemplate) {
  const SkullModel m(SkullParams::FromSeed(0));
  const double b = m.Bregma().z();
  EXPECT_NEAR(m.Lambda().z() - b, 0.0, kAnatomyTolMm);         // bregma-lambda level
  EXPECT_NEAR(m.Lambda().y(), -4.07, kAnatomyTolMm);           // bregma-lambda distance
  EXPECT_NEAR(m.OuterHeight(4, 0) - b, -1.18, kAnatomyTolMm);  // 4 mm lateral
  EXPECT_NEAR(m.OuterHeight(-4, 0) - b, -1.18, kAnatomyTolMm);
  EXPECT_NEAR(m.OuterHeight(0, 8) - b, -2.79, kAnatomyTolMm);   // 8 mm rostral
  EXPECT_NEAR(m.OuterHeight(0, -7) - b, -0.62, kAnatomyTolMm);  // 7 mm caudal
  EXPECT_NEAR(m.OuterHeight(0, -2) - b, 0.36, kAnatomyTolMm);   // the parietal bulge
  const SkullParams& p = m.params();
  EXPECT_NEAR(p.y_max_mm - p.y_min_mm, 19.6, 0.5);  // the vault's length and widths
  EXPECT_NEAR(2 * m.HalfWidth(0), 8.74, 0.3);
  EXPECT_NEAR(2 * m.HalfWidth(m.Lambda().y()), 9.18, 0.3);
}

TEST(Skull, DeterministicPerSeedAndVariesBetweenSeeds) {
  const Skull a = GenerateSkull(5, 40, 128), b = GenerateSkull(5, 40, 128),
              c = GenerateSkull(6, 40, 128);
  ASSERT_EQ(a.mesh.vertices_mm.size(), b.mesh.vertices_mm.size());
  EXPECT_EQ(a.mesh.vertices_mm, b.mesh.vertices_mm);
  EXPECT_EQ(cv::norm(a.mesh.material.image, b.mesh.material.image, cv::NORM_INF), 0);
  EXPECT_NE(a.mesh.vertices_mm, c.mesh.vertices_mm);
  EXPECT_NE(a.params.lambda_y_mm, c.params.lambda_y_mm);
  // The individuals stay within the strains' spread: the vault 8-10.5 mm wide, bregma-lambda
  // 3.3-4.9 mm.
  for (uint64_t seed = 1; seed < 20; ++seed) {
    const SkullModel m(SkullParams::FromSeed(seed));
    EXPECT_GT(2 * m.HalfWidth(m.params().widest_y_mm), 8.0) << seed;
    EXPECT_LT(2 * m.HalfWidth(m.params().widest_y_mm), 10.5) << seed;
    EXPECT_GT(-m.Lambda().y(), 3.3) << seed;
    EXPECT_LT(-m.Lambda().y(), 4.9) << seed;
    EXPECT_LT(std::abs(m.Lambda().z() - m.Bregma().z()), 0.1) << seed;
  }
}

// Rendered labels agree with the label texture projected through the ground-truth pose.
TEST(Skull, RenderedLabelsAgreeWithTheTextureThroughThePose) {
  Scene scene = ParseScene(ReadTestScene("procedural_skull.yaml"), "t.yaml", ".", {});
  auto r = MakeEmbreeRenderer(scene);
  const Frame f = r->Render(0);
  const SkullModel model(SkullParams::FromSeed(4));
  const Eigen::Isometry3d skull_from_left = f.cam_left_from_object[0].inverse();
  const Intrinsics& in = r->rig().intrinsics(Side::kLeft);
  int agree = 0, total = 0;
  for (int y = 0; y < in.height_px; ++y) {
    for (int x = 0; x < in.width_px; ++x) {
      const float z = f.left().depth_mm.at<float>(y, x);
      Eigen::Vector3d ray;
      if (!std::isfinite(z) || !PixelToRay(in, {x, y}, &ray)) continue;
      const Eigen::Vector3d p = skull_from_left * (ray * z);
      if (std::abs(p.z() - model.OuterHeight(p.x(), p.y())) > 1e-2)
        continue;  // the outer surface only
      // Away from class borders: a pixel covers about 0.077 mm.
      const uint8_t truth = model.Label(p.x(), p.y());
      bool border = false;
      for (double dx : {-0.1, 0.1}) {
        for (double dy : {-0.1, 0.1})
          border = border || model.Label(p.x() + dx, p.y() + dy) != truth;
      }
      if (border) continue;
      ++total;
      agree += f.left().labels.at<uint8_t>(y, x) == truth;
    }
  }
  ASSERT_GT(total, 20000);  // the vault covers about 250 mm^2 at 13 px per mm
  RecordProperty("agreement", std::to_string(static_cast<double>(agree) / total));
  EXPECT_GE(static_cast<double>(agree) / total, 0.995);
}

}  // namespace
}  // namespace twin::sim

namespace twin::sim {
namespace {

// Mean CIELAB of the texels of `color` whose label in `labels` is one of `classes`.
cv::Vec3d MeanLab(const cv::Mat& color, const cv::Mat& labels, std::initializer_list<int> classes) {
  cv::Mat f, lab, mask = cv::Mat::zeros(labels.size(), CV_8U);
  for (int c : classes) mask |= (labels == c);
  color.convertTo(f, CV_32FC3, 1.0 / 255);
  cv::cvtColor(f, lab, cv::COLOR_BGR2Lab);
  const cv::Scalar m = cv::mean(lab, mask);
  return {m[0], m[1], m[2]};
}

TEST(LivingBone, ChangesTheColoursAndNeverTheLabels) {
  SkullParams dry = SkullParams::FromSeed(3);
  SkullParams living = dry;
  living.translucency = 0.9;
  living.parietal_pallor = 0.8;
  living.brain_vessels = 10;
  living.suture_blood = 0.6;
  living.blood_pools = 3;
  const Skull a = GenerateSkull(dry, 48, 512), b = GenerateSkull(living, 48, 512);
  // Labels are the exact layout of the sutures, whatever the bone looks like.
  EXPECT_EQ(cv::norm(a.mesh.material.label_image, b.mesh.material.label_image, cv::NORM_INF), 0);
  const cv::Mat& labels = b.mesh.material.label_image;
  // Dry ivory bone against living: redder (a*), and the parietals paler than the frontal bone.
  const cv::Vec3d dry_parietal = MeanLab(a.mesh.material.image, labels, {5, 6});
  const cv::Vec3d parietal = MeanLab(b.mesh.material.image, labels, {5, 6});
  const cv::Vec3d sutures = MeanLab(b.mesh.material.image, labels, {1, 2, 3, 4});
  EXPECT_GT(parietal[1], dry_parietal[1] + 5) << "a*: the living bone is redder";
  EXPECT_GT(parietal[0], sutures[0] + 5) << "L*: pale parietals against their darker rims";
  // Off, it is the dry bone exactly.
  SkullParams off = living;
  off.translucency = off.parietal_pallor = off.suture_blood = 0;
  off.brain_vessels = off.blood_pools = 0;
  EXPECT_EQ(cv::norm(a.mesh.material.image, GenerateSkull(off, 48, 512).mesh.material.image,
                     cv::NORM_INF),
            0);
}

}  // namespace
}  // namespace twin::sim
