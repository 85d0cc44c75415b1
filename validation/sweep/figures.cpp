#include "validation/sweep/figures.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

namespace twin::validation::sweep {

const std::vector<std::string>& FigureNames() {
  static const std::vector<std::string> names = {"geometry.baseline_mm",
                                                 "geometry.half_angle_deg",
                                                 "geometry.convergence_distance_mm",
                                                 "geometry.working_distance_mm",
                                                 "geometry.magnification",
                                                 "geometry.fov_width_mm",
                                                 "geometry.fov_height_mm",
                                                 "geometry.pixel_mm",
                                                 "geometry.depth_per_px_mm",
                                                 "parallax.corner_max_px",
                                                 "calibration.h_rho_px_per_mm",
                                                 "calibration.step_fit_rmse_mm",
                                                 "calibration.pinhole_rms_px",
                                                 "step_height.linear.r2",
                                                 "step_height.linear.rmse_mm",
                                                 "step_height.linear.mae_mm",
                                                 "step_height.pinhole.r2",
                                                 "step_height.pinhole.rmse_mm",
                                                 "step_height.pinhole.mae_mm",
                                                 "resolution.r2",
                                                 "resolution.rmse_mm",
                                                 "resolution.distinguished_fraction",
                                                 "depth_map.rmse_mm",
                                                 "depth_map.p95_abs_mm",
                                                 "depth_map.valid_fraction",
                                                 "registration.same_skull.e_t_mm",
                                                 "registration.same_skull.e_r_deg",
                                                 "registration.same_skull.registered_fraction",
                                                 "registration.template.e_t_mm",
                                                 "registration.template.e_r_deg",
                                                 "registration.template.registered_fraction"};
  return names;
}

const std::vector<std::string>& TimingNames() {
  static const std::vector<std::string> names = {"speed.reconstruct_fps", "cell_s"};
  return names;
}

bool IsFigure(const std::string& name) {
  const auto& f = FigureNames();
  const auto& t = TimingNames();
  return std::find(f.begin(), f.end(), name) != f.end() ||
         std::find(t.begin(), t.end(), name) != t.end();
}

std::string FigureList() {
  std::string s;
  for (const auto* list : {&FigureNames(), &TimingNames()})
    for (const std::string& n : *list) s += (s.empty() ? "" : ", ") + n;
  return s;
}

void Figures::Set(const std::string& name, double value) {
  const auto& f = FigureNames();
  if (std::find(f.begin(), f.end(), name) == f.end())
    throw std::logic_error("unknown sweep figure " + name);
  values_[name] = value;
}

nlohmann::json Figures::ToJson() const {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [k, v] : values_) j[k] = std::isfinite(v) ? nlohmann::json(v) : nullptr;
  return j;
}

RigGeometry MeasureRig(const sim::StereoRig& rig) {
  RigGeometry g;
  g.baseline_mm = rig.baseline_mm();
  g.half_angle_deg = rig.phi_rad() * 180 / std::numbers::pi;
  g.convergence_distance_mm = rig.convergence_distance_mm();
  g.working_distance_mm = g.convergence_distance_mm / std::cos(rig.phi_rad());
  g.magnification = rig.options().lens.magnification;
  const sim::Intrinsics& l = rig.intrinsics(sim::Side::kLeft);
  const sim::Intrinsics& r = rig.intrinsics(sim::Side::kRight);
  const Eigen::Isometry3d rig_from_left = rig.rig_from_cam(sim::Side::kLeft);
  const Eigen::Isometry3d right_from_rig = rig.rig_from_cam(sim::Side::kRight).inverse();
  // A left pixel's ray meets the convergence plane (rig z = d_c) at this rig point.
  auto on_plane = [&](double x, double y) {
    Eigen::Vector3d dir;
    if (!sim::PixelToRay(l, {x, y}, &dir)) return Eigen::Vector3d(Eigen::Vector3d::Constant(NAN));
    const Eigen::Vector3d o = rig_from_left.translation(), d = rig_from_left.linear() * dir;
    return Eigen::Vector3d(o + (g.convergence_distance_mm - o.z()) / d.z() * d);
  };
  const double w = l.width_px - 1, h = l.height_px - 1;
  g.fov_width_mm = (on_plane(w, h / 2) - on_plane(0, h / 2)).norm() * l.width_px / w;
  g.fov_height_mm = (on_plane(w / 2, h) - on_plane(w / 2, 0)).norm() * l.height_px / h;
  g.pixel_mm = (on_plane(w / 2 + 0.5, h / 2) - on_plane(w / 2 - 0.5, h / 2)).norm();
  // On the axis, one mm of depth shifts the disparity by 2 f_px sin(phi) / d_w (README).
  g.depth_per_px_mm = g.working_distance_mm / (2 * l.fx_px * std::sin(rig.phi_rad()));
  for (const Eigen::Vector2d& c : {Eigen::Vector2d(0, 0), Eigen::Vector2d(w, 0),
                                   Eigen::Vector2d(0, h), Eigen::Vector2d(w, h)}) {
    Eigen::Vector2d px;
    if (sim::ProjectToPixel(r, right_from_rig * on_plane(c.x(), c.y()), &px))
      g.corner_parallax_px = std::max(g.corner_parallax_px, std::abs(px.y() - c.y()));
  }
  return g;
}

}  // namespace twin::validation::sweep
