// Calibration of the pipeline's models on the twin, from rendered targets only (as a user would
// calibrate the real microscope): the targets are rendered with the scene's rig, and the images
// go through pipeline::CalibrateLinear and pipeline::CalibratePinhole, as `calibrate` runs them.
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>

#include "pipeline/calibration/linear_calibration.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "sim/renderer.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct Pair {
  cv::Mat left, right;
};
// Renders `frame` of `scene`; the whole frame with ground truth into *gt when given.
Pair RenderPair(const sim::Scene& scene, int frame, sim::Frame* gt = nullptr);

// A scene with `base`'s rig, render options, lights and seed and the given objects (YAML list).
sim::Scene WithObjects(const sim::Scene& base, const std::string& objects_yaml);

// The field of view of the paper's rig at its working distance (mm, 960 px at m = 0.175).
inline constexpr double kPaperFieldOfViewMm = 73.85;

// The size of a calibration target relative to the paper's rig, as a user picks one that fits
// the field: a power of two, 1 for the paper's rig; above 1 for wider fields (2 from twice the
// paper's), below 1 only where the field is narrower than `fill` of the paper's (the fraction
// at which the paper-sized target stops fitting). Boards, their offsets and the plates' speckle
// scale with it.
inline constexpr double kWideFill = 0.85;  // the tilted pinhole boards, 60 x 32 mm
double TargetScale(const sim::StereoRig& rig, double fill);

// The field of view at the working distance over the paper's.
double FieldRatio(const sim::StereoRig& rig);
// How much the plates grow to fill a field wider than 120 mm (1 below).
double PlateSize(const sim::StereoRig& rig);

// A 120 x 80 mm speckled plate (0.2 mm speckle) facing the rig at rig z = z_mm (a YAML list
// entry); `scale` (TargetScale) scales the speckle, `size` (PlateSize) the plate.
std::string PlateYaml(double z_mm, double scale = 1, double size = 1);

// Frame indices key the noise: calibration captures never share noise with measurements.
inline constexpr int kCalibrationFrameBase = 100000;

struct Calibrations {
  pipeline::LinearModel linear;
  pipeline::PinholeStereo pinhole;
  nlohmann::json report;  // {"linear": CalibrationReport, "pinhole": {...}}
};
// Writes calib_linear.yaml (and calib_pinhole.yaml) into out_dir (an existing folder; empty:
// nothing is written).
// Which pinhole calibration Calibrate makes beside the linear one: none, from the tilted boards
// alone (relative geometry: step heights, depth maps), or with its absolute scale from the
// speckled plate on 30 mm of stage travel (the camera frame a robot acts in; 11 more pairs and
// about 20 s more).
enum class Pinhole { kNone, kBoards, kBoardsAndStage };
Calibrations Calibrate(const sim::Scene& base, const pipeline::SgbmOptions& sgbm,
                       const std::filesystem::path& out_dir, Pinhole pinhole, const Log& log);

}  // namespace twin::validation
