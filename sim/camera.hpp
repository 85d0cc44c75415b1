// The twin's camera: a true pinhole with Brown-Conrady distortion, OpenCV conventions.
// Frame: cam (x right, y down, z along the optical axis), millimetres. Pixel centres sit at
// integer coordinates, (0,0) is the centre of the top-left pixel.
#pragma once

#include <Eigen/Core>
#include <array>

namespace twin::sim {

// OpenCV's five-coefficient model; stored in OpenCV order by ToOpenCv().
struct Distortion {
  double k1 = 0, k2 = 0, k3 = 0, p1 = 0, p2 = 0;

  bool IsZero() const { return k1 == 0 && k2 == 0 && k3 == 0 && p1 == 0 && p2 == 0; }
  // [k1, k2, p1, p2, k3], the order of cv::projectPoints.
  std::array<double, 5> ToOpenCv() const { return {k1, k2, p1, p2, k3}; }
};

struct Intrinsics {
  double fx_px = 0, fy_px = 0;  // principal distance over pixel pitch
  double cx_px = 0, cy_px = 0;  // principal point
  int width_px = 0, height_px = 0;
  Distortion distortion;

  Eigen::Matrix3d K() const;
};

// Applies the distortion to undistorted normalised coordinates (x/z, y/z).
Eigen::Vector2d Distort(const Distortion& d, const Eigen::Vector2d& undistorted);

// Inverts Distort by Newton's method to |residual| < 1e-14 (normalised units). Returns false if
// the model is not invertible there (the Jacobian vanishes or the iteration diverges).
bool Undistort(const Distortion& d, const Eigen::Vector2d& distorted, Eigen::Vector2d* undistorted);

// Distorted pixel of a point in the camera frame; false if the point is not in front (z <= 0).
bool ProjectToPixel(const Intrinsics& in, const Eigen::Vector3d& p_in_cam, Eigen::Vector2d* px);

// Undistorted ray direction (z = 1) through a pixel position; false if not invertible there.
bool PixelToRay(const Intrinsics& in, const Eigen::Vector2d& px, Eigen::Vector3d* dir_in_cam);

}  // namespace twin::sim
