// The paper's Cloud B: the reconstructed points of the cranial-feature pixels, each coloured in
// its class's label colour (assets/labels.json), from a class-label image (a segmenter's output, or
// the twin's rendered labels_left.png for the paper's "correct segmentation" condition).
#pragma once

#include <opencv2/core.hpp>

#include "pipeline/io/ply.hpp"
#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

using MaskOptions = LmFrameOptions;

// Frame: lm (x, y from the left image, z from disparity; mm), or the desheared lm frame. Pixels
// with label 0 (undefined) or no disparity are left out. Throws InputError when the label image's
// size differs from the disparity's or it is not 8-bit single-channel.
io::ColoredCloud MaskedCloud(const LinearModel& m, const cv::Mat& disparity, const cv::Mat& labels,
                             const MaskOptions& options);

}  // namespace twin::pipeline
