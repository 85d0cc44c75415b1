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

// Frame: lm (x, y from the left image, z from disparity; mm), or the desheared lm frame. Pixels
// with label 0 (undefined) or no disparity are left out. Throws InputError when the label image's
// size differs from the disparity's or it is not 8-bit single-channel.
io::ColoredCloud MaskedCloud(const LinearModel& m, const cv::Mat& disparity, const cv::Mat& labels,
                             const MaskOptions& options);

}  // namespace twin::pipeline
