// The reconstruction benchmark: the pipeline's per-frame work against bare SGBM.

#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "validation/bench/bench.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
using report::Median;
using report::Seconds;

void RunBenchReconstruct(const sim::Scene& base, const BenchOptions& a, const Log& log) {
  a.Check();
  pipeline::SgbmOptions o;  // defaults: 48 disparities from -24
  o.refine = false;         // the paper's pipeline; the refined figure is reported beside it
  const Calibrations cal = Calibrate(base, o, {}, Pinhole::kNone, [](const std::string&) {});
  const Pair p = RenderPair(base, 0);
  const cv::Mat gl = pipeline::ToGray8(p.left, "left"), gr = pipeline::ToGray8(p.right, "right");
  const cv::Ptr<cv::StereoSGBM> bare = pipeline::MakeSgbm(o);  // the same SGBM, bare
  pipeline::SgbmOptions refined = o;
  refined.refine = true;
  cv::Mat fixed;
  size_t points = 0;
  const pipeline::RowAlignment align =
      pipeline::MakeRowAlignment(cal.linear);  // once, as a live system would
  auto ours = [&](const pipeline::SgbmOptions& opt) {
    // Grey first, so that the row alignment resamples one channel, not three.
    const cv::Mat left_gray = pipeline::ToGray8(p.left, "left");
    const cv::Mat d = pipeline::ComputeDisparity(
        left_gray, align.Apply(pipeline::ToGray8(p.right, "right")), opt);
    points = pipeline::ReconstructCloud(cal.linear, d, p.left, true).points_mm.size();
  };
  bare->compute(gl, gr, fixed);  // warm-up
  ours(o);
  std::vector<double> t_bare, t_ours, t_refined;
  for (int i = 0; i < a.repeats; ++i) {
    t_bare.push_back(Seconds([&] { bare->compute(gl, gr, fixed); }));
    t_ours.push_back(Seconds([&] { ours(o); }));
    t_refined.push_back(Seconds([&] { ours(refined); }));
  }
  const double b = Median(t_bare), ou = Median(t_ours), r = Median(t_refined);
  nlohmann::json j;
  j["reconstruct"] = {{"fps", 1 / ou},
                      {"ratio_to_raw_sgbm", ou / b},
                      {"median_ms", ou * 1e3},
                      {"raw_sgbm_fps", 1 / b},
                      {"raw_sgbm_median_ms", b * 1e3},
                      {"fps_refined", 1 / r},
                      {"ratio_to_raw_sgbm_refined", r / b},
                      {"points", points},
                      {"width", p.left.cols},
                      {"height", p.left.rows},
                      {"num_disparities", o.num_disparities},
                      {"block_size", o.block_size},
                      {"mode", o.mode},
                      {"repeats", a.repeats},
                      {"threads", cv::getNumThreads()}};
  io::WriteJsonAtomic(a.json, j);
  log(
      fmt::format("reconstruct: {:.1f} fps ({:.1f} ms), bare SGBM {:.1f} ms, ratio {:.3f}; with "
                  "refinement {:.1f} fps "
                  "(ratio {:.3f})",
                  1 / ou, ou * 1e3, b * 1e3, ou / b, 1 / r, r / b));
}

}  // namespace twin::validation
