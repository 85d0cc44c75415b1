// The conventional pinhole stereo model: OpenCV calibrateCamera per camera, stereoCalibrate,
// stereoRectify; and the point cloud it reconstructs. Frames: the left camera's (calibration),
// the rectified left camera's (clouds); mm and px.
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/calibration/board.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::pipeline {

struct PinholeStereo {
  cv::Mat K1, D1, K2, D2, R, T, R1, R2, P1, P2, Q;
  double rms = 0, rms_left = 0, rms_right = 0;  // reprojection RMS, px
  // "calibrateCamera", or "image centre" where the views left it undetermined (std > 3 px).
  std::string principal_point_source_left, principal_point_source_right;
  cv::Size image_size;
  std::vector<std::string> used, failed;  // pair names ("left | right")
  // calibrateCamera's standard deviations: of fx (px) and of each distortion coefficient. Not
  // in the calibration file.
  double f_std_left_px = 0, f_std_right_px = 0;
  std::vector<double> D1_std, D2_std;
  // With stage images (CalibratePinhole's `stage`): f of both cameras, T and so every distance
  // were multiplied by stage_scale (1 without), the one direction the boards leave open; the
  // plate's distance at stage height 0 from each perspective centre (mm) as the stage's
  // homologies measured it and as the boards' model put it before scaling.
  double stage_scale = 1;
  double stage_distance_left_mm = 0, stage_distance_right_mm = 0;
  double board_distance_left_mm = 0, board_distance_right_mm = 0;
};

// A textured plate (speckle) on a stage of known travel along the plate's normal, seen by both
// cameras: heights in mm towards the camera, at least three; one image pair per height.
struct StageImages {
  std::vector<cv::Mat> left, right;
  std::vector<double> heights_mm;
  SgbmOptions sgbm;  // the boards' model's own view of the plate at the median height
};
// The right rectified principal point is shifted so that disparity is zero at the boards' mean
// depth (P2 and Q agree), keeping disparities small for a converged rig. Throws InputError if
// the lists differ in length, images differ in size, or fewer than three pairs show the board
// in both images (the message names the failed ones).
// With `stage`, the absolute scale comes from the stage (MeasureStageDistance on the undistorted
// stage images of each camera, against the plate the boards' model reconstructs at the median
// height); refused when the two disagree by more than 2% (heights in the wrong sense or unit, a
// stage that does not move along the plate's normal).
PinholeStereo CalibratePinhole(const std::vector<cv::Mat>& left, const std::vector<cv::Mat>& right,
                               const std::vector<std::string>& names, const BoardSpec& board,
                               const StageImages* stage = nullptr);

// The pinhole model of two known cameras (K, distortion k1 k2 p1 p2 k3, right_from_left R and T
// in mm), rectified as CalibratePinhole rectifies, zero disparity at `zero_disparity_at` (left
// camera frame, mm; e.g. the middle of the working volume). rms fields 0. For a twin's exact
// cameras: the reconstruction without the calibration's errors.
PinholeStereo PinholeFromCameras(const cv::Mat& K1, const cv::Mat& D1, const cv::Mat& K2,
                                 const cv::Mat& D2, const cv::Mat& R, const cv::Mat& T,
                                 cv::Size image_size, const cv::Vec3d& zero_disparity_at);

// Rectification maps for both cameras (CV_32FC1 pairs).
struct RectifyMaps {
  cv::Mat left_x, left_y, right_x, right_y;
};
RectifyMaps MakeRectifyMaps(const PinholeStereo& s);

// One pair reconstructed by the pinhole model: rectified (bilinear), SGBM on the rectified pair,
// reprojectImageTo3D by Q.
struct PinholeDepth {
  cv::Mat rectified_left, rectified_right;  // as given (grey or BGR)
  cv::Mat disparity;                        // CV_32F px on the rectified pair, NaN invalid
  cv::Mat xyz;  // CV_32FC3, rectified left camera frame (mm); NaN where there is no disparity
};
PinholeDepth ReconstructPinhole(const PinholeStereo& s, const RectifyMaps& maps,
                                const cv::Mat& left, const cv::Mat& right, const SgbmOptions& sgbm);

// Every reconstructed pixel of `d` with the rectified left image's colour (rectified left frame).
io::ColoredCloud PinholeCloud(const PinholeDepth& d);

}  // namespace twin::pipeline
