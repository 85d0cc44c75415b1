// From the linear model's reconstruction frame to the left camera's, for poses a robot acts on.
#pragma once

#include <Eigen/Geometry>

#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/stereo/linear_model.hpp"

namespace twin::pipeline {

struct LmToCamera {
  // p_in_cam_left ~= cam_left_from_lm * p_in_lm (an affine map: the lm frame is an approximately
  // orthographic, sheared and scaled image of the camera frame).
  Eigen::Affine3d cam_left_from_lm = Eigen::Affine3d::Identity();
  double fit_rms_mm = 0;        // of the affine fit over the sampled volume
  double convergence_z_mm = 0;  // depth (left camera z) where the optical axes meet
};

// Fits the map from the calibrated pinhole stereo model (K1 D1 K2 D2 R T, the left camera frame)
// and the linear model: points on a 9 x 9 grid of left-image rays at depths within
// +-half_depth_mm of the axes' crossing are projected into both views, put into lm by the linear
// model (x from the left column, or desheared from the mean of both columns), and the affine map
// back to the camera is fitted by least squares. Throws InputError for an unusable calibration.
// `region`: the part of the left image to sample (pixels; empty: the whole image). The lm frame
// is orthographic and the camera is not, so the affine map holds best over a small region: the
// site being registered.
LmToCamera FitLmToCamera(const PinholeStereo& pinhole, const LinearModel& linear, bool deshear,
                         double half_depth_mm = 3.0, cv::Rect region = {});

// The nearest rotation to a 3x3 matrix (polar decomposition by SVD).
Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m);

}  // namespace twin::pipeline
