// Registration: the `register` command (any coloured clouds, no twin), the paper's registration
// experiment over a rendered sequence scored against exact ground truth, and its benchmark.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "pipeline/registration/register.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "validation/commands.hpp"

namespace twin::validation {

struct RegisterArgs {
  std::filesystem::path cloud, model, json;  // cloud: target (B); model: source (A)
  pipeline::RegistrationOptions options;
  std::vector<double> nominal_rotation_deg = {180, 0, 0};  // extrinsic x, y, z
};
// Prints the result as JSON on stdout and writes it to `json` when given. A failed registration
// is a result (success false, reason), exit code 0.
void RunRegister(const RegisterArgs& args, const Log& print);

struct RegistrationExperimentArgs {
  SceneArgs scene;
  std::filesystem::path out_dir, json;
  pipeline::SgbmOptions sgbm;
  int frames = 0;         // 0: the scene's
  int template_seed = 0;  // the model of the template case
  double cloud_a_spacing_mm = 0.05;
};
void RunRegistrationExperiment(const RegistrationExperimentArgs& args, const Log& log);

struct BenchRegisterArgs {
  SceneArgs scene;  // default: scenes/skull_sequence.yaml's content is not assumed; see .cpp
  std::filesystem::path json;
  int repeats = 15;
};
void RunBenchRegister(const BenchRegisterArgs& args, const Log& log);

// The options of the paper's four method combinations: R (RANSAC + point-to-plane ICP), R+Cs
// (with the orientation constraint), R+Co (with label colours: same-class correspondences and
// colored ICP), R+Cs+Co (both).
pipeline::RegistrationOptions MethodOptions(const std::string& name);

}  // namespace twin::validation
