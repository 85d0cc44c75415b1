// The OpenGL renderer against the Embree renderer on the same scenes (both GL contexts), and
// against the analytic plate. Without a GL context these tests fail, unless TWIN_ALLOW_NO_GL=1
// (then they skip).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "test_scenes.hpp"
#include "test_util.hpp"

namespace twin::sim {
// Names the parameter in test listings (ctest shows it).
void PrintTo(GlContext c, std::ostream* os) {
  *os << (c == GlContext::kEgl ? "egl" : (c == GlContext::kEglDevice ? "egl_device" : "osmesa"));
}
}  // namespace twin::sim

namespace twin {
namespace {

using testing::FrontoParallelPlate;
using testing::ReadTestScene;

constexpr double kDepthTolMm = 1e-3;      // interior pixels, GL vs Embree
constexpr double kDisparityTolPx = 1e-3;  // interior pixels, GL vs Embree
constexpr double kLabelAgreement = 0.995;
constexpr double kRgbMeanAbsTol = 2.0;     // levels of 255, over all pixels and channels
constexpr double kPlateDepthTolMm = 1e-4;  // GL vs the analytic plate (test_render.cpp's bound)
constexpr double kNormalTol = 1e-6;
// A depth step larger than this between neighbours is a silhouette (the scenes' steepest
// surfaces change by < 0.1 mm per pixel).
constexpr double kSilhouetteJumpMm = 0.3;
constexpr int kInteriorErodePx = 2;

const char* ContextName(sim::GlContext c) {
  if (c == sim::GlContext::kEgl) return "egl";
  return c == sim::GlContext::kEglDevice ? "egl_device" : "osmesa";
}

sim::Scene SceneOf(const std::string& yaml, std::vector<std::string> overrides) {
  return sim::ParseScene(yaml, "test scene", TWIN_SOURCE_DIR, overrides);
}

// A GL renderer, or a skip where TWIN_ALLOW_NO_GL=1 says a machine may have no GL.
bool MakeGl(sim::Scene scene, sim::GlContext context, std::unique_ptr<sim::Renderer>* out) {
  scene.render.backend = sim::RenderBackend::kGl;
  scene.render.gl_context = context;
  try {
    *out = sim::MakeRenderer(scene);
    return true;
  } catch (const InputError&) {
    throw;
  } catch (const std::runtime_error& e) {
    const char* allow = std::getenv("TWIN_ALLOW_NO_GL");
    if (allow != nullptr && std::string(allow) == "1") return false;
    ADD_FAILURE() << ContextName(context) << ": " << e.what()
                  << " (set TWIN_ALLOW_NO_GL=1 on a machine without GL)";
    return false;
  }
}

// Pixels valid in both depth maps and at least kInteriorErodePx away from an invalid pixel or a
// depth step.
cv::Mat InteriorMask(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat mask(a.size(), CV_8U, cv::Scalar(0));
  for (int y = 0; y < a.rows; ++y) {
    for (int x = 0; x < a.cols; ++x) {
      const float za = a.at<float>(y, x), zb = b.at<float>(y, x);
      if (!std::isfinite(za) || !std::isfinite(zb)) continue;
      bool step = false;
      for (const auto& [dx, dy] :
           {std::pair{1, 0}, std::pair{0, 1}, std::pair{-1, 0}, std::pair{0, -1}}) {
        const int xx = x + dx, yy = y + dy;
        if (xx < 0 || yy < 0 || xx >= a.cols || yy >= a.rows) continue;
        const float n = a.at<float>(yy, xx);
        step |= !std::isfinite(n) || std::abs(n - za) > kSilhouetteJumpMm;
      }
      if (!step) mask.at<uint8_t>(y, x) = 255;
    }
  }
  cv::erode(mask, mask,
            cv::getStructuringElement(cv::MORPH_RECT,
                                      cv::Size(2 * kInteriorErodePx + 1, 2 * kInteriorErodePx + 1)),
            cv::Point(-1, -1), 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  return mask;
}

struct Agreement {
  double depth_max_mm = 0;
  double label_fraction = 0;
  double rgb_mean_abs = 0;
  double interior_fraction = 0;
};

Agreement Compare(const sim::CameraImages& e, const sim::CameraImages& g) {
  Agreement r;
  const cv::Mat interior = InteriorMask(e.depth_mm, g.depth_mm);
  r.interior_fraction = cv::countNonZero(interior) / static_cast<double>(interior.total());
  size_t same_label = 0;
  for (int y = 0; y < e.depth_mm.rows; ++y) {
    for (int x = 0; x < e.depth_mm.cols; ++x) {
      same_label += e.labels.at<uint8_t>(y, x) == g.labels.at<uint8_t>(y, x);
      if (interior.at<uint8_t>(y, x) == 0) continue;
      r.depth_max_mm = std::max(r.depth_max_mm, std::abs<double>(e.depth_mm.at<float>(y, x) -
                                                                 g.depth_mm.at<float>(y, x)));
    }
  }
  r.label_fraction = same_label / static_cast<double>(e.labels.total());
  cv::Mat diff;
  cv::absdiff(e.rgb, g.rgb, diff);
  const cv::Scalar m = cv::mean(diff);
  r.rgb_mean_abs = (m[0] + m[1] + m[2]) / 3;
  return r;
}

// Renders frame 0 with both backends and checks every output against the tolerances.
void ExpectAgreement(const std::string& name, const sim::Scene& scene, sim::GlContext context) {
  SCOPED_TRACE(fmt::format("{} ({})", name, ContextName(context)));
  std::unique_ptr<sim::Renderer> gl;
  if (!MakeGl(scene, context, &gl)) GTEST_SKIP() << "no GL context (TWIN_ALLOW_NO_GL=1)";
  sim::Scene embree_scene = scene;
  embree_scene.render.backend = sim::RenderBackend::kEmbree;
  const sim::Frame e = sim::MakeRenderer(embree_scene)->Render(0);
  const sim::Frame g = gl->Render(0);
  for (int c = 0; c < 2; ++c) {
    const Agreement a = Compare(e.camera[c], g.camera[c]);
    std::printf("%s %s camera %d: depth max %.2e mm on %.1f %% interior, labels %.6f, rgb %.5f\n",
                name.c_str(), ContextName(context), c, a.depth_max_mm, 100 * a.interior_fraction,
                a.label_fraction, a.rgb_mean_abs);
    EXPECT_GT(a.interior_fraction, 0.5) << "camera " << c;
    EXPECT_LT(a.depth_max_mm, kDepthTolMm) << "camera " << c;
    EXPECT_GE(a.label_fraction, kLabelAgreement) << "camera " << c;
    EXPECT_LE(a.rgb_mean_abs, kRgbMeanAbsTol) << "camera " << c;
  }
  // Normals (left): the same faces give the same normals up to float barycentrics.
  const cv::Mat interior = InteriorMask(e.left().depth_mm, g.left().depth_mm);
  double normal_max = 0, disp_max = 0, vpar_max = 0;
  size_t both = 0, one = 0;
  for (int y = 0; y < interior.rows; ++y) {
    for (int x = 0; x < interior.cols; ++x) {
      const float de = e.disparity_left.at<float>(y, x), dg = g.disparity_left.at<float>(y, x);
      if (std::isfinite(de) != std::isfinite(dg)) ++one;
      if (interior.at<uint8_t>(y, x) == 0) continue;
      normal_max = std::max(normal_max, cv::norm(e.left().normals.at<cv::Vec3f>(y, x) -
                                                 g.left().normals.at<cv::Vec3f>(y, x)));
      if (!std::isfinite(de) || !std::isfinite(dg)) continue;
      ++both;
      disp_max = std::max<double>(disp_max, std::abs(de - dg));
      vpar_max = std::max<double>(
          vpar_max, std::abs(e.vparallax_left.at<float>(y, x) - g.vparallax_left.at<float>(y, x)));
    }
  }
  std::printf(
      "%s %s disparity max %.2e px, vparallax max %.2e px on %zu px; visibility differs on "
      "%.3f %%; normals max %.2e\n",
      name.c_str(), ContextName(context), disp_max, vpar_max, both, 100.0 * one / interior.total(),
      normal_max);
  EXPECT_GT(both, interior.total() / 2);
  EXPECT_LT(disp_max, kDisparityTolPx);
  EXPECT_LT(vpar_max, kDisparityTolPx);
  EXPECT_LT(one, interior.total() / 200) << "visible in the right camera by one backend only";
  EXPECT_LT(normal_max, 1e-3);
}

const std::vector<std::string> kDistortion = {"rig.distortion.k1=3.0", "rig.distortion.p1=0.001",
                                              "rig.distortion_right.k1=-2.0",
                                              "rig.distortion_right.p2=0.002"};

class GlVsEmbree : public ::testing::TestWithParam<sim::GlContext> {};

TEST_P(GlVsEmbree, DefaultSceneWithDistortion) {
  ExpectAgreement("default", SceneOf(sim::DefaultSceneText(), kDistortion), GetParam());
}

TEST_P(GlVsEmbree, ProceduralSkullWithDistortion) {
  ExpectAgreement(
      "skull",
      SceneOf(io::ReadFile(std::string(TWIN_SOURCE_DIR) + "/scenes/skull.yaml"), kDistortion),
      GetParam());
}

TEST_P(GlVsEmbree, CheckerboardWithDistortionAndFourSamples) {
  ExpectAgreement("checkerboard", SceneOf(ReadTestScene("checkerboard_before_plate.yaml"), {}),
                  GetParam());
}

TEST_P(GlVsEmbree, FrontoParallelPlateDepthIsAnalytic) {
  for (const std::string dist : {"{k1: 0}", "{k1: 3.0, k2: -10.0, p1: 0.001, p2: 0.001}"}) {
    const double d = 503.25;
    std::unique_ptr<sim::Renderer> gl;
    if (!MakeGl(SceneOf(ReadTestScene("fronto_parallel_plate.yaml"), FrontoParallelPlate(d, dist)),
                GetParam(), &gl))
      GTEST_SKIP() << "no GL context (TWIN_ALLOW_NO_GL=1)";
    const sim::Frame f = gl->Render(0);
    double worst = 0, worst_n = 0;
    for (int y = 0; y < f.left().depth_mm.rows; ++y) {
      for (int x = 0; x < f.left().depth_mm.cols; ++x) {
        const float z = f.left().depth_mm.at<float>(y, x);
        ASSERT_TRUE(std::isfinite(z)) << "the plate fills the view; " << x << "," << y;
        worst = std::max(worst, std::abs(z - d));
        const cv::Vec3f n = f.left().normals.at<cv::Vec3f>(y, x);
        worst_n = std::max(worst_n, cv::norm(cv::Vec3d(n[0], n[1], n[2]) - cv::Vec3d(0, 0, -1)));
      }
    }
    EXPECT_LT(worst, kPlateDepthTolMm) << dist;
    EXPECT_LT(worst_n, kNormalTol) << dist;
  }
}

bool SameBytes(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), a.cols * a.elemSize()) != 0) return false;
  }
  return true;
}

TEST_P(GlVsEmbree, SameImagesForOneAndTwoThreads) {
  const std::vector<std::string> base = {"render.samples_per_pixel=4", "rig.sensor.binning=4",
                                         "rig.distortion.k1=2.0"};
  sim::Frame frames[2];
  for (int t = 0; t < 2; ++t) {
    std::vector<std::string> o = base;
    o.push_back(fmt::format("render.threads={}", t + 1));
    std::unique_ptr<sim::Renderer> gl;
    if (!MakeGl(sim::LoadDefaultScene(o), GetParam(), &gl))
      GTEST_SKIP() << "no GL context (TWIN_ALLOW_NO_GL=1)";
    frames[t] = gl->Render(0);
  }
  for (int c = 0; c < 2; ++c) {
    EXPECT_TRUE(SameBytes(frames[0].camera[c].rgb, frames[1].camera[c].rgb)) << "rgb " << c;
    EXPECT_TRUE(SameBytes(frames[0].camera[c].depth_mm, frames[1].camera[c].depth_mm)) << c;
    EXPECT_TRUE(SameBytes(frames[0].camera[c].labels, frames[1].camera[c].labels)) << c;
  }
  EXPECT_TRUE(SameBytes(frames[0].left().normals, frames[1].left().normals));
  EXPECT_TRUE(SameBytes(frames[0].disparity_left, frames[1].disparity_left));
  EXPECT_TRUE(SameBytes(frames[0].vparallax_left, frames[1].vparallax_left));
}

INSTANTIATE_TEST_SUITE_P(Contexts, GlVsEmbree,
                         ::testing::Values(sim::GlContext::kEgl, sim::GlContext::kEglDevice,
                                           sim::GlContext::kOsMesa),
                         [](const ::testing::TestParamInfo<sim::GlContext>& i) {
                           return std::string(ContextName(i.param));
                         });

// Both contexts alive at once in one process, and renderers made one after another, share
// nothing they should not (EGL displays are process-wide).
TEST(GlRenderer, ContextsCoexistAndOutliveEachOther) {
  const sim::Scene scene = sim::LoadDefaultScene({"rig.sensor.binning=8"});
  std::unique_ptr<sim::Renderer> a, b, c;
  if (!MakeGl(scene, sim::GlContext::kEgl, &a) || !MakeGl(scene, sim::GlContext::kEgl, &b) ||
      !MakeGl(scene, sim::GlContext::kOsMesa, &c)) {
    GTEST_SKIP() << "no GL context (TWIN_ALLOW_NO_GL=1)";
  }
  const sim::Frame fa = a->Render(0);
  a.reset();  // b's context must survive a's end
  const sim::Frame fb = b->Render(0), fc = c->Render(0);
  EXPECT_TRUE(SameBytes(fa.left().depth_mm, fb.left().depth_mm));
  EXPECT_TRUE(SameBytes(fa.left().labels, fc.left().labels) ||
              cv::norm(fa.left().depth_mm, fc.left().depth_mm, cv::NORM_INF) < 1e-3);
  EXPECT_GT(b->TraceRawPrimaryRays(0), 0u);
}

TEST(GlRenderer, SceneKeysAreCheckedStrictly) {
  auto message = [](const std::vector<std::string>& o) {
    try {
      sim::LoadDefaultScene(o);
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(message({"render.backend=vulkan"}).find("render.backend"), std::string::npos);
  EXPECT_NE(message({"render.gl_context=glx"}).find("render.gl_context"), std::string::npos);
  EXPECT_NE(message({"render.gl_oversample=0"}).find("render.gl_oversample"), std::string::npos);
  EXPECT_NE(message({"render.backend=gl", "rig.defocus.enabled=true"}).find("rig.defocus.enabled"),
            std::string::npos);
  EXPECT_NE(message({"render.backend=gl", "render.shadows=true"}).find("render.shadows"),
            std::string::npos);
  EXPECT_EQ(message({"render.backend=gl", "render.gl_context=osmesa"}), "");
  const sim::Scene s = sim::LoadDefaultScene({"render.backend=gl", "render.gl_context=osmesa"});
  EXPECT_EQ(s.render.backend, sim::RenderBackend::kGl);
  EXPECT_EQ(s.render.gl_context, sim::GlContext::kOsMesa);
  EXPECT_EQ(sim::LoadDefaultScene({}).render.backend, sim::RenderBackend::kEmbree);
}

}  // namespace
}  // namespace twin
