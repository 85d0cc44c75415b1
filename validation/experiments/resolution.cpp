// The paper's depth-resolution experiment: 21 steps of 0.05 mm, linear model.
#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/stepped_plate.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {

ResolutionResult RunResolution(const sim::Scene& base, const ExperimentOptions& o, const Log& log) {
  o.Check();
  io::CreateOutputFolder(o.out_dir);
  const Calibrations cal =
      o.calibration ? *o.calibration : Calibrate(base, o.sgbm, o.out_dir, Pinhole::kNone, log);
  const std::vector<double> heights = Range(0, 0.05, 21);
  const StepRun run = RunSteps(base, cal, o.sgbm, heights, 0.5, o.captures, false, log);
  ResolutionResult r;
  r.fit = FitHeights(run.truth, run.lm);
  r.calibration = cal.report;
  // Adjacent steps are told apart when their means differ by more than twice the standard
  // error of the difference, in the right direction, at every position.
  const size_t np = kStepPositions;
  std::vector<double> step_mean(heights.size());
  for (size_t k = 0; k < np; ++k) {
    std::vector<double> mean(heights.size(), 0), var(heights.size(), 0);
    for (size_t i = 0; i < run.truth.size(); ++i) {
      const size_t step = i / (o.captures * np);
      if (i % np == k) mean[step] += run.lm[i] / o.captures;
    }
    for (size_t i = 0; i < run.truth.size(); ++i) {
      const size_t step = i / (o.captures * np);
      if (i % np == k)
        var[step] +=
            (run.lm[i] - mean[step]) * (run.lm[i] - mean[step]) / std::max(1, o.captures - 1);
    }
    for (size_t st = 0; st + 1 < heights.size(); ++st) {
      const double se = std::sqrt((var[st] + var[st + 1]) / o.captures);
      ++r.adjacent_pairs;
      r.adjacent_distinguished += (mean[st + 1] - mean[st]) > 2 * se;
    }
    if (k == kCentrePosition) step_mean = mean;
  }
  report::WriteCsv(o.out_dir / "resolution.csv", StepCsvHeader(), run.rows);
  using Style = report::Series::Style;
  const double top = heights.back();
  report::WriteLinePlot(o.out_dir / "resolution.png",
                        {"Depth resolution: 0.05 mm steps",
                         "stage height (mm)",
                         "measured height (mm)",
                         {{"L.M. measurements (4 positions)", run.truth, run.lm, Style::kPoints},
                          {"centre, mean of captures", heights, step_mean, Style::kLinesPoints},
                          {fmt::format("fit (R2 {:.4f}, RMSE {:.4f} mm)", r.fit.r2, r.fit.rmse_mm),
                           {0, top},
                           {r.fit.intercept_mm, r.fit.intercept_mm + top * r.fit.slope},
                           Style::kLines}}});
  log(fmt::format("resolution: R2 {:.5f} RMSE {:.4f} mm; adjacent 0.05 mm steps told apart {}/{}",
                  r.fit.r2, r.fit.rmse_mm, r.adjacent_distinguished, r.adjacent_pairs));
  return r;
}

nlohmann::json ToJson(const ResolutionResult& r) {
  return {{"resolution",
           {{"r2", r.fit.r2},
            {"rmse_mm", r.fit.rmse_mm},
            {"mae_mm", r.fit.mae_mm},
            {"step_mm", r.step_mm},
            {"adjacent_pairs", r.adjacent_pairs},
            {"adjacent_distinguished", r.adjacent_distinguished},
            {"distinguishable", r.distinguishable()}}},
          {"calibration", r.calibration}};
}

}  // namespace twin::validation
