// The commands' work on inputs in memory, shared by the command line and the Python package
// (validation/python): the same options, checks and result JSON, so both give the same figures.
// Frames and units as the commands (register: mm, target_from_source; locate: input pixels).
#pragma once

#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::validation {

// `register`'s flags as on its command line ("--method", "R", "--ransac-iterations", "2000",
// "--constrain", ...) to the options it runs with (the preset, then the flags given, then the
// orientation constraint's nominal rotation). Throws InputError: one line naming the flag.
pipeline::RegistrationOptions RegistrationOptionsFromFlags(const std::vector<std::string>& flags);
// The result as `register` prints it (what success was checked against, the settings used).
nlohmann::json RegistrationResultJson(const pipeline::RegistrationResult& r,
                                      const pipeline::RegistrationOptions& o);

// `reconstruct` on a pair in memory (8-bit, BGR or grey, the calibration's size).
struct Reconstruction {
  std::string kind;             // "linear" or "pinhole": the calibration's model
  io::ColoredCloud cloud;       // every valid pixel: lm frame (linear) or rectified left camera
  cv::Mat disparity;            // CV_32F px, NaN invalid (the raw pair's, or the rectified one's)
  cv::Mat depth_lm;             // linear model only: CV_32F z_lm per pixel (mm), NaN invalid
  cv::Mat rectified_from_left;  // pinhole only: R1 (3x3), the cloud's rotation from cam_left
  cv::Mat labels;               // the class ids Cloud B was cut from (given or segmented)
  io::ColoredCloud cloud_b;     // with labels: the feature points, desheared lm frame
};
struct ReconstructInputs {
  // For the messages.
  std::string left_name = "left", right_name = "right", labels_name = "labels";
  bool compensate = true;
  // Optional: the class ids of the left view that cut Cloud B (CV_8U, the image's size), asked
  // for once the calibration and the images have passed their checks (a label file read, or a
  // segmenter run, only then); refused unless 8-bit single-channel of the left image's size.
  // Linear model only.
  std::function<cv::Mat(const cv::Mat& left)> labels;
};
Reconstruction Reconstruct(const cv::Mat& left, const cv::Mat& right,
                           const std::filesystem::path& calib, const pipeline::SgbmOptions& sgbm,
                           const ReconstructInputs& in);

}  // namespace twin::validation
