#include "sim/rig.hpp"

#include <cmath>
#include <numbers>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::sim {
namespace {

void Require(bool ok, const char* key, const std::string& what) {
  if (!ok) throw InputError(fmt::format("rig.{} {}", key, what));
}

}  // namespace

void RigOptions::Check() const {
  Require(baseline_mm.has_value() != convergence_distance_mm.has_value(), "baseline_mm",
          "and rig.convergence_distance_mm: give exactly one of them");
  if (baseline_mm) Require(*baseline_mm > 0, "baseline_mm", "must be > 0");
  if (convergence_distance_mm) {
    Require(*convergence_distance_mm > 0, "convergence_distance_mm", "must be > 0");
  }
  Require(convergence_half_angle_deg > 0 && convergence_half_angle_deg < 45,
          "convergence_half_angle_deg", "must be in (0, 45)");
  Require(lens.focal_length_mm > 0, "lens.focal_length_mm", "must be > 0");
  Require(lens.magnification > 0, "lens.magnification", "must be > 0");
  Require(lens.f_number > 0, "lens.f_number", "must be > 0");
  Require(sensor.width_px > 0, "sensor.width_px", "must be > 0");
  Require(sensor.height_px > 0, "sensor.height_px", "must be > 0");
  Require(sensor.pixel_pitch_um > 0, "sensor.pixel_pitch_um", "must be > 0");
  Require(sensor.binning >= 1, "sensor.binning", "must be >= 1");
  Require(sensor.width_px / sensor.binning > 0 && sensor.height_px / sensor.binning > 0,
          "sensor.binning", "leaves an empty image");
  if (defocus.focus_distance_mm) {
    Require(*defocus.focus_distance_mm > 0, "defocus.focus_distance_mm", "must be > 0");
  }
  Require(noise.full_well_e > 0, "noise.full_well_e", "must be > 0");
  Require(noise.read_noise_e >= 0, "noise.read_noise_e", "must be >= 0");
}

StereoRig::StereoRig(const RigOptions& options) : options_(options) {
  options_.Check();
  phi_rad_ = options_.convergence_half_angle_deg * std::numbers::pi / 180.0;
  if (options_.baseline_mm) {
    baseline_mm_ = *options_.baseline_mm;
    convergence_distance_mm_ = baseline_mm_ / 2 / std::tan(phi_rad_);
  } else {
    convergence_distance_mm_ = *options_.convergence_distance_mm;
    baseline_mm_ = 2 * convergence_distance_mm_ * std::tan(phi_rad_);
  }
  const SensorOptions& s = options_.sensor;
  const int w = s.width_px / s.binning, h = s.height_px / s.binning;
  const double pitch_mm = s.pixel_pitch_um * 1e-3 * s.binning;
  const double f_px = principal_distance_mm() / pitch_mm;
  const Eigen::Vector2d pp =
      s.principal_point_px.value_or(Eigen::Vector2d((w - 1) / 2.0, (h - 1) / 2.0));
  for (int i = 0; i < 2; ++i) {
    Intrinsics& in = intrinsics_[i];
    in.fx_px = in.fy_px = f_px;
    in.cx_px = pp.x();
    in.cy_px = pp.y();
    in.width_px = w;
    in.height_px = h;
    in.distortion = i == 0 ? options_.distortion_left : options_.distortion_right;
    // Left: centre (-B/2,0,0), axis (sin phi, 0, cos phi); right mirrored. Columns: cam axes in
    // rig.
    const double sgn = i == 0 ? 1.0 : -1.0;
    const double c = std::cos(phi_rad_), sn = std::sin(phi_rad_);
    Eigen::Matrix3d r;
    r.col(0) = Eigen::Vector3d(c, 0, -sgn * sn);
    r.col(1) = Eigen::Vector3d(0, 1, 0);
    r.col(2) = Eigen::Vector3d(sgn * sn, 0, c);
    rig_from_cam_[i] = Eigen::Isometry3d::Identity();
    rig_from_cam_[i].linear() = r;
    rig_from_cam_[i].translation() = Eigen::Vector3d(-sgn * baseline_mm_ / 2, 0, 0);
  }
}

Eigen::Isometry3d StereoRig::right_from_left() const {
  return rig_from_cam(Side::kRight).inverse() * rig_from_cam(Side::kLeft);
}

double StereoRig::principal_distance_mm() const {
  return options_.lens.focal_length_mm * (1 + options_.lens.magnification);
}

double StereoRig::working_distance_mm() const {
  return options_.lens.focal_length_mm * (1 + 1 / options_.lens.magnification);
}

double StereoRig::focus_distance_mm() const {
  return options_.defocus.focus_distance_mm.value_or(working_distance_mm());
}

double StereoRig::aperture_radius_mm() const {
  return options_.lens.focal_length_mm / options_.lens.f_number / 2;
}

}  // namespace twin::sim
