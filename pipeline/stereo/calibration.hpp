// Calibration of the linear model (paper: "Model Calibration and Distortion Rectification") and
// of the conventional pinhole stereo model, from images alone. Units: mm and px.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

struct BoardSpec {
  cv::Size inner_corners;  // columns x rows of inner corners
  double square_mm = 0;
};

// Parses "COLSxROWS" (inner corners); throws InputError on anything else.
BoardSpec ParseBoard(const std::string& cols_x_rows, double square_mm);

// findChessboardCorners and cornerSubPix on an 8-bit image of any size; false if not found.
bool DetectCorners(const cv::Mat& image, cv::Size inner_corners, std::vector<cv::Point2f>* corners);

struct LineFit {
  double slope = 0, intercept = 0;
  double r2 = 0;             // coefficient of determination
  double rmse = 0, mae = 0;  // of y about the line
  size_t n = 0;
};
// Least squares y = slope x + intercept. Throws InputError for fewer than two distinct x.
LineFit FitLine(const std::vector<double>& x, const std::vector<double>& y);

struct PixelSize {
  double p_rho_x_mm_per_px = 0, p_rho_y_mm_per_px = 0;
  double cx_px = 0, cy_px = 0;
  std::string principal_point_source;     // "calibrateCamera" or "image centre"
  std::vector<std::string> used, failed;  // image names
};
// P_rho from boards seen in the left images: per image, the affine map board (mm) -> pixel is
// fitted to the corners, and mm per pixel along each image axis is |A^-1 e_x|, |A^-1 e_y|;
// averaged. The principal point is calibrateCamera's when at least three boards are found and
// its standard deviation is under 3 px, else the image centre. Throws InputError if no board is
// found at all.
PixelSize EstimatePixelSize(const std::vector<cv::Mat>& images,
                            const std::vector<std::string>& names, const BoardSpec& board);

// Median of the finite disparities inside `roi` (NaN if none).
double MedianDisparity(const cv::Mat& disparity, const cv::Rect& roi);
// The central half of an image in each direction.
cv::Rect CentralRoi(cv::Size size);

struct DepthResponse {
  double h_rho_px_per_mm = 0;      // disparity per mm of depth (= minus the slope per mm of height)
  LineFit fit;                     // disparity against stage height (px per mm)
  double rmse_mm = 0, mae_mm = 0;  // heights predicted from disparity vs the stage heights
};
// h_rho from disparities measured at known stage heights (towards the camera, mm).
DepthResponse FitDepthResponse(const std::vector<double>& disparities_px,
                               const std::vector<double>& heights_mm);

// The distortion-compensation map from a flat board's uncompensated lm depth map: the residual
// about the best plane, fitted by a polynomial of `degree` (every 4th pixel, least squares).
CompensationMap FitCompensation(const cv::Mat& z_map, int degree, double cx_px, double cy_px);

// The raw pair's vertical parallax from one pair of a textured flat target: pyramidal
// Lucas-Kanade flow on a grid of left-image points, then a polynomial of `degree` in the right
// image's coordinates, refitted once without residuals beyond 3 sigma. Throws InputError when
// too few points track.
CompensationMap FitVerticalParallax(const cv::Mat& left, const cv::Mat& right, int degree);

// The conventional model: OpenCV calibrateCamera per camera, stereoCalibrate, stereoRectify.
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
void WritePinholeStereo(const std::filesystem::path& path, const PinholeStereo& s);
PinholeStereo ReadPinholeStereo(const std::filesystem::path& path);

// Rectification maps for both cameras (CV_32FC1 pairs).
struct RectifyMaps {
  cv::Mat left_x, left_y, right_x, right_y;
};
RectifyMaps MakeRectifyMaps(const PinholeStereo& s);

// Which model a calibration file holds: "linear" or "pinhole"; throws InputError otherwise.
std::string CalibrationKind(const std::filesystem::path& path);

}  // namespace twin::pipeline
