// Bregma and lambda in an image of an exposed skull, from the cranial-feature segmenter's labels:
// bregma where the coronal suture meets the midline (interfrontal and sagittal sutures), lambda
// where the lambdoid suture meets it. A point is reported only when the sutures that define it
// were found and the pair is anatomically consistent; otherwise the result says why.
// Pixels: the input image's, x right, y down, (0, 0) the centre of the top-left pixel. Scale:
// µm per pixel at the skull. No sim: this runs on real photographs as on the twin's images.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace twin::pipeline {

class Segmenter;
struct PinholeStereo;
struct SgbmOptions;

struct LocateOptions {
  // The scale the labels are computed at: finer images are shrunk to it (faster, and inside the
  // scales the segmenter was trained on); coarser ones are used as they are. µm per pixel.
  double working_pixel_um = 35;
  // The midline: pixels within this of the fitted line are its inliers, mm.
  double midline_tolerance_mm = 0.08;
  // Coronal (lambdoid) pixels within this of the midline define bregma (lambda), mm.
  double junction_reach_mm = 2.5;
  int min_junction_pixels = 12;  // at the working scale
  int min_midline_pixels = 40;
  // The bregma-lambda distance a consistent pair must have, mm (adult mice: 3.6-4.8).
  double min_bregma_lambda_mm = 3.0, max_bregma_lambda_mm = 5.6;
  // Of the parietal pixels between the junctions, how cleanly the left and right lie on opposite
  // sides of the midline (the product of the two shares, 1: all of each on its side).
  double min_parietal_separation = 0.7;
  void Check() const;  // throws InputError naming the field
};

struct LandmarkPoint {
  bool found = false;
  Eigen::Vector2d px{0, 0};  // input image pixels
  double confidence = 0;     // 0..1: support of the suture that defines it
  int suture_pixels = 0;     // the junction's supporting pixels (working scale)
};

struct LocateResult {
  bool success = false;  // both points found and consistent
  std::string reason;    // why not, when not
  LandmarkPoint bregma, lambda;
  double pixel_um = 0;                     // the input's scale used (given or found)
  bool scale_found = false;                // pixel_um was found by the search, not given
  int midline_pixels = 0;                  // inliers of the midline fit
  int suture_pixels[5] = {0, 0, 0, 0, 0};  // per class 0..4 (classes 1-4: the sutures)
  cv::Mat labels;                          // the segmenter's labels at the input's size (nearest)
};

// Locates bregma and lambda from labels already computed at `pixel_um` (CV_8U class ids of
// assets/labels.json). Pure geometry: the part that the tests check against exact labels.
LocateResult LocateFromLabels(const cv::Mat& labels, double pixel_um, const LocateOptions& o);

// Segments `bgr` (8-bit, 3 channels) at the working scale and locates the points. Without
// `pixel_um`, tries scales from 10 to 120 µm and keeps the one whose bregma-lambda distance is
// nearest the adult mouse's 4.2 mm (within 20 %), else fails saying that the scale was not found.
LocateResult Locate(const cv::Mat& bgr, std::optional<double> pixel_um, const Segmenter& model,
                    const LocateOptions& o);

// The 3D point (left camera frame, mm) under each left-image pixel of `px` from the pinhole
// stereo pipeline's depth (rectify, SGBM, reprojection; the median of the valid points within
// `window` rectified pixels, then rotated back out of the rectified frame); NaN where the pair
// gives no depth there. Throws InputError when the images do not match the calibration.
std::vector<Eigen::Vector3d> PointsFromStereo(const PinholeStereo& calib, const cv::Mat& left,
                                              const cv::Mat& right, const SgbmOptions& sgbm,
                                              const std::vector<Eigen::Vector2d>& px,
                                              int window = 2);

// The image with the labels blended in, the midline, and the points (bregma magenta, lambda
// cyan) with their confidence.
cv::Mat LocateOverlay(const cv::Mat& bgr, const LocateResult& r);

}  // namespace twin::pipeline
