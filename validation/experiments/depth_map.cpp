// Depth map of a whole frame against the exact depth: the linear model's error per pixel with and
// without the compensation map, the sub-pixel refinement and the row alignment.
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "sim/frame_io.hpp"
#include "sim/rig.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"
#include "validation/report/stats.hpp"
#include "validation/score/score.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

DepthMapResult RunDepthMap(const sim::Scene& base, const ExperimentOptions& a, const Log& log) {
  a.Check();
  io::CreateOutputFolder(a.out_dir);
  const Calibrations cal =
      a.calibration ? *a.calibration : Calibrate(base, a.sgbm, a.out_dir, Pinhole::kNone, log);
  sim::Frame gt;
  const Pair p = RenderPair(base, 0, &gt);
  const sim::StereoRig rig(base.rig);
  // Scored as `score depth --frame-of lm` and `score disparity` score the frame's files.
  const FrameTruth truth = FrameTruth::Of(base, rig, gt);
  const cv::Mat rig_z = RigDepthOfLeftPixels(truth.cameras, gt.left().depth_mm);
  const double zc = truth.cameras.convergence_distance_mm;
  pipeline::SgbmOptions plain = a.sgbm;
  plain.refine = false;
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const cv::Mat right_aligned = align.Apply(p.right);
  const cv::Mat d = pipeline::ComputeDisparity(p.left, right_aligned, a.sgbm);
  const cv::Mat d_plain = pipeline::ComputeDisparity(p.left, right_aligned, plain);
  const cv::Mat d_raw = pipeline::ComputeDisparity(p.left, p.right, a.sgbm);
  cv::Mat err;
  auto score = [&](const cv::Mat& disparity, bool compensate, cv::Mat* error_map) {
    return ScoreDepthMap(truth, pipeline::DepthMap(cal.linear, disparity, compensate),
                         DepthFrame::kLm, true, error_map);
  };
  const ErrorStats comp = score(d, true, &err), uncomp = score(d, false, nullptr),
                   unrefined = score(d_plain, true, nullptr),
                   unaligned = score(d_raw, true, nullptr);
  DepthMapResult r;
  r.rmse_mm = comp.rmse;
  r.p95_abs_mm = comp.p95_abs;
  r.valid_fraction = comp.valid_fraction;
  r.offset_mm = comp.offset;
  r.surface_pixels = comp.truth;
  r.rmse_uncompensated_mm = uncomp.rmse;
  r.p95_abs_uncompensated_mm = uncomp.p95_abs;
  r.rmse_without_refinement_mm = unrefined.rmse;
  r.rmse_without_row_alignment_mm = unaligned.rmse;
  r.valid_fraction_without_row_alignment = unaligned.valid_fraction;
  r.disparity_rmse_px = ScoreDisparity(truth, d).rmse;
  r.disparity_rmse_px_without_refinement = ScoreDisparity(truth, d_plain).rmse;
  r.disparity_rmse_px_without_row_alignment = ScoreDisparity(truth, d_raw).rmse;
  r.calibration = cal.report;
  io::WriteFloatTiff(a.out_dir / "depth_error_mm.tiff", err);
  // The frame and the pipeline's estimates, for `score disparity` and `score depth`.
  const fs::path frame_dir = a.out_dir / "frame_0000";
  fs::create_directories(frame_dir);
  sim::WriteFrame(frame_dir, base, rig, gt);
  io::WriteFloatTiff(a.out_dir / "disparity.tiff", d);
  io::WriteFloatTiff(a.out_dir / "depth_lm.tiff", pipeline::DepthMap(cal.linear, d, true));
  // Table and plot: error along the middle row, with and without compensation.
  const cv::Mat zc_map = pipeline::DepthMap(cal.linear, d, true),
                zu_map = pipeline::DepthMap(cal.linear, d, false);
  std::vector<double> xs, ec, eu;
  std::vector<std::vector<std::string>> rows;
  const int y = rig_z.rows / 2;
  for (int x = 0; x < rig_z.cols; x += 4) {
    if (!std::isfinite(gt.disparity_left.at<float>(y, x))) continue;
    const double truth = rig_z.at<double>(y, x) - zc;
    const double c = zc_map.at<float>(y, x) - comp.offset - truth,
                 u = zu_map.at<float>(y, x) - uncomp.offset - truth;
    xs.push_back(x);
    ec.push_back(c);
    eu.push_back(u);
    rows.push_back({fmt::format("{}", x), fmt::format("{}", y), fmt::format("{:.5f}", truth),
                    fmt::format("{:.5f}", c), fmt::format("{:.5f}", u)});
  }
  report::WriteCsv(a.out_dir / "depth_map.csv",
                   {"x_px", "y_px", "true_depth_mm", "error_mm", "error_uncompensated_mm"}, rows);
  using Style = report::Series::Style;
  report::WriteLinePlot(
      a.out_dir / "depth_map.png",
      {"Depth error along the middle row (after the constant offset d_e)",
       "x (px)",
       "depth error (mm)",
       {{"uncompensated", xs, eu, Style::kPoints}, {"compensated", xs, ec, Style::kPoints}}});
  log(fmt::format(
      "depth-map: RMSE {:.4f} mm (uncompensated {:.4f}, without refinement {:.4f}), p95 {:.4f} mm, "
      "valid {:.1f}%",
      comp.rmse, uncomp.rmse, unrefined.rmse, comp.p95_abs, 100 * comp.valid_fraction));
  return r;
}

nlohmann::json ToJson(const DepthMapResult& r) {
  return {{"depth",
           {{"rmse_mm", r.rmse_mm},
            {"p95_abs_mm", r.p95_abs_mm},
            {"valid_fraction", r.valid_fraction},
            {"rmse_uncompensated_mm", r.rmse_uncompensated_mm},
            {"p95_abs_uncompensated_mm", r.p95_abs_uncompensated_mm},
            {"rmse_without_refinement_mm", r.rmse_without_refinement_mm},
            {"rmse_without_row_alignment_mm", r.rmse_without_row_alignment_mm},
            {"valid_fraction_without_row_alignment", r.valid_fraction_without_row_alignment},
            {"offset_mm", r.offset_mm},
            {"surface_pixels", r.surface_pixels}}},
          {"disparity",
           {{"rmse_px", r.disparity_rmse_px},
            {"rmse_px_without_refinement", r.disparity_rmse_px_without_refinement},
            {"rmse_px_without_row_alignment", r.disparity_rmse_px_without_row_alignment}}},
          {"calibration", r.calibration}};
}

}  // namespace twin::validation
