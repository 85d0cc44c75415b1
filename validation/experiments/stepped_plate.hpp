// The stepped plate of the step-height and resolution experiments: a speckled plate moved along
// rig z, measured at four windows of the image by both models.
#pragma once

#include <string>
#include <vector>

#include "validation/experiments/experiments.hpp"
#include "validation/experiments/twin_calibration.hpp"

namespace twin::validation {

// Heights measured over a run of steps: per sample (step, capture, position), heights relative to
// the first step's mean at the same position (mm, towards the camera).
struct StepRun {
  std::vector<double> truth;                   // stage height above the first step
  std::vector<double> lm, pm;                  // measured by the linear and the pinhole model
  std::vector<std::vector<std::string>> rows;  // CSV rows
};

inline constexpr int kStepPositions = 4;  // top-left, top-right, bottom-left, centre
// The index of the centre position among them.
inline constexpr int kCentrePosition = 3;

// The plate at zc + start_offset_mm - heights[s] for each step, `captures` noisy renders each.
StepRun RunSteps(const sim::Scene& base, const Calibrations& cal, const pipeline::SgbmOptions& sgbm,
                 const std::vector<double>& heights, double start_offset_mm, int captures,
                 bool with_pinhole, const Log& log);

// R^2, RMSE and MAE of measured against truth, and the fitted line.
HeightFit FitHeights(const std::vector<double>& truth, const std::vector<double>& measured);

// lo, lo + step, ... (n values).
std::vector<double> Range(double lo, double step, int n);

// The header of the CSV that RunSteps' rows fill.
std::vector<std::string> StepCsvHeader();

}  // namespace twin::validation
