// Bregma and lambda in an image of an exposed skull, from the cranial-feature segmenter's labels:
// bregma where the coronal suture meets the midline (interfrontal and sagittal sutures), lambda
// where the lambdoid suture meets it. A point is reported only when the sutures that define it
// were found and the pair is anatomically consistent; otherwise the result says why.
// Pixels: the input image's, x right, y down, (0, 0) the centre of the top-left pixel. Scale:
// µm per pixel at the skull. No sim: this runs on real photographs as on the twin's images.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

namespace twin::pipeline {

class Segmenter;
struct PinholeStereo;
struct SgbmOptions;

struct LocateOptions {
  // The scale the labels are computed at, µm per pixel: images are resampled to it, finer ones
  // shrunk and coarser ones enlarged (at 77 µm the sutures are two pixels wide; enlarged, the
  // surgical sequence's bregma came out 0.06 mm off instead of 0.11), the working image at most
  // `max_working_megapixels`.
  double working_pixel_um = 35;
  double max_working_megapixels = 3.0;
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
  // The coronal bends rostrally away from the midline (LandmarkPoint::bend_mm; on the twin's
  // exact labels 0.05 mm and more; in the six micro-CT strains the lateral landmarks 12 and 14
  // lie 0.1-1.6 mm rostral of bregma): a pair whose coronal bends caudally by more than this, mm,
  // is the skull read upside down. The lambdoid may bend either way (landmarks 15 and 17 lie
  // 0.06-0.9 mm caudal of lambda; its labels on the photographs bend up to 0.14 mm caudally),
  // but no more than a quarter of a millimetre caudally at 1 mm (one twin image read upside
  // down: 0.56 mm).
  double max_coronal_caudal_bend_mm = 0.03, max_lambdoid_caudal_bend_mm = 0.25;
  // LandmarkPoint::parietal_fill at least this at both junctions (exact labels: 0.84 and 0.49
  // and more; the segmenter's on the twin 0.75 and 0.38 and more where right, 0 where a stray
  // lambdoid label 1.6 mm caudal of lambda was taken).
  double min_parietal_fill = 0.25;
  // The coronal's LandmarkPoint::slope at most this (exact labels: 0.07; the segmenter's on the
  // twin 0.09 where right, 0.71 where the midline ran along a parietal's edge; on the
  // photographs up to 0.44). The lambdoid's labels on the photographs meander too much to say.
  double max_coronal_slope = 0.5;
  void Check() const;  // throws InputError naming the field
};

struct LandmarkPoint {
  bool found = false;
  Eigen::Vector2d px{0, 0};  // input image pixels
  double confidence = 0;     // 0..1: support of the suture that defines it
  int suture_pixels = 0;     // the junction's supporting pixels (working scale)
  // How far the suture's fitted parabola is rostral of the junction 1 mm either side of the
  // midline, mm (a mouse's coronal and lambdoid bend rostrally: > 0); NaN when not fitted.
  double bend_mm = std::numeric_limits<double>::quiet_NaN();
  // The suture's slope across the midline at the junction (the tangent of its angle from the
  // perpendicular to the midline; a mouse's sutures cross it square: about 0). NaN: not fitted.
  double slope = std::numeric_limits<double>::quiet_NaN();
  // The parietals' share of the band between the junctions next to this one (0.5 mm deep, the
  // junction reach either side of the midline): a junction found where the segmenter saw no
  // parietal bone next to it is a stray suture label. NaN when not measured.
  double parietal_fill = std::numeric_limits<double>::quiet_NaN();
};

struct LocateResult {
  bool success = false;  // both points found and consistent
  std::string reason;    // why not, when not
  LandmarkPoint bregma, lambda;
  double pixel_um = 0;       // the input's scale used (given or found)
  bool scale_found = false;  // pixel_um was found by the search, not given
  // Both junctions found at a plausible distance, whatever the later checks said (Locate weighs
  // such a pair of the image upside down against one that passed them).
  bool pair_measured = false;
  int midline_pixels = 0;                  // inliers of the midline fit
  int suture_pixels[5] = {0, 0, 0, 0, 0};  // per class 0..4 (classes 1-4: the sutures)
  bool upside_down = false;  // Locate: the points were read off the image turned by 180 degrees
  cv::Mat labels;            // the segmenter's labels at the input's size (nearest)
};

// Locates bregma and lambda from labels already computed at `pixel_um` (CV_8U class ids of
// assets/labels.json). Pure geometry: the part that the tests check against exact labels.
LocateResult LocateFromLabels(const cv::Mat& labels, double pixel_um, const LocateOptions& o);

// Segments `bgr` (8-bit, 3 channels) at the working scale and locates the points. Without
// `pixel_um`, tries scales from 10 to 120 µm and keeps the one whose bregma-lambda distance is
// nearest the adult mouse's 4.2 mm (within 20 %), else fails saying that the scale was not found.
LocateResult Locate(const cv::Mat& bgr, std::optional<double> pixel_um, const Segmenter& model,
                    const LocateOptions& o);

// The 3D point (left camera frame, mm) under each left-image pixel of `px` (sub-pixel) from the
// pinhole stereo pipeline's depth: rectify, SGBM, the disparity at the point's exact rectified
// position from a robust plane through the valid disparities within `window` pixels, then Q's
// reprojection rotated back out of the rectified frame. NaN where the pair gives no depth there.
// Throws InputError when the images do not match the calibration.
std::vector<Eigen::Vector3d> PointsFromStereo(const PinholeStereo& calib, const cv::Mat& left,
                                              const cv::Mat& right, const SgbmOptions& sgbm,
                                              const std::vector<Eigen::Vector2d>& px,
                                              int window = 5);

// The image with the labels blended in, the midline, and the points (bregma magenta, lambda
// cyan) with their confidence.
cv::Mat LocateOverlay(const cv::Mat& bgr, const LocateResult& r);

}  // namespace twin::pipeline
