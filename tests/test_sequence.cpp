// Capture sequences (issue: the specimen): the paper's 105-frame registration experiment, a
// static skull with per-frame light flicker, sensor noise and a moving drill.
#include <gtest/gtest.h>

#include <cmath>
#include <numeric>
#include <opencv2/core.hpp>

#include "sim/renderer.hpp"
#include "sim/scene.hpp"

namespace twin::sim {
namespace {

constexpr char kSequence[] = TWIN_SOURCE_DIR "/scenes/skull_sequence.yaml";
constexpr double kPoseTol = 1e-12;
// 105 draws of 1 + 0.03 N(0, 1): the sample mean is within 4 sigma (0.012) of 1 and the sample
// RMS within about 5 sigma (0.01) of 0.03.
constexpr double kGainMeanTol = 0.012;
constexpr double kGainRmsTol = 0.01;
// Radiance scales with the light gain; 8-bit rounding over many pixels moves the ratio < 0.2%.
constexpr double kGainRatioTol = 2e-3;

size_t ObjectIndex(const Scene& s, const std::string& name) {
  for (size_t i = 0; i < s.objects.size(); ++i) {
    if (s.objects[i].name == name) return i;
  }
  ADD_FAILURE() << "no object " << name;
  return 0;
}

TEST(Sequence, SkullSequenceIsThePapersExperiment) {
  const Scene s = LoadScene(kSequence);
  EXPECT_EQ(s.frames, 105);
  const SceneObject& skull = s.objects[ObjectIndex(s, "skull")];
  const SceneObject& drill = s.objects[ObjectIndex(s, "drill")];
  ASSERT_EQ(drill.path_mm.size(), 4u);
  for (int f = 0; f < s.frames; ++f) {
    EXPECT_TRUE(s.RigFromObject(skull, f).isApprox(skull.rig_from_object, kPoseTol)) << f;
  }
  // The drill starts and ends at its path's ends and moves between consecutive frames.
  const Eigen::Vector3d t0 = drill.rig_from_object.translation();
  EXPECT_LT((s.RigFromObject(drill, 0).translation() - (t0 + drill.path_mm.front())).norm(),
            kPoseTol);
  EXPECT_LT((s.RigFromObject(drill, 104).translation() - (t0 + drill.path_mm.back())).norm(),
            kPoseTol);
  for (int f = 1; f < s.frames; ++f) {
    EXPECT_GT(
        (s.RigFromObject(drill, f).translation() - s.RigFromObject(drill, f - 1).translation())
            .norm(),
        1e-3)
        << f;
  }
  // Halfway along the middle segment, the drill is halfway between its keyframes: frame 52 of
  // 0..104 is t = 0.5, i.e. the midpoint of path[1] and path[2].
  const Eigen::Vector3d mid = t0 + 0.5 * (drill.path_mm[1] + drill.path_mm[2]);
  EXPECT_LT((s.RigFromObject(drill, 52).translation() - mid).norm(), 1e-9);

  // Light flicker: seeded, per frame, with the stated relative RMS.
  std::vector<double> gains;
  for (int f = 0; f < s.frames; ++f) gains.push_back(s.LightGain(f));
  const double mean = std::accumulate(gains.begin(), gains.end(), 0.0) / gains.size();
  double ss = 0;
  for (double g : gains) ss += (g - mean) * (g - mean);
  EXPECT_NEAR(mean, 1.0, kGainMeanTol);
  EXPECT_NEAR(std::sqrt(ss / (gains.size() - 1)), 0.03, kGainRmsTol);
  const Scene again = LoadScene(kSequence);
  const Scene other_seed = LoadScene(kSequence, {"seed=8"});
  int differ = 0;
  for (int f = 0; f < s.frames; ++f) {
    EXPECT_EQ(again.LightGain(f), gains[f]);
    differ += other_seed.LightGain(f) != gains[f];
  }
  EXPECT_GT(differ, 100);
}

TEST(Sequence, FramesShareTheSkullPoseAndDifferInLightNoiseAndDrill) {
  // Noise off and no ambient term, so that the image scales exactly with the light gain.
  const Scene s = LoadScene(kSequence, {"rig.noise.enabled=false", "render.ambient=0"});
  const size_t skull = ObjectIndex(s, "skull"), drill = ObjectIndex(s, "drill");
  auto renderer = MakeEmbreeRenderer(s);
  const Frame a = renderer->Render(0), b = renderer->Render(60);
  EXPECT_TRUE(a.cam_left_from_object[skull].isApprox(b.cam_left_from_object[skull], kPoseTol));
  EXPECT_GT(
      (a.cam_left_from_object[drill].translation() - b.cam_left_from_object[drill].translation())
          .norm(),
      1.0);
  // Over pixels that see the same surface point in both frames (not the drill), the image
  // ratio is the light-gain ratio.
  double sum_a = 0, sum_b = 0;
  int same = 0, moved = 0;
  for (int y = 0; y < a.left().rgb.rows; ++y) {
    for (int x = 0; x < a.left().rgb.cols; ++x) {
      const float da = a.left().depth_mm.at<float>(y, x), db = b.left().depth_mm.at<float>(y, x);
      if (!(da == db)) {
        moved += std::isfinite(da) || std::isfinite(db);
        continue;
      }
      const cv::Vec3b pa = a.left().rgb.at<cv::Vec3b>(y, x), pb = b.left().rgb.at<cv::Vec3b>(y, x);
      if (pa[1] == 255 || pb[1] == 255 || pa[1] < 20) continue;  // saturated or too dark
      sum_a += pa[1];
      sum_b += pb[1];
      ++same;
    }
  }
  EXPECT_GT(moved, 200);  // the drill's footprint changed
  ASSERT_GT(same, 100000);
  EXPECT_NEAR(sum_b / sum_a, s.LightGain(60) / s.LightGain(0), kGainRatioTol);
  EXPECT_GT(std::abs(s.LightGain(60) / s.LightGain(0) - 1), 5 * kGainRatioTol)
      << "pick frames with different gains";

  // With noise on, the same frame renders the same bytes again and other frames differ.
  const Scene noisy = LoadScene(kSequence, {"render.ambient=0"});
  auto r2 = MakeEmbreeRenderer(noisy);
  const Frame n0 = r2->Render(0), n0_again = r2->Render(0), n1 = r2->Render(1);
  EXPECT_EQ(cv::norm(n0.left().rgb, n0_again.left().rgb, cv::NORM_INF), 0);
  EXPECT_GT(cv::norm(n0.left().rgb, n1.left().rgb, cv::NORM_L1), 0);
}

}  // namespace
}  // namespace twin::sim
