#include "validation/ground_truth/ground_truth.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/core/eigen.hpp>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/labels.hpp"
#include "sim/camera.hpp"
#include "sim/frame_io.hpp"

namespace twin::validation {

RigCameras RigCameras::Of(const sim::StereoRig& rig) {
  return FromJson(sim::CamerasJson(rig), "the rig");
}

Eigen::Isometry3d RigidFromJson(const nlohmann::json& rows) {
  Eigen::Matrix4d m;
  if (!rows.is_array() || rows.size() != 4) throw std::invalid_argument("not 4 rows of 4 numbers");
  for (int r = 0; r < 4; ++r) {
    if (!rows[r].is_array() || rows[r].size() != 4)
      throw std::invalid_argument("not 4 rows of 4 numbers");
    for (int c = 0; c < 4; ++c) m(r, c) = rows[r][c].get<double>();
  }
  if (!m.allFinite() || (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9)
    throw std::invalid_argument("not finite, or the last row is not 0 0 0 1");
  const Eigen::Matrix3d r = m.topLeftCorner<3, 3>();
  const double off = (r.transpose() * r - Eigen::Matrix3d::Identity()).norm();
  // 1e-4 admits a pose printed with 6 significant digits; such a one is made exactly orthonormal
  // (the nearest rotation), one written at full precision is kept as it is.
  if (off > 1e-4 || r.determinant() < 0)
    throw std::invalid_argument("the rotation part is not a rotation");
  Eigen::Isometry3d t;
  t.matrix() = m;
  if (off > 1e-12) {
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(r, Eigen::ComputeFullU | Eigen::ComputeFullV);
    t.linear() = svd.matrixU() * svd.matrixV().transpose();
  }
  return t;
}

namespace {
sim::Intrinsics IntrinsicsFromJson(const nlohmann::json& j) {
  sim::Intrinsics in;
  const nlohmann::json& k = j.at("K");
  in.fx_px = k.at(0).at(0).get<double>();
  in.fy_px = k.at(1).at(1).get<double>();
  in.cx_px = k.at(0).at(2).get<double>();
  in.cy_px = k.at(1).at(2).get<double>();
  const nlohmann::json& d = j.at("dist");  // OpenCV order k1 k2 p1 p2 k3
  in.distortion = {d.at(0).get<double>(), d.at(1).get<double>(), d.at(4).get<double>(),
                   d.at(2).get<double>(), d.at(3).get<double>()};
  in.width_px = j.at("width").get<int>();
  in.height_px = j.at("height").get<int>();
  if (!(in.fx_px > 0 && in.fy_px > 0 && in.width_px > 0 && in.height_px > 0))
    throw std::invalid_argument("focal lengths and size must be > 0");
  return in;
}
}  // namespace

RigCameras RigCameras::FromJson(const nlohmann::json& j, const std::string& source) {
  RigCameras c;
  const char* key = "left";
  try {
    c.left = IntrinsicsFromJson(j.at(key));
    key = "right";
    c.right = IntrinsicsFromJson(j.at(key));
    key = "right_from_left";
    c.right_from_left = RigidFromJson(j.at(key));
    key = "left_from_rig";
    c.rig_from_left = RigidFromJson(j.at(key)).inverse();
    key = "convergence_distance_mm";
    c.convergence_distance_mm = j.at(key).get<double>();
  } catch (const std::exception& e) {
    throw InputError(
        fmt::format("{}: cameras entry '{}' is missing or malformed ({})", source, key, e.what()));
  }
  return c;
}

pipeline::PinholeStereo ExactPinhole(const RigCameras& c, const cv::Vec3d& zero_disparity_at) {
  cv::Mat k[2], d[2], r, t;
  const sim::Intrinsics* in[2] = {&c.left, &c.right};
  for (int s = 0; s < 2; ++s) {
    cv::eigen2cv(Eigen::Matrix3d(in[s]->K()), k[s]);
    cv::Mat(in[s]->distortion.ToOpenCv()).reshape(1, 1).copyTo(d[s]);
  }
  cv::eigen2cv(Eigen::Matrix3d(c.right_from_left.linear()), r);
  cv::eigen2cv(Eigen::Vector3d(c.right_from_left.translation()), t);
  return pipeline::PinholeFromCameras(
      k[0], d[0], k[1], d[1], r, t, cv::Size(c.left.width_px, c.left.height_px), zero_disparity_at);
}

cv::Mat RigDepthOfLeftPixels(const RigCameras& rig, const cv::Mat& depth_left_mm) {
  const sim::Intrinsics& in = rig.left;
  cv::Mat rig_z(depth_left_mm.size(), CV_64F, cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  for (int y = 0; y < rig_z.rows; ++y) {
    for (int x = 0; x < rig_z.cols; ++x) {
      const float z = depth_left_mm.at<float>(y, x);
      Eigen::Vector3d ray;
      if (std::isfinite(z) && sim::PixelToRay(in, {x, y}, &ray)) {
        rig_z.at<double>(y, x) = (rig.rig_from_left * (ray * z)).z();
      }
    }
  }
  return rig_z;
}

bool LmMapper::Map(const Eigen::Vector3d& p_in_left, Eigen::Vector3d* out) const {
  Eigen::Vector2d l, r;
  if (!sim::ProjectToPixel(rig.left, p_in_left, &l)) return false;
  if (!sim::ProjectToPixel(rig.right, rig.right_from_left * p_in_left, &r)) return false;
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
