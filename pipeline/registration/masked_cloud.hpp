// The paper's Cloud B: the reconstructed points of the cranial-feature pixels, each painted in its
// class's label colour (assets/labels.json), from a class-label image (a segmenter's output, or
// the twin's rendered labels_left.png for the paper's "correct segmentation" condition).
#pragma once

#include <opencv2/core.hpp>

#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

struct MaskOptions {
  bool compensate = true;  // apply the distortion-compensation map
  // Take x from the mean of the left and right image columns, x_l - d / 2, instead of x_l: this
  // cancels the shear by the convergence half-angle that the lm frame has (a point deeper by dz
  // moves dz sin(phi) in the left image), leaving a frame that is orthogonal to first order.
  bool deshear = false;
};

// The lm (or desheared lm) point of a left pixel with disparity d: the one formula for Cloud B,
// the lm-to-camera fit and the validation's ground truth.
inline double LmColumnPx(double x_left_px, double disparity_px, bool deshear) {
  return deshear ? x_left_px - 0.5 * disparity_px : x_left_px;
}
inline Eigen::Vector3d LmPoint(const LinearModel& m, double x_px, double y_px, double disparity_px,
                               const MaskOptions& o) {
  Eigen::Vector3d p = m.Point(x_px, y_px, disparity_px, o.compensate);
  p.x() = (LmColumnPx(x_px, disparity_px, o.deshear) - m.cx_px) * m.p_rho_x_mm_per_px;
  return p;
}

// Frame: lm (x, y from the left image, z from disparity; mm), or the desheared lm frame. Pixels
// with label 0 (undefined) or no disparity are left out. Throws InputError when the label image's
// size differs from the disparity's or it is not 8-bit single-channel.
io::ColoredCloud MaskedCloud(const LinearModel& m, const cv::Mat& disparity, const cv::Mat& labels,
                             const MaskOptions& options);

}  // namespace twin::pipeline
