// Rotation and pose helpers shared by every layer (header only, Eigen and nlohmann-json): scene
// poses, pose errors and the JSON form of transforms. Angles in degrees at these interfaces.
#pragma once

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numbers>

namespace twin::geom {

inline constexpr double kDegToRad = std::numbers::pi / 180;
inline constexpr double kRadToDeg = 180 / std::numbers::pi;

// Extrinsic rotations about x, then y, then z (degrees), as scene files and CLI flags give them.
inline Eigen::Matrix3d RotationXyzDeg(const Eigen::Vector3d& r_deg) {
  return (Eigen::AngleAxisd(r_deg.z() * kDegToRad, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(r_deg.y() * kDegToRad, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(r_deg.x() * kDegToRad, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

// The angle of the rotation that takes b to a (degrees, in [0, 180]); stable near 0 and 180.
inline double RotationErrorDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  const Eigen::Matrix3d d = a * b.transpose();
  const double sin_half =
      0.5 * Eigen::Vector3d(d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1)).norm();
  const double cos_full = std::clamp((d.trace() - 1) / 2, -1.0, 1.0);
  return std::atan2(sin_half, cos_full) * kRadToDeg;
}

// Translation and rotation error of an estimated pose against the truth (mm, degrees).
struct PoseError {
  double t_mm = 0, r_deg = 0;
};
inline PoseError PoseErrorOf(const Eigen::Isometry3d& estimate, const Eigen::Isometry3d& truth) {
  return {(estimate.translation() - truth.translation()).norm(),
          RotationErrorDeg(estimate.linear(), truth.linear())};
}

// A 4x4 transform as four rows of four numbers (row-major), the project's JSON form.
inline nlohmann::json MatrixJson(const Eigen::Matrix4d& m) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({m(r, 0), m(r, 1), m(r, 2), m(r, 3)});
  return rows;
}
inline nlohmann::json MatrixJson(const Eigen::Isometry3d& t) { return MatrixJson(t.matrix()); }

}  // namespace twin::geom
