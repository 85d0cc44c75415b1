// The `score` commands' arguments and runners (the CI runner calls them in-process too). Each
// prints one summary line, writes its figures to `json` when given and returns them.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "sim/specimen.hpp"
#include "validation/log.hpp"
#include "validation/score/score.hpp"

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

// What `score registration` scores a skull model's poses against: the model's lambda and rim
// (the default craniotomy plan of `mscs-twin skull`) and the rendered specimen's, from their
// `mscs-twin skull` folders (specimen_dir empty: the model is the specimen). Throws InputError
// naming a folder that is not one.
class SkullPoseScorer {
 public:
  SkullPoseScorer(const std::filesystem::path& model_dir,
                  const std::filesystem::path& specimen_dir);
  // An estimate cam_left_from_model against the exact cam_left_from_skull of the frame.
  PoseScore InCamLeft(const Eigen::Isometry3d& estimate,
                      const Eigen::Isometry3d& cam_left_from_skull) const;
  const sim::SkullSpecimen& model() const { return model_; }
  const sim::SkullSpecimen& specimen() const { return specimen_; }
  const ModelPoints& model_points() const { return model_points_; }
  const Eigen::Vector3d& lambda_truth() const { return lambda_truth_; }  // skull frame, mm
  const std::vector<Eigen::Vector3d>& rim_truth() const { return rim_truth_; }

 private:
  sim::SkullSpecimen model_, specimen_;
  ModelPoints model_points_;
  Eigen::Vector3d lambda_truth_;
  std::vector<Eigen::Vector3d> rim_truth_;
};
// A frame's figures as `score registration` lists them per frame.
nlohmann::json PoseScoreJson(const PoseScore& s);

}  // namespace twin::validation
