// A lab's disparity code (OpenCV's block matcher) checked against the bench's exact ground truth.
#include <cstdio>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "validation/api/bench.hpp"
#include "validation/score/score.hpp"

int main() {
  try {
    // The built-in dome on the plate, with a little more read noise than the default.
    const twin::bench::Bench bench = twin::bench::Bench::Default({"rig.noise.read_noise_e=8"});
    const twin::sim::Frame frame = bench.Render(0);
    cv::Mat l, r, d16;
    cv::cvtColor(frame.left().rgb, l, cv::COLOR_BGR2GRAY);
    cv::cvtColor(frame.right().rgb, r, cv::COLOR_BGR2GRAY);
    // The converged pair's disparity spans about -40..40 px at the default rig.
    auto bm = cv::StereoBM::create(96, 21);
    bm->setMinDisparity(-48);
    bm->compute(l, r, d16);
    cv::Mat d;
    d16.convertTo(d, CV_32F, 1.0 / 16);
    d.setTo(std::numeric_limits<float>::quiet_NaN(), d16 <= (-48 - 1) * 16);
    const twin::validation::ErrorStats s = twin::validation::ScoreDisparity(bench.Truth(frame), d);
    std::printf("block matcher: RMSE %.3f px, bad-2 %.3f of valid, valid %.1f%%\n", s.rmse,
                s.bad[2].of_valid, 100 * s.valid_fraction);
    constexpr double kMaxBad2 = 0.25, kMinValid = 0.3;  // the lab's own thresholds
    return s.bad[2].of_valid <= kMaxBad2 && s.valid_fraction >= kMinValid ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "consumer_test: %s\n", e.what());
    return 2;
  }
}
