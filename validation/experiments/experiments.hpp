// The paper's measuring experiments on the twin, scored against exact ground truth (DESIGN.md
// rule 2). Each takes a loaded scene (its rig, lights, noise and seed), renders its own targets,
// calibrates from the images alone, measures, writes its plots, tables and calibration files into
// options.out_dir, and returns a typed result that the CLI serialises with ToJson and the tests
// assert on.
#pragma once

#include <cstddef>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>

#include "pipeline/stereo/disparity.hpp"
#include "sim/scene.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct Calibrations;  // twin_calibration.hpp

struct ExperimentOptions {
  std::filesystem::path out_dir;  // plots, tables, calibration files (created)
  pipeline::SgbmOptions sgbm;
  int captures = 10;  // noisy captures per step (step-height, resolution), >= 2
  // Given: used instead of calibrating anew (a sweep cell calibrates once for its experiments);
  // it must come from Calibrate on the same scene and SGBM options to give the same figures.
  std::shared_ptr<const Calibrations> calibration;

  // Throws InputError naming the field.
  void Check() const;
};

// An experiment's --out folder. One that holds another run's results (result.json) is refused
// unless `overwrite` (InputError); with it, ClearExperimentFolder removes what the folder holds
// once the scene and options are accepted, or a shorter run would leave a longer one's frames
// and estimates beside its own.
void CheckExperimentFolder(const std::filesystem::path& out_dir, bool overwrite);
void ClearExperimentFolder(const std::filesystem::path& out_dir);
// The figures, written atomically to `json` and beside the plots (out_dir/result.json, which
// `mscs-twin report` reads).
void WriteExperimentResult(const nlohmann::json& result, const std::filesystem::path& json,
                           const std::filesystem::path& out_dir);

// Measured heights against the stage's: R^2 of the line fit of measured on true, RMSE and MAE of
// measured - true (mm), and the fitted line.
struct HeightFit {
  double r2 = 0, rmse_mm = 0, mae_mm = 0, slope = 0, intercept_mm = 0;
};

// 21 steps of 0.5 mm at four image positions, both models.
struct StepHeightResult {
  HeightFit linear, pinhole;
  int steps = 0, captures_per_step = 0;
  nlohmann::json calibration;  // the calibration reports
};
StepHeightResult RunStepHeight(const sim::Scene& base, const ExperimentOptions& o, const Log& log);
nlohmann::json ToJson(const StepHeightResult& r);

// 21 steps of 0.05 mm, linear model: adjacent steps are told apart when their means differ by more
// than twice the standard error of the difference, in the right direction, at a position.
struct ResolutionResult {
  HeightFit fit;
  double step_mm = 0.05;
  int adjacent_pairs = 0, adjacent_distinguished = 0;
  bool distinguishable() const {
    return adjacent_pairs > 0 && adjacent_distinguished == adjacent_pairs;
  }
  nlohmann::json calibration;
};
ResolutionResult RunResolution(const sim::Scene& base, const ExperimentOptions& o, const Log& log);
nlohmann::json ToJson(const ResolutionResult& r);

// Frame 0 of the scene: the per-pixel depth error of the linear model (after one constant
// offset, d_e, which the pipeline does not know) over every pixel both cameras see, with and
// without compensation, refinement and row alignment; and the disparity against the exact one.
struct DepthMapResult {
  double rmse_mm = 0, p95_abs_mm = 0, valid_fraction = 0, offset_mm = 0;
  size_t surface_pixels = 0;
  double rmse_uncompensated_mm = 0, p95_abs_uncompensated_mm = 0;
  double rmse_without_refinement_mm = 0;
  double rmse_without_row_alignment_mm = 0, valid_fraction_without_row_alignment = 0;
  double disparity_rmse_px = 0, disparity_rmse_px_without_refinement = 0,
         disparity_rmse_px_without_row_alignment = 0;
  nlohmann::json calibration;
};
DepthMapResult RunDepthMap(const sim::Scene& base, const ExperimentOptions& o, const Log& log);
nlohmann::json ToJson(const DepthMapResult& r);

}  // namespace twin::validation
