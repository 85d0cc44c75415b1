// The disparity benchmark on a real rectified pair with ground truth (assets/stereo_aloe): the
// pipeline's ComputeDisparity against bare cv::StereoSGBM of the same options, same run.
#include <opencv2/imgcodecs.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "validation/bench/bench.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

cv::Mat Read(const fs::path& p, int flags, const char* what) {
  if (!fs::is_regular_file(p))
    throw InputError(fmt::format("{} '{}' does not exist", what, p.string()));
  try {
    return io::ReadImage(p, flags);
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", what, e.what()));
  }
}

struct PairScore {
  double bad2 = 0;        // share of known pixels wrong by more than 2 px or invalid
  double invalid = 0;     // share of known pixels without a disparity
  double median_abs = 0;  // px, over known pixels with a disparity
};

PairScore Score(const cv::Mat& d, const cv::Mat& truth, double scale) {
  size_t known = 0, bad = 0, invalid = 0;
  std::vector<double> err;
  for (int y = 0; y < d.rows; ++y) {
    for (int x = 0; x < d.cols; ++x) {
      const double t = truth.at<uint8_t>(y, x) / scale;
      if (truth.at<uint8_t>(y, x) == 0) continue;  // unknown
      ++known;
      const float v = d.at<float>(y, x);
      if (!std::isfinite(v)) {
        ++invalid;
        ++bad;
        continue;
      }
      const double e = std::abs(v - t);
      err.push_back(e);
      bad += e > 2;
    }
  }
  if (known == 0) throw InputError("the ground truth has no known pixel (all 0)");
  return {static_cast<double>(bad) / known, static_cast<double>(invalid) / known,
          err.empty() ? NAN : report::Median(err)};
}

}  // namespace

void StereoPairOptions::Check() const {
  if (repeats < 1) throw InputError(fmt::format("--repeats must be >= 1, got {}", repeats));
  if (!(truth_scale > 0)) throw InputError("--truth-scale must be > 0");
  sgbm.Check();
}

void RunBenchStereoPair(const StereoPairOptions& o, const Log& log) {
  o.Check();
  const cv::Mat left = Read(o.left, cv::IMREAD_COLOR, "left image");
  const cv::Mat right = Read(o.right, cv::IMREAD_COLOR, "right image");
  const cv::Mat truth = Read(o.truth, cv::IMREAD_UNCHANGED, "ground truth");
  if (truth.type() != CV_8UC1)
    throw InputError(fmt::format("ground truth '{}' must be 8-bit grey", o.truth.string()));
  if (left.size() != right.size() || left.size() != truth.size())
    throw InputError(fmt::format("'{}', '{}' and '{}' differ in size", o.left.string(),
                                 o.right.string(), o.truth.string()));
  const cv::Mat gl = pipeline::ToGray8(left, "left"), gr = pipeline::ToGray8(right, "right");
  const cv::Ptr<cv::StereoSGBM> bare = pipeline::MakeSgbm(o.sgbm);
  cv::Mat fixed, ours;
  auto run_bare = [&] { bare->compute(gl, gr, fixed); };
  auto run_ours = [&] { ours = pipeline::ComputeDisparity(left, right, o.sgbm); };
  run_bare();  // warm-up
  run_ours();
  std::vector<double> tb, to;
  for (int i = 0; i < o.repeats; ++i) {
    tb.push_back(report::Seconds(run_bare));
    to.push_back(report::Seconds(run_ours));
  }
  cv::Mat bare_d(fixed.size(), CV_32F);
  for (int y = 0; y < fixed.rows; ++y)
    for (int x = 0; x < fixed.cols; ++x) {
      const short v = fixed.at<short>(y, x);
      bare_d.at<float>(y, x) = v < o.sgbm.min_disparity * 16 ? NAN : v / 16.0f;
    }
  const PairScore b = Score(bare_d, truth, o.truth_scale), u = Score(ours, truth, o.truth_scale);
  const double time_b = report::Median(tb), time_o = report::Median(to);
  const nlohmann::json j = {{"stereo_pair",
                             {{"bad2", u.bad2},
                              {"invalid", u.invalid},
                              {"median_abs_px", u.median_abs},
                              {"ms", time_o * 1e3},
                              {"bare_bad2", b.bad2},
                              {"bare_invalid", b.invalid},
                              {"bare_median_abs_px", b.median_abs},
                              {"bare_ms", time_b * 1e3},
                              {"bad2_ratio_to_bare", u.bad2 / b.bad2},
                              {"time_ratio_to_bare", time_o / time_b},
                              {"width", left.cols},
                              {"height", left.rows},
                              {"min_disparity", o.sgbm.min_disparity},
                              {"num_disparities", o.sgbm.num_disparities},
                              {"block_size", o.sgbm.block_size},
                              {"mode", o.sgbm.mode},
                              {"refine", o.sgbm.refine},
                              {"fill", o.sgbm.fill_invalid},
                              {"full_width", o.sgbm.full_width},
                              {"repeats", o.repeats}}}};
  io::WriteJsonAtomic(o.json, j);
  log(fmt::format(
      "stereo pair: ours {:.1f}% wrong by > 2 px or invalid ({:.1f}% invalid), median {:.3f} px, "
      "{:.0f} ms; bare SGBM {:.1f}% ({:.1f}% invalid), median {:.3f} px, {:.0f} ms; ratios {:.3f} "
      "(bad) and {:.2f} (time)",
      100 * u.bad2, 100 * u.invalid, u.median_abs, time_o * 1e3, 100 * b.bad2, 100 * b.invalid,
      b.median_abs, time_b * 1e3, u.bad2 / b.bad2, time_o / time_b));
}

}  // namespace twin::validation
