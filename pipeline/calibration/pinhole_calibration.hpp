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
};
// The right rectified principal point is shifted so that disparity is zero at the boards' mean
// depth (P2 and Q agree), keeping disparities small for a converged rig. Throws InputError if
// the lists differ in length, images differ in size, or fewer than three pairs show the board
// in both images (the message names the failed ones).
PinholeStereo CalibratePinhole(const std::vector<cv::Mat>& left, const std::vector<cv::Mat>& right,
                               const std::vector<std::string>& names, const BoardSpec& board);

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
