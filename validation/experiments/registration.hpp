// The paper's registration experiment on the twin: every frame of a rendered sequence goes
// through the pipeline (SGBM, linear model, Cloud B from the rendered labels) and the four
// methods (and two variants) register the skull's model to it, scored against exact ground truth.
// Frames: `skull` (the model's), lm and lm' (the linear model's, sheared and desheared), cam_left.
#pragma once

#include <filesystem>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/calibration/lm_to_camera.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "sim/scene.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct RegistrationExperimentOptions {
  // CSV, plots, calibration files, frame 0's Cloud B, each case's Cloud A (cloud_a_<case>.ply,
  // skull frame), its estimates and the exact poses (truth.json, lm'); created.
  std::filesystem::path out_dir;
  pipeline::SgbmOptions sgbm;
  int frames = 0;                      // 0: the scene's; else at most this many
  int template_seed = 0;               // the template case's model: this procedural individual, or
  std::filesystem::path template_dir;  // a folder written by `mscs-twin skull` (wins)
  double cloud_a_spacing_mm = 0.05;
  // The methods and variants to run (empty: all): R, R+Cs, R+Co, R+Cs+Co, "R+Cs+Co sheared",
  // "R+Cs+Co any-class".
  std::vector<std::string> methods;
  // A segmenter model (train-seg): Cloud B from its labels of each left image instead of the
  // rendered ones (the paper's scheme end to end).
  std::filesystem::path segment_model;
  // The ICP target's colour gradients from this many nearest points (ModelOptions; 0: the
  // default, -1: all within the normal radius).
  int icp_gradient_neighbours = 0;
  // The frames from a bag of the scene (`render --bag`) instead of the renderer: its pairs, the
  // labels on /truth/left/labels and the skull's pose on /tf (truth/<object>). The scene still
  // gives the rig (calibration) and the specimen.
  std::filesystem::path bag;
  std::string left_topic = "/stereo/left/image_raw", right_topic = "/stereo/right/image_raw";

  // Throws InputError naming the field.
  void Check() const;
  bool Runs(const std::string& method) const;
};

// Per-frame scores of one method in one case; vectors over the frames that registered.
struct RegistrationTrack {
  std::vector<double> e_t_mm, e_r_deg, ms, bregma_mm, lambda_mm, rim_mm;  // in lm'
  std::vector<double> cam_e_t_mm, cam_e_r_deg, cam_rim_mm;  // end to end, left camera frame
  std::vector<int> frames;                                  // of the successful registrations
  std::vector<std::string> failures;                        // "frame N: reason"
  size_t successes() const { return e_t_mm.size(); }
};

struct RegistrationCaseResult {
  std::string name;                                 // same_skull, template
  std::map<std::string, RegistrationTrack> tracks;  // by method or variant name
  size_t model_points = 0;
};

struct RegistrationExperimentResult {
  std::vector<RegistrationCaseResult> cases;             // same_skull, then template
  int frames = 0, specimen_seed = 0, template_seed = 0;  // -1: not procedural
  std::string specimen, template_source;                 // what each skull is
  pipeline::LmToCamera lm_to_camera, lm_to_camera_sheared;
  double pinhole_rms_px = 0;
  double lm_rigid_fit_rms_mm = 0, lm_desheared_rigid_fit_rms_mm = 0;  // means over the frames
  nlohmann::json calibration;
  // With a segmenter: its mean IoU and per-class IoU against the rendered labels over the frames.
  bool segmented = false;
  double segmentation_miou = 0;
  std::vector<double> segmentation_iou;
  // Throws std::out_of_range for an unknown case or method.
  const RegistrationTrack& Track(const std::string& case_name, const std::string& method) const;
};

// The scene's last object of type skull is the specimen (procedural, from micro-CT or a mesh).
RegistrationExperimentResult RunRegistrationExperiment(const sim::Scene& scene,
                                                       const RegistrationExperimentOptions& o,
                                                       const Log& log);
nlohmann::json ToJson(const RegistrationExperimentResult& r);

// The index of the scene's last object of type skull; throws InputError naming the scene if none.
int SkullIndex(const sim::Scene& scene);

}  // namespace twin::validation
