// `register`'s work: two PLY point clouds (mm, no twin involved) registered, the result printed as
// JSON and written to a file; target_from_source maps the model's (source) coordinates into the
// cloud's (target) frame. The command line (validation/cli/register_command.cpp) parses into
// these and calls them; the Python package (validation/python) shares the options' checks and the
// result JSON, so both give the same figures.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <vector>

#include "pipeline/registration/register.hpp"
#include "validation/log.hpp"

namespace twin::validation {

// The constraint's nominal rotation from the angles of --nominal-rotation-deg, then the checks.
void FinishRegistrationOptions(pipeline::RegistrationOptions* o,
                               const std::vector<double>& nominal_deg);

// The result as `register` prints it (what success was checked against, the settings used).
nlohmann::json RegistrationResultJson(const pipeline::RegistrationResult& r,
                                      const pipeline::RegistrationOptions& o);

struct RegisterArgs {
  std::filesystem::path cloud, model, json;  // cloud: target (B); model: source (A)
  pipeline::RegistrationOptions options;
  std::vector<double> nominal_rotation_deg = {180, 0, 0};  // extrinsic x, y, z
  int threads = 0;                                         // OpenCV's and TBB's; 0: all cores
};
// Prints the result as JSON and writes it to `json` when given. A failed registration is a
// result (success false, reason), exit code 0; an ambiguous one (two poses, both verified) is
// also one line on stderr and exit code 3.
void RunRegister(const RegisterArgs& a, const Log& print, const Log& log);

}  // namespace twin::validation
