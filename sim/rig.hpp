// The converged stereo rig of DESIGN.md ("Frames and the camera model of the twin").
// Frame rig: origin midway between the perspective centres, x from left to right camera, y down,
// z towards the specimen; millimetres. Angles are degrees in options, radians inside.
#pragma once

#include <Eigen/Geometry>
#include <optional>

#include "sim/camera.hpp"

namespace twin::sim {

struct LensOptions {
  double focal_length_mm = 75.0;
  double magnification = 0.175;  // at the working distance; sets the principal distance f(1+m)
  double f_number = 10.0;        // aperture diameter = f / N, used by defocus
};

struct SensorOptions {
  int width_px = 1920;  // full sensor, before binning
  int height_px = 1080;
  double pixel_pitch_um = 6.7313;  // 73.85 mm field of view * m / 1920 px
  int binning = 2;                 // output resolution = sensor / binning (960x540 by default)
  std::optional<Eigen::Vector2d> principal_point_px;  // binned pixels; default: image centre
};

struct DefocusOptions {
  bool enabled = false;
  std::optional<double> focus_distance_mm;  // along the optical axis; default: working distance
};

struct NoiseOptions {
  bool enabled = true;
  double full_well_e = 10000;  // electrons at digital full scale (255)
  double read_noise_e = 5;     // Gaussian read noise, electrons RMS
};

struct RigOptions {
  // Exactly one of baseline_mm and convergence_distance_mm (along rig z) is given; the other
  // follows from B/2 = d_c tan(phi).
  std::optional<double> baseline_mm;
  std::optional<double> convergence_distance_mm;
  double convergence_half_angle_deg = 7.0;  // phi; each optical axis is turned inwards by phi
  LensOptions lens;
  SensorOptions sensor;
  Distortion distortion_left, distortion_right;
  DefocusOptions defocus;
  NoiseOptions noise;

  // Throws InputError naming the offending option.
  void Check() const;
};

enum class Side { kLeft = 0, kRight = 1 };

// The rig resolved to two cameras. Immutable once built.
class StereoRig {
 public:
  explicit StereoRig(const RigOptions& options);

  const RigOptions& options() const { return options_; }
  const Intrinsics& intrinsics(Side s) const { return intrinsics_[static_cast<int>(s)]; }
  const Eigen::Isometry3d& rig_from_cam(Side s) const { return rig_from_cam_[static_cast<int>(s)]; }
  Eigen::Isometry3d right_from_left() const;

  double baseline_mm() const { return baseline_mm_; }
  double convergence_distance_mm() const { return convergence_distance_mm_; }
  double phi_rad() const { return phi_rad_; }
  double principal_distance_mm() const;  // f (1 + m)
  double working_distance_mm() const;    // f (1 + 1/m), from the perspective centre
  double focus_distance_mm() const;      // defocus focus plane, along the optical axis
  double aperture_radius_mm() const;     // f / (2 N)

 private:
  RigOptions options_;
  double baseline_mm_ = 0, convergence_distance_mm_ = 0, phi_rad_ = 0;
  Intrinsics intrinsics_[2];
  Eigen::Isometry3d rig_from_cam_[2];
};

}  // namespace twin::sim
