// Disparity from a stereo pair: OpenCV StereoSGBM plus an optional sub-pixel refinement.
// Images: any size, grey or colour (converted to grey). Disparity: left view, x_left - x_right,
// pixels, CV_32F, NaN where invalid. Rule 1: nothing here knows about the twin.
#pragma once

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <string>

namespace twin::pipeline {

struct SgbmOptions {
  int min_disparity = -24;    // may be negative: the raw pair of a converged rig
  int num_disparities = 48;   // a multiple of 16
  int block_size = 3;         // odd
  int p1 = 0, p2 = 0;         // smoothness penalties; 0: 8 and 32 times block_size^2
  int uniqueness_ratio = 10;  // percent
  // Speckle filter: connected regions under this many pixels whose disparity varies by more than
  // speckle_range px are invalidated; it removes most mismatches at depth discontinuities.
  int speckle_window = 150;   // pixels; 0 disables it
  int speckle_range = 1;      // px
  int disp12_max_diff = 1;    // left-right check in pixels; < 0 disables it
  std::string mode = "3way";  // sgbm, 3way, hh, hh4 (cv::StereoSGBM modes)
  // Both views minus their Gaussian blur of this sigma before matching: brightness that changes
  // between the views more slowly than the texture (a specular sheen that moves with the
  // viewpoint, vignetting) then no longer pulls the match. 0: off.
  double highpass_sigma_px = 0.0;
  // Gradient-based (Lucas-Kanade) refinement of the parabola-fitted disparity, which removes
  // most of SGBM's sub-pixel "pixel-locking" bias.
  bool refine = true;
  int refine_window = 9;  // odd, pixels
  int refine_iterations = 2;
  // Fit a brightness offset per refinement window alongside the disparity (see RefineDisparity).
  bool refine_offset = false;
  // Left-right photometric consistency: after matching, pixels where the left view and the right
  // view warped by the disparity differ, averaged over a Gaussian of consistency_sigma_px, by
  // more than this many grey levels are invalidated. A Lambertian surface matched right differs
  // only by noise; a view-dependent highlight (wet bone) does not, and its disparity is biased.
  // 0: off.
  double consistency_max_dn = 0.0;
  double consistency_sigma_px = 2.0;
  // Dense output: every invalid pixel of a row gets the smaller (farther) of the disparities of
  // the nearest valid pixels on its left and right, as a pixel the other view cannot see is
  // usually background occluded by a nearer surface; one side only: that side's. Off: NaN stays.
  bool fill_invalid = false;
  // cv::StereoSGBM leaves the columns where the full range cannot be searched invalid: the left
  // min_disparity + num_disparities and, for a negative min_disparity, the right |min_disparity|
  // (on a 1282 px wide pair searched over 0..256, a fifth of the image). With full_width both
  // views are widened there by repeating their edge column before matching, so those pixels are
  // matched too (a pixel whose match lies outside the other view gets what the repeated edge
  // gives, and the uniqueness, left-right and speckle checks as anywhere else); costs that share
  // of SGBM's time.
  bool full_width = false;

  // Throws InputError naming the option.
  void Check() const;
};

// Converts BGR or BGRA to 8-bit grey; grey passes through. Throws InputError on other types.
cv::Mat ToGray8(const cv::Mat& image, const std::string& name);

// The cv::StereoSGBM these options describe (Check()ed); ComputeDisparity runs it, and benchmarks
// time it bare.
cv::Ptr<cv::StereoSGBM> MakeSgbm(const SgbmOptions& options);

// Runs SGBM on grey images and returns float disparity (NaN where SGBM found none). Throws
// InputError if the images differ in size or type.
cv::Mat ComputeDisparity(const cv::Mat& left, const cv::Mat& right, const SgbmOptions& options);

// The grey image minus its Gaussian blur (sigma in pixels), offset to 128 and saturated to 8 bits.
cv::Mat HighPass(const cv::Mat& gray, double sigma_px);

// Invalidates (NaN) the pixels of `disparity` where left(x) and right(x - d) differ, averaged over
// a Gaussian of sigma_px (over the pixels with a disparity), by more than max_dn grey levels.
void InvalidateInconsistent(const cv::Mat& left_gray, const cv::Mat& right_gray, double sigma_px,
                            double max_dn, cv::Mat* disparity);

// Fills the NaN pixels of `disparity` (CV_32F) along rows as SgbmOptions::fill_invalid says.
void FillInvalidAlongRows(cv::Mat* disparity);

// Refines `disparity` in place so that left(x) ~ right(x - d) (+ c with `offset`): per pixel,
// Gauss-Newton steps on the windowed squared difference, the window's pixels each warped by its
// own disparity, with a brightness offset c per window fitted alongside when asked.
void RefineDisparity(const cv::Mat& left_gray, const cv::Mat& right_gray, int window,
                     int iterations, cv::Mat* disparity, bool offset = false);

}  // namespace twin::pipeline
