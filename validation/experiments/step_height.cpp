// The paper's step-height experiment: 21 steps of 0.5 mm, both models, four image positions.
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/stepped_plate.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {
namespace {

nlohmann::json FitJson(const HeightFit& f) {
  return {{"r2", f.r2}, {"rmse_mm", f.rmse_mm}, {"mae_mm", f.mae_mm}, {"slope", f.slope}};
}

}  // namespace

StepHeightResult RunStepHeight(const sim::Scene& base, const ExperimentOptions& o, const Log& log) {
  o.Check();
  io::CreateOutputFolder(o.out_dir);
  const Calibrations cal =
      o.calibration ? *o.calibration : Calibrate(base, o.sgbm, o.out_dir, Pinhole::kBoards, log);
  const std::vector<double> heights = Range(0, 0.5, 21);
  const StepRun run = RunSteps(base, cal, o.sgbm, heights, 5.0, o.captures, true, log);
  StepHeightResult r;
  r.linear = FitHeights(run.truth, run.lm);
  r.pinhole = FitHeights(run.truth, run.pm);
  r.steps = static_cast<int>(heights.size());
  r.captures_per_step = o.captures;
  r.calibration = cal.report;
  report::WriteCsv(o.out_dir / "step_height.csv", StepCsvHeader(), run.rows);
  using Style = report::Series::Style;
  const double top = heights.back();
  report::WriteLinePlot(
      o.out_dir / "step_height.png",
      {"Step height: measured against stage height",
       "stage height (mm)",
       "measured height (mm)",
       {{"L.M. measurements", run.truth, run.lm, Style::kPoints},
        {"P.M. measurements", run.truth, run.pm, Style::kPoints},
        {fmt::format("L.M. fit (R2 {:.4f}, RMSE {:.3f} mm)", r.linear.r2, r.linear.rmse_mm),
         {0, top},
         {r.linear.intercept_mm, r.linear.intercept_mm + top * r.linear.slope},
         Style::kLines},
        {fmt::format("P.M. fit (R2 {:.4f}, RMSE {:.3f} mm)", r.pinhole.r2, r.pinhole.rmse_mm),
         {0, top},
         {r.pinhole.intercept_mm, r.pinhole.intercept_mm + top * r.pinhole.slope},
         Style::kLines}}});
  log(fmt::format(
      "step-height: L.M. R2 {:.5f} RMSE {:.4f} MAE {:.4f} mm; P.M. R2 {:.5f} RMSE {:.4f} MAE "
      "{:.4f} mm",
      r.linear.r2, r.linear.rmse_mm, r.linear.mae_mm, r.pinhole.r2, r.pinhole.rmse_mm,
      r.pinhole.mae_mm));
  return r;
}

nlohmann::json ToJson(const StepHeightResult& r) {
  return {{"linear", FitJson(r.linear)},
          {"pinhole", FitJson(r.pinhole)},
          {"calibration", r.calibration},
          {"steps", r.steps},
          {"captures_per_step", r.captures_per_step}};
}

}  // namespace twin::validation
