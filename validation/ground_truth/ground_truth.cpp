#include "validation/ground_truth/ground_truth.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/labels.hpp"
#include "sim/camera.hpp"

namespace twin::validation {

cv::Mat RigDepthOfLeftPixels(const sim::StereoRig& rig, const cv::Mat& depth_left_mm) {
  const sim::Intrinsics& in = rig.intrinsics(sim::Side::kLeft);
  cv::Mat rig_z(depth_left_mm.size(), CV_64F, cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  for (int y = 0; y < rig_z.rows; ++y) {
    for (int x = 0; x < rig_z.cols; ++x) {
      const float z = depth_left_mm.at<float>(y, x);
      Eigen::Vector3d ray;
      if (std::isfinite(z) && sim::PixelToRay(in, {x, y}, &ray)) {
        rig_z.at<double>(y, x) = (rig.rig_from_cam(sim::Side::kLeft) * (ray * z)).z();
      }
    }
  }
  return rig_z;
}

bool LmMapper::Map(const Eigen::Vector3d& p_in_left, Eigen::Vector3d* out) const {
  Eigen::Vector2d l, r;
  if (!sim::ProjectToPixel(rig.intrinsics(sim::Side::kLeft), p_in_left, &l)) return false;
  if (!sim::ProjectToPixel(rig.intrinsics(sim::Side::kRight), rig.right_from_left() * p_in_left,
                           &r))
    return false;
  *out = pipeline::LmPoint(m, l.x(), l.y(), l.x() - r.x(), {true, deshear});
  return true;
}

Eigen::Isometry3d TruthInLm(const LmMapper& map, const Eigen::Isometry3d& cam_left_from_skull,
                            const io::ColoredCloud& model, double* rms) {
  std::vector<Eigen::Vector3d> src, dst;
  // Over the labelled classes when there are enough: Cloud B holds those alone, so the pose is
  // fitted where registration sees the skull (the lm frame is not rigid over a deep vault).
  size_t labelled = 0;
  for (uint8_t l : model.labels) labelled += l > 0;
  const bool by_label = labelled >= 500;
  const size_t step = by_label ? std::max<size_t>(1, labelled / 20000) : 7;
  size_t seen = 0;
  for (size_t i = 0; i < model.points_mm.size(); ++i) {
    if (by_label ? model.labels[i] == 0 || seen++ % step != 0 : i % step != 0) continue;
    const Eigen::Vector3d p = model.points_mm[i].cast<double>();
    Eigen::Vector3d q;
    if (map.Map(cam_left_from_skull * p, &q)) {
      src.push_back(p);
      dst.push_back(q);
    }
  }
  Eigen::Matrix3Xd s(3, src.size()), d(3, dst.size());
  for (size_t i = 0; i < src.size(); ++i) {
    s.col(i) = src[i];
    d.col(i) = dst[i];
  }
  Eigen::Isometry3d t;
  t.matrix() = Eigen::umeyama(s, d, false);
  double ss = 0;
  for (size_t i = 0; i < src.size(); ++i) ss += (t * src[i] - dst[i]).squaredNorm();
  *rms = std::sqrt(ss / std::max<size_t>(1, src.size()));
  return t;
}

io::ColoredCloud CloudA(const sim::SkullSurface& skull, double spacing_mm) {
  const sim::LabeledCloud a = sim::SampleCloudA(skull, spacing_mm);
  io::ColoredCloud c;
  c.points_mm = a.points_mm;
  c.labels = a.labels;
  for (uint8_t l : a.labels) c.rgb.push_back(io::LabelColor8(l));
  return c;
}

void CraniotomyPlan::Check() const {
  if (!center_mm.allFinite()) throw InputError("CraniotomyPlan.center_mm is not finite");
  if (!(radius_mm > 0) || !std::isfinite(radius_mm))
    throw InputError(fmt::format("CraniotomyPlan.radius_mm must be > 0, got {}", radius_mm));
  if (rim_points < 3)
    throw InputError(fmt::format("CraniotomyPlan.rim_points must be >= 3, got {}", rim_points));
}

std::vector<Eigen::Vector3d> CraniotomyPlan::Rim(const sim::SkullSurface& s) const {
  std::vector<Eigen::Vector3d> rim;
  for (int k = 0; k < rim_points; ++k) {
    const double a = RimAngleDeg(k) * geom::kDegToRad;
    const double x = center_mm.x() + radius_mm * std::cos(a),
                 y = center_mm.y() + radius_mm * std::sin(a);
    rim.emplace_back(x, y, s.OuterHeight(x, y));
  }
  return rim;
}

nlohmann::json PlanJson(const CraniotomyPlan& plan, const sim::SkullSurface& skull) {
  nlohmann::json rim = nlohmann::json::array();
  double t_min = std::numeric_limits<double>::infinity(), t_max = -t_min, t_sum = 0;
  std::vector<double> measured_t;
  int measured = 0;
  const std::vector<Eigen::Vector3d> points = plan.Rim(skull);
  for (int k = 0; k < plan.rim_points; ++k) {
    const Eigen::Vector3d& p = points[k];
    if (!skull.Contains(p.x(), p.y()) || !std::isfinite(p.z())) {
      throw InputError(fmt::format(
          "the craniotomy rim leaves the skull's vault at ({:.2f}, {:.2f}) mm", p.x(), p.y()));
    }
    const double t = skull.Thickness(p.x(), p.y());
    nlohmann::json e = {{"angle_deg", plan.RimAngleDeg(k)}, {"point_mm", {p.x(), p.y(), p.z()}}};
    if (std::isfinite(t)) {
      t_min = std::min(t_min, t);
      t_max = std::max(t_max, t);
      t_sum += t;
      ++measured;
      measured_t.push_back(t);
      e["thickness_mm"] = t;
    } else {
      e["thickness_mm"] = nullptr;
    }
    rim.push_back(e);
  }
  if (measured == 0)
    throw InputError("no bone thickness could be measured along the craniotomy rim");
  return {
      {"frame", "skull (origin bregma, +x right, +y rostral, +z dorsal), mm"},
      {"craniotomy",
       {{"center_mm", {plan.center_mm.x(), plan.center_mm.y()}}, {"radius_mm", plan.radius_mm}}},
      {"rim", rim},
      {"thickness_min_mm", t_min},
      {"thickness_max_mm", t_max},
      {"thickness_mean_mm", t_sum / measured},
      {"thickness_measured", measured}};
}

}  // namespace twin::validation
