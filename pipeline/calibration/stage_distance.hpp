// The absolute distance of a plate from a camera, from images of the plate moved by a stage of
// known travel (issue 14, the paper's d_e). Boards seen through a near-orthographic microscope
// fix the magnification f/Z well and f and Z apart only poorly (measured: 0.28% standard deviation
// of f from nine boards tilted ±15°, 1.4 mm at 500 mm). A translated plane's two images are
// related by a planar homology whose characteristic ratio is the ratio of the plate's distances
// from the perspective centre, whatever the camera's orientation: with the travel known, that
// ratio gives the distance itself. Frames: the camera's (mm); image pixels, undistorted.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace twin::pipeline {

struct StageDistanceOptions {
  int border_px = 40;            // left out of the registration (the plate's image edge, warping)
  int max_iterations = 60;       // ECC per image
  double min_correlation = 0.9;  // ECC's correlation below this: the images do not match
  double max_rms_px = 0.05;      // the joint homology fit's RMS over its grid, above it: refused
};

struct StageDistance {
  // Distance (mm) along the plate's normal from the perspective centre to the plate at height 0;
  // heights are measured towards the camera, so the plate at height h is distance_mm - h away.
  double distance_mm = 0;
  Eigen::Vector2d vertex_px{0, 0};  // vanishing point of the stage's direction of travel
  Eigen::Vector3d line{0, 0, 1};    // the plate's vanishing line (homogeneous, pixels)
  double rms_px = 0;                // joint fit residual over its grid of points, px
  double min_correlation = 1;       // the lowest ECC correlation of the images registered
  size_t reference = 0;             // the image the others were registered to (median height)
};

// `images`: undistorted 8-bit grey, BGR or BGRA images of a textured plate (speckle) at
// `heights_mm` (at least three different heights; images of one size). Every image is registered to
// the median-height one by ECC (homography, chained outwards from the reference), then one homology
// model with a common vertex and vanishing line and the ratios (D - h_i) / (D - h_ref) is fitted
// to all of them. Throws InputError naming `what` when the images cannot be registered or the
// fit is not consistent (rms above the option's limit, a distance that is not beyond the travel).
StageDistance MeasureStageDistance(const std::vector<cv::Mat>& images,
                                   const std::vector<double>& heights_mm,
                                   const StageDistanceOptions& options = {},
                                   const std::string& what = "stage images");

}  // namespace twin::pipeline
