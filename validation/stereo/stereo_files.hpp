// The stereo commands' work on files and in memory, as on a real microscope (no twin involved):
// `disparity` (a pair's images to a float32 TIFF, px), `reconstruct` (a pair's images, or a bag's
// pairs, with a calibration to cloud.ply in mm: the linear model's lm frame or the rectified left
// camera's), `calibrate linear|pinhole` (board and step images to a calibration file). The
// command line (validation/cli/pipeline_commands.cpp) parses into these and calls them; the
// Python package (validation/python) calls Reconstruct.
#pragma once

#include <filesystem>
#include <functional>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct DisparityArgs {
  std::filesystem::path left, right, out;
  pipeline::SgbmOptions sgbm;
  int threads = 0;  // OpenCV's and TBB's; 0: all cores
};
void RunDisparity(const DisparityArgs& a, const Log& log);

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

struct ReconstructArgs {
  std::filesystem::path left, right, calib, out_dir;
  pipeline::SgbmOptions sgbm;
  bool compensate = true;
  // Optional class-label image of the left view: also writes cloud_b.ply, the feature pixels in
  // their label colours, in the desheared lm frame (x from the mean of the two columns).
  std::filesystem::path labels;
  // Or a segmenter model (train-seg) whose labels of the left image make Cloud B.
  std::filesystem::path segment_model;
  int threads = 0;  // OpenCV's and TBB's; 0: all cores
  // Or the pairs of a bag (.mcap or .bag) instead of --left and --right: the images of two
  // topics paired by stamp within stamp_tolerance_ms, each pair's outputs in
  // out_dir/frame_NNNN/. Without --calib, the pinhole calibration of the topics' camera_info,
  // written to out_dir/calib_from_camera_info.yaml.
  std::filesystem::path bag;
  std::string left_topic = "/stereo/left/image_raw", right_topic = "/stereo/right/image_raw";
  double stamp_tolerance_ms = 1;
};
// Linear model: SGBM on the raw pair, then the linear model with compensation. Pinhole model:
// rectify, SGBM, reprojectImageTo3D (frame: rectified left camera). Writes cloud.ply and
// disparity.tiff (float32 px, NaN invalid) into out_dir.
void RunReconstruct(const ReconstructArgs& a, const Log& log);

struct CalibrateLinearArgs {
  std::vector<std::filesystem::path> board_left;  // checkerboard images of the left camera
  std::string board;                              // COLSxROWS inner corners
  double square_mm = 0;
  std::vector<std::filesystem::path> step_left, step_right;
  std::vector<double> heights_mm;  // stage height of each step pair, towards the camera
  std::filesystem::path flat_left, flat_right;  // a flat board for the compensation map
  int compensation_degree = 4;
  int parallax_degree = 3;  // vertical parallax map, fitted on the flat board
  double d_e_mm = 0;
  pipeline::SgbmOptions sgbm;
  std::filesystem::path out, json;  // json: optional report
};
void RunCalibrateLinear(const CalibrateLinearArgs& a, const Log& log);

struct CalibratePinholeArgs {
  std::vector<std::filesystem::path> left, right;
  std::string board;
  double square_mm = 0;
  std::filesystem::path out;
  // The absolute scale from a speckled plate on a stage (pipeline::StageImages).
  std::vector<std::filesystem::path> stage_left, stage_right;
  std::vector<double> heights_mm;
  std::filesystem::path json;
};
void RunCalibratePinhole(const CalibratePinholeArgs& a, const Log& log);

// Reads an image file; throws InputError naming it when missing or unreadable.
cv::Mat ReadImageOrThrow(const std::filesystem::path& p);

}  // namespace twin::validation
