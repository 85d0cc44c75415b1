// The paper's measuring experiments run on the twin and scored against exact ground truth.
#pragma once

#include <filesystem>
#include <string>

#include "pipeline/stereo/disparity.hpp"
#include "validation/commands.hpp"

namespace twin::validation {

struct ExperimentArgs {
  SceneArgs scene;  // its rig, lights, noise and seed; the default scene when none is given
  std::filesystem::path out_dir, json;
  pipeline::SgbmOptions sgbm;
  int captures = 10;  // noisy captures per step
};

// name: step-height, resolution, depth-map. Writes the JSON figures, a PNG plot and a CSV table.
void RunExperiment(const std::string& name, const ExperimentArgs& args, const Log& log);

struct BenchReconstructArgs {
  SceneArgs scene;
  std::filesystem::path json;
  int repeats = 21;
};
// SGBM + linear model + compensation to a coloured cloud vs a bare cv::StereoSGBM::compute on
// the same rendered pair, in one process.
void RunBenchReconstruct(const BenchReconstructArgs& args, const Log& log);

}  // namespace twin::validation
