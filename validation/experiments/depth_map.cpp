// Depth map of a whole frame against the exact depth: the linear model's error per pixel with and
// without the compensation map, the sub-pixel refinement and the row alignment.
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "sim/rig.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
namespace {

using report::Percentile;

struct DepthScore {
  double rmse = 0, p95 = 0, valid_fraction = 0, offset = 0;
  size_t surface = 0, valid = 0;
};

// Per-pixel error of the lm depth against the ground-truth depth along rig z, over every pixel
// the right camera also sees; the constant d_e (unknown to the pipeline) is the median offset.
DepthScore ScoreDepth(const cv::Mat& z_lm, const cv::Mat& gt_rig_z, const cv::Mat& gt_disparity,
                      double zc, cv::Mat* error_map) {
  std::vector<double> diff;
  DepthScore s;
  for (int y = 0; y < z_lm.rows; ++y) {
    for (int x = 0; x < z_lm.cols; ++x) {
      if (!std::isfinite(gt_disparity.at<float>(y, x))) continue;
      ++s.surface;
      const float z = z_lm.at<float>(y, x);
      if (std::isfinite(z)) diff.push_back(z - (gt_rig_z.at<double>(y, x) - zc));
    }
  }
  s.valid = diff.size();
  s.valid_fraction = s.surface ? static_cast<double>(s.valid) / s.surface : 0;
  s.offset = Percentile(diff, 0.5);
  std::vector<double> abs_err;
  double sum2 = 0;
  for (double d : diff) {
    sum2 += (d - s.offset) * (d - s.offset);
    abs_err.push_back(std::abs(d - s.offset));
  }
  s.rmse = diff.empty() ? std::numeric_limits<double>::quiet_NaN() : std::sqrt(sum2 / diff.size());
  s.p95 = Percentile(abs_err, 0.95);
  if (error_map != nullptr) {
    *error_map = cv::Mat(z_lm.size(), CV_32F, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
    for (int y = 0; y < z_lm.rows; ++y) {
      for (int x = 0; x < z_lm.cols; ++x) {
        const float z = z_lm.at<float>(y, x);
        if (std::isfinite(z) && std::isfinite(gt_disparity.at<float>(y, x))) {
          error_map->at<float>(y, x) =
              static_cast<float>(z - (gt_rig_z.at<double>(y, x) - zc) - s.offset);
        }
      }
    }
  }
  return s;
}

// RMS of (estimate - truth) over pixels valid in both.
double DisparityRms(const cv::Mat& est, const cv::Mat& truth) {
  double s2 = 0;
  size_t n = 0;
  for (int y = 0; y < est.rows; ++y) {
    for (int x = 0; x < est.cols; ++x) {
      const float e = est.at<float>(y, x), t = truth.at<float>(y, x);
      if (std::isfinite(e) && std::isfinite(t)) {
        s2 += (e - t) * (e - t);
        ++n;
      }
    }
  }
  return n ? std::sqrt(s2 / n) : std::numeric_limits<double>::quiet_NaN();
}

}  // namespace

DepthMapResult RunDepthMap(const sim::Scene& base, const ExperimentOptions& a, const Log& log) {
  a.Check();
  io::CreateOutputFolder(a.out_dir);
  const Calibrations cal = Calibrate(base, a.sgbm, a.out_dir, false, log);
  sim::Frame gt;
  const Pair p = RenderPair(base, 0, &gt);
  const sim::StereoRig rig(base.rig);
  // Ground truth along rig z for each left pixel.
  const cv::Mat rig_z = RigDepthOfLeftPixels(rig, gt.left().depth_mm);
  const double zc = rig.convergence_distance_mm();
  pipeline::SgbmOptions plain = a.sgbm;
  plain.refine = false;
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const cv::Mat right_aligned = align.Apply(p.right);
  const cv::Mat d = pipeline::ComputeDisparity(p.left, right_aligned, a.sgbm);
  const cv::Mat d_plain = pipeline::ComputeDisparity(p.left, right_aligned, plain);
  const cv::Mat d_raw = pipeline::ComputeDisparity(p.left, p.right, a.sgbm);
  cv::Mat err;
  const DepthScore comp =
      ScoreDepth(pipeline::DepthMap(cal.linear, d, true), rig_z, gt.disparity_left, zc, &err);
  const DepthScore uncomp =
      ScoreDepth(pipeline::DepthMap(cal.linear, d, false), rig_z, gt.disparity_left, zc, nullptr);
  const DepthScore unrefined = ScoreDepth(pipeline::DepthMap(cal.linear, d_plain, true), rig_z,
                                          gt.disparity_left, zc, nullptr);
  const DepthScore unaligned = ScoreDepth(pipeline::DepthMap(cal.linear, d_raw, true), rig_z,
                                          gt.disparity_left, zc, nullptr);
  DepthMapResult r;
  r.rmse_mm = comp.rmse;
  r.p95_abs_mm = comp.p95;
  r.valid_fraction = comp.valid_fraction;
  r.offset_mm = comp.offset;
  r.surface_pixels = comp.surface;
  r.rmse_uncompensated_mm = uncomp.rmse;
  r.p95_abs_uncompensated_mm = uncomp.p95;
  r.rmse_without_refinement_mm = unrefined.rmse;
  r.rmse_without_row_alignment_mm = unaligned.rmse;
  r.valid_fraction_without_row_alignment = unaligned.valid_fraction;
  r.disparity_rmse_px = DisparityRms(d, gt.disparity_left);
  r.disparity_rmse_px_without_refinement = DisparityRms(d_plain, gt.disparity_left);
  r.disparity_rmse_px_without_row_alignment = DisparityRms(d_raw, gt.disparity_left);
  r.calibration = cal.report;
  io::WriteFloatTiff(a.out_dir / "depth_error_mm.tiff", err);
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
      comp.rmse, uncomp.rmse, unrefined.rmse, comp.p95, 100 * comp.valid_fraction));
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
