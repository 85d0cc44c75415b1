// Calibration of the paper's linear model ("Model Calibration and Distortion Rectification") from
// images alone: P_rho from checkerboards, h_rho from a plate on a z-stage, the vertical parallax
// and the compensation map from a flat textured plate. Units: mm and px. The CLI's `calibrate
// linear` and the twin's experiments both run CalibrateLinear.
#pragma once

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/calibration/board.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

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
// its standard deviation is under kPrincipalPointStdPx, else the image centre. Throws
// InputError if no board is found at all.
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
// about the best plane, fitted by a polynomial of `degree` in [2, CompensationMap::kMaxDegree]
// (every 4th pixel, least squares).
CompensationMap FitCompensation(const cv::Mat& z_map, int degree, double cx_px, double cy_px);

// The raw pair's vertical parallax from one pair of a textured flat target: pyramidal
// Lucas-Kanade flow on a grid of left-image points, then a polynomial of `degree` in [1,
// CompensationMap::kMaxDegree] in the right image's coordinates, refitted once without residuals
// beyond 3 sigma. Throws InputError when too few points track or the degree is out of range.
CompensationMap FitVerticalParallax(const cv::Mat& left, const cv::Mat& right, int degree);

// An image and the name error messages use for it (a file path, or "board_2").
struct NamedImage {
  cv::Mat image;
  std::string name;
};

// What the linear calibration looks at; every image 8-bit and of one size.
struct LinearCalibrationInputs {
  std::vector<NamedImage> boards;  // checkerboards seen by the left camera
  BoardSpec board;
  // The plate on the z-stage: one pair per stage height (towards the camera, mm).
  std::vector<NamedImage> step_left, step_right;
  std::vector<double> heights_mm;
  // A flat textured plate for the vertical parallax and the compensation map; both or neither
  // (empty images: no row alignment and no compensation).
  NamedImage flat_left, flat_right;
};

struct LinearCalibrationOptions {
  int compensation_degree = 4;  // polynomial degree of the compensation map, [2, 14]
  int parallax_degree = 3;      // polynomial degree of the vertical parallax map, [1, 14]
  double d_e_mm = 0;            // effective working distance; 0 as the paper allows
  SgbmOptions sgbm;             // the disparities of the steps and the flat plate

  // Throws InputError naming the field.
  void Check() const;
};

struct LinearCalibration {
  LinearModel model;  // Check()ed
  PixelSize pixel_size;
  DepthResponse response;
  std::vector<double> step_disparities_px;  // median central disparity of each step
};

// The whole recipe: P_rho and the principal point from the boards; the vertical parallax from the
// flat pair; h_rho from the row-aligned steps; the compensation map from the flat pair's
// row-aligned, uncompensated depth. Throws InputError for bad inputs or options (naming them) and
// when a stage fails (no board found, too few points tracked, no disparity in a step's centre).
LinearCalibration CalibrateLinear(const LinearCalibrationInputs& inputs,
                                  const LinearCalibrationOptions& options);

// The figures a user checks a calibration by (P_rho, principal point and its source, boards used
// and failed, h_rho and the step fit, the map degrees), as JSON.
nlohmann::json CalibrationReport(const LinearCalibration& c);

}  // namespace twin::pipeline
