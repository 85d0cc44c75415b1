// The paper's linear model (its "Depth Perception with An Orthographic Projection Model"):
//   x = (x'_l - c_x) P_rho_x,  y = (y'_l - c_y) P_rho_y,  z = d_e + h / h_rho - r(x'_l, y'_l)
// with P_rho in mm per pixel, h the disparity (x_left - x_right, px) and h_rho in px of
// disparity per mm of depth (negative: a deeper point has a smaller disparity). r is the
// distortion-compensation map (mm), a smooth polynomial fitted to a flat board's residual.
//
// Frame lm: x right and y down along the left image's axes, z away from the cameras, 0 at the
// zero-disparity surface (plus d_e); millimetres. It is not the left camera's frame and not even
// orthonormal: x and y come from the left image while z comes from disparity, so the space is
// sheared by the convergence half-angle.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"

namespace twin::pipeline {

// z residual r(u, v) = sum c_ij u^i v^j over i + j <= degree, with u = (x - cx) / scale,
// v = (y - cy) / scale and scale = half the larger image side.
struct CompensationMap {
  static constexpr int kMaxDegree = 14;  // 120 terms; beyond it the fits are ill-conditioned
  int degree = 0;  // 0 with no coefficients: no compensation; at most kMaxDegree
  double cx_px = 0, cy_px = 0, scale_px = 1;
  std::vector<double> coeffs;  // in the order of Terms()

  bool empty() const { return coeffs.empty(); }
  // Throws InputError naming `what` when the degree is out of [0, kMaxDegree], the coefficient
  // count does not match it, or a number is not finite.
  void Check(const char* what) const;
  // Throws InputError "`what` D is not in [min_degree, kMaxDegree]" for a degree out of range:
  // the one bound of the maps, their fits and the calibration options.
  static void CheckDegree(int degree, int min_degree, const std::string& what);
  double At(double x_px, double y_px) const;
  // Monomials u^i v^j for i + j <= degree, graded order: 1, u, v, u^2, uv, v^2, ...
  static void Terms(int degree, double u, double v, double* out);
  static int TermCount(int degree) { return (degree + 1) * (degree + 2) / 2; }
};

struct LinearModel {
  double p_rho_x_mm_per_px = 0, p_rho_y_mm_per_px = 0;
  double cx_px = 0, cy_px = 0;
  double h_rho_px_per_mm = 0;  // d(disparity) / d(depth)
  double d_e_mm = 0;           // effective working distance; 0 as the paper allows
  int width_px = 0, height_px = 0;
  CompensationMap compensation;
  // Vertical parallax v (px) of the raw pair as a function of the right image's (x, y): the
  // toe-in of a converged rig puts a right-image point v rows below its left match, growing with
  // x y, which unrectified SGBM cannot match near the corners. Empty: none.
  CompensationMap vertical_parallax;

  // Throws InputError if a factor is zero or not finite, or a map is malformed.
  void Check() const;
  Eigen::Vector3d Point(double x_px, double y_px, double disparity_px, bool compensate) const;
};

// Remap tables that move each right-image row by the calibrated vertical parallax, so that the
// raw pair matches along rows; built once per model. Empty maps when the model has none.
struct RowAlignment {
  cv::Mat map_x, map_y;  // CV_32F
  bool empty() const { return map_x.empty(); }
  // The right image resampled so that row y holds what the left image's row y sees.
  cv::Mat Apply(const cv::Mat& right) const;
};
RowAlignment MakeRowAlignment(const LinearModel& m);

// Which lm frame a point is put in.
struct LmFrameOptions {
  bool compensate = true;  // apply the distortion-compensation map
  // Take x from the mean of the left and right image columns, x_l - d / 2, instead of x_l: this
  // cancels the shear by the convergence half-angle that the lm frame has (a point deeper by dz
  // moves dz sin(phi) in the left image), leaving a frame that is orthogonal to first order
  // (frame lm').
  bool deshear = false;
};

// The lm (or desheared lm') point of a left pixel with disparity d: the one formula for Cloud B,
// the lm-to-camera fit and the validation's ground truth.
inline double LmColumnPx(double x_left_px, double disparity_px, bool deshear) {
  return deshear ? x_left_px - 0.5 * disparity_px : x_left_px;
}
inline Eigen::Vector3d LmPoint(const LinearModel& m, double x_px, double y_px, double disparity_px,
                               const LmFrameOptions& o) {
  Eigen::Vector3d p = m.Point(x_px, y_px, disparity_px, o.compensate);
  p.x() = (LmColumnPx(x_px, disparity_px, o.deshear) - m.cx_px) * m.p_rho_x_mm_per_px;
  return p;
}

// z (lm frame) of every pixel with a disparity; NaN elsewhere. CV_32F.
cv::Mat DepthMap(const LinearModel& m, const cv::Mat& disparity, bool compensate);

// The coloured cloud of every valid pixel in the lm frame; `left_bgr` gives the colours.
io::ColoredCloud ReconstructCloud(const LinearModel& m, const cv::Mat& disparity,
                                  const cv::Mat& left_bgr, bool compensate);

}  // namespace twin::pipeline
