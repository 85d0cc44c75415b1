// The `score` commands' arguments and runners (the CI runner calls them in-process too). Each
// prints one summary line, writes its figures to `json` when given and returns them.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "validation/log.hpp"

namespace twin::validation {

struct ScoreImageArgs {
  std::filesystem::path frame, estimate, json;
  std::string sign = "left-minus-right";  // disparity
  std::string frame_of = "cam_left";      // depth: cam_left or lm
  std::string offset;                     // depth: none or median ("": median for lm)
  double scale = 0;                       // integer images: value = pixel / scale
};
nlohmann::json RunScoreDisparity(const ScoreImageArgs& a, const Log& print);
nlohmann::json RunScoreDepth(const ScoreImageArgs& a, const Log& print);
nlohmann::json RunScoreSegmentation(const ScoreImageArgs& a, const Log& print);

struct ScoreRegistrationArgs {
  std::filesystem::path sequence, estimates, model_dir, specimen_dir, calib, json;
  std::string object = "skull";
  std::string frame_of = "cam_left";  // cam_left, lm or lm_desheared
  double cloud_a_spacing_mm = 0.05;   // the specimen's Cloud A for the lm truth, as the experiment
};
nlohmann::json RunScoreRegistration(const ScoreRegistrationArgs& a, const Log& print);

}  // namespace twin::validation
