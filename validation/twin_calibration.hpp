// Calibration of the pipeline's models on the twin, from rendered targets only (as a user would
// calibrate the real microscope), shared by the experiments.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>

#include "pipeline/stereo/calibration.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/commands.hpp"

namespace twin::validation {

struct Pair {
  cv::Mat left, right;
};
// Renders `frame` of `scene`; the whole frame with ground truth into *gt when given.
Pair RenderPair(const sim::Scene& scene, int frame, sim::Frame* gt = nullptr);

// A scene with `base`'s rig, render options, lights and seed and the given objects (YAML list).
sim::Scene WithObjects(const sim::Scene& base, const std::string& objects_yaml);

struct Calibrations {
  pipeline::LinearModel linear;
  pipeline::PinholeStereo pinhole;
  nlohmann::json report;
};
// Writes calib_linear.yaml (and calib_pinhole.yaml) into out_dir.
Calibrations Calibrate(const sim::Scene& base, const pipeline::SgbmOptions& sgbm,
                       const std::filesystem::path& out_dir, bool with_pinhole, const Log& log);

}  // namespace twin::validation
