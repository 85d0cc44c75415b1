// Registration: the prepared model, RANSAC over the descriptors (descriptors.cpp), colored ICP
// (icp.cpp), the second opinion and the checks. No PCL here: its features are in
// descriptors.cpp, its PLY reader in ply_reader.cpp.
#include "pipeline/registration/register.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <nanoflann.hpp>
#include <numbers>
#include <random>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/descriptors.hpp"

namespace twin::pipeline {
namespace {

using geom::kRadToDeg;
using registration_detail::BuildSet;
using registration_detail::Descriptors;
using registration_detail::DescriptorSet;
using registration_detail::Fpfh;
using registration_detail::IndexedSet;
using registration_detail::LabelContext;
using registration_detail::LabelOf;
using registration_detail::RowMatrixXf;

// Derived lengths (register.hpp, "Scale"): the RANSAC grid v from the model, the rest multiples
// of v, most in the ratios of the skull's settings (v = 0.2 mm; its values in the comments), the
// feature radius and the geometric scale chosen on the generality test's objects
// (test_register_generality.cpp).
constexpr double kVoxelsAcross = 70;                  // v >= extent / this
constexpr double kVoxelsPerSpacing = 2;               // v >= this x median point spacing
constexpr double kNormalRadiusVoxels = 3;             // 0.6 mm
constexpr double kFeatureRadiusVoxels = 5;            // the skull's 1.5 mm is 7.5 v
constexpr double kIcpVoxelVoxels = 0.35;              // the skull's 0.1 mm is 0.5 v
constexpr double kIcpNormalRadiusVoxels = 2;          // 0.4 mm
constexpr int kIcpGradientNeighbours = 16;            // nearest points of a colour gradient
constexpr double kIcpReachVoxels[] = {4, 1.5, 0.75};  // 0.8, 0.3, 0.15 mm
constexpr double kInlierVoxels = 1.5;                 // 0.3 mm
constexpr double kGeometricScaleVoxels = 15;          // the skull's 1 mm is 5 v
// Target points that tell the RANSAC modes apart: every (n / kProbes)-th, so 16 to 31 of them.
constexpr size_t kProbes = 16;
// Two verified poses of comparable fitness: the colours pick one when they agree with it by at
// least this much more (FitQuality::colour_agreement) and with one of them by at least
// kMinColourAgreement.
constexpr double kColourAgreementMargin = 0.1;
constexpr double kMinColourAgreement = 0.3;
// The geometry leaves the pose free (FitQuality::conditioning below this) and the colours do not
// fix it (agreement below kMinColourAgreement): ambiguous. A plane gives 0 and a hemisphere
// 6e-5 to 1e-4 with up to 0.2 % noise (the half turns and RANSAC rivals catch it as well); the
// least of the determinable shapes of the registration table, the default scene's dome on its
// plate, 2e-4, and a skull's vault 2e-3.
constexpr double kMinConditioning = 1e-4;
constexpr double kSettledColourAgreement = 0.8;  // no half-turn rivals above this
constexpr int kGeometryOnlyRivals = 8;  // RANSAC modes refined where geometry alone decides
// The half turns' scan (Register): axes tilted from the principal axes by these (deg), and its
// misfit measured on every kHalfTurnScanThinning-th of the check's points.
constexpr double kHalfTurnTiltsDeg[] = {0, -8, 8, -16, 16};
constexpr size_t kHalfTurnScanThinning = 4;
constexpr int kHalfTurnRestarts = 2;  // the half turns of a pose a half turn replaced

double Ms(std::chrono::steady_clock::time_point a, std::chrono::steady_clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

void CheckFinite(const io::ColoredCloud& c, const char* what) {
  if (c.rgb.size() != c.points_mm.size() ||
      (!c.labels.empty() && c.labels.size() != c.points_mm.size()))
    throw InputError(fmt::format("{}: point, colour and label counts differ", what));
  for (const Eigen::Vector3f& p : c.points_mm) {
    if (!p.allFinite()) throw InputError(fmt::format("{}: a point is not finite", what));
  }
}

Eigen::Isometry3d Kabsch(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.matrix() = Eigen::umeyama(src, dst, false);
  return t;
}

// Diagonal of the box from the 1st to the 99th percentile of the coordinates on each axis.
double Extent(const io::ColoredCloud& c) {
  const size_t n = c.points_mm.size();
  Eigen::Vector3d size = Eigen::Vector3d::Zero();
  std::vector<float> v(n);
  const size_t lo = n / 100, hi = n - 1 - n / 100;
  for (int a = 0; a < 3; ++a) {
    for (size_t i = 0; i < n; ++i) v[i] = c.points_mm[i][a];
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(lo), v.end());
    const float low = v[lo];
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(hi), v.end());
    size[a] = static_cast<double>(v[hi]) - low;
  }
  return size.norm();
}

// Median distance from a point to its nearest other point, over up to 2000 evenly strided ones.
double MedianSpacing(const io::ColoredCloud& c) {
  IndexedSet pts;
  pts.BuildOverPoints(c);
  const size_t stride = std::max<size_t>(1, c.points_mm.size() / 2000);
  std::vector<double> d;
  for (size_t i = 0; i < c.points_mm.size(); i += stride) {
    size_t idx[2];
    float d2[2];
    nanoflann::KNNResultSet<float> rs(2);
    rs.init(idx, d2);
    pts.tree->index->findNeighbors(rs, c.points_mm[i].data(), nanoflann::SearchParams(32));
    if (rs.size() == 2) d.push_back(std::sqrt(static_cast<double>(d2[1])));
  }
  if (d.empty()) return 0;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
  return d[d.size() / 2];
}

// RMS distance between where two poses put the target's points (strided, up to 1000), mm.
double RmsApart(const Eigen::Isometry3d& a_target_from_source,
                const Eigen::Isometry3d& b_target_from_source, const io::ColoredCloud& target) {
  const Eigen::Isometry3d a = a_target_from_source.inverse(), b = b_target_from_source.inverse();
  const size_t stride = std::max<size_t>(1, target.points_mm.size() / 1000);
  double sum = 0;
  size_t n = 0;
  for (size_t i = 0; i < target.points_mm.size(); i += stride, ++n) {
    const Eigen::Vector3d p = target.points_mm[i].cast<double>();
    sum += (a * p - b * p).squaredNorm();
  }
  return n ? std::sqrt(sum / static_cast<double>(n)) : 0;
}

void CheckLength(double v, const char* field, bool zero_derives) {
  if (zero_derives ? !(v >= 0) : !(v > 0)) {
    throw InputError(
        fmt::format("{} must be {}, got {}", field, zero_derives ? ">= 0 (0: derived)" : "> 0", v));
  }
  if (!std::isfinite(v)) throw InputError(fmt::format("{} must be finite, got {}", field, v));
}

void CheckInRange(double v, double lo, double hi, const char* field) {
  if (!(v >= lo && v <= hi))
    throw InputError(fmt::format("{} must be in [{}, {}], got {}", field, lo, hi, v));
}

void CheckReaches(const std::vector<double>& reaches, const char* field) {
  for (double r : reaches) {
    if (!(r > 0) || !std::isfinite(r))
      throw InputError(fmt::format("{} must hold values > 0 and finite, got {}", field, r));
  }
}

}  // namespace

size_t IcpGradientNeighbours(const ModelOptions& o) {
  if (o.icp_gradient_neighbours == 0) return kIcpGradientNeighbours;
  return o.icp_gradient_neighbours < 0 ? 0 : static_cast<size_t>(o.icp_gradient_neighbours);
}

const char* DescriptorName(Descriptor d) {
  switch (d) {
    case Descriptor::kAuto:
      return "auto";
    case Descriptor::kLabelContext:
      return "label context";
    case Descriptor::kFpfh:
      return "FPFH";
  }
  return "?";
}

const char* SecondOpinionName(SecondOpinion s) {
  switch (s) {
    case SecondOpinion::kNotRun:
      return "not run";
    case SecondOpinion::kNone:
      return "none";
    case SecondOpinion::kRejected:
      return "rejected";
    case SecondOpinion::kAgrees:
      return "agrees";
    case SecondOpinion::kWorse:
      return "worse";
    case SecondOpinion::kBetter:
      return "better";
    case SecondOpinion::kAmbiguous:
      return "ambiguous";
  }
  return "?";
}

bool CarriesLabels(const io::ColoredCloud& c) {
  return c.labels.size() == c.points_mm.size() &&
         std::any_of(c.labels.begin(), c.labels.end(), [](uint8_t l) { return l != 0; });
}

void OrientationConstraint::Check() const {
  if (!nominal.allFinite() ||
      (nominal.transpose() * nominal - Eigen::Matrix3d::Identity()).norm() > 1e-6 ||
      !(nominal.determinant() > 0)) {
    throw InputError("OrientationConstraint.nominal must be a rotation matrix");
  }
  CheckInRange(max_twist_deg, 0, 180, "OrientationConstraint.max_twist_deg");
  CheckInRange(max_tilt_deg, 0, 180, "OrientationConstraint.max_tilt_deg");
}

bool OrientationConstraint::Allows(const Eigen::Matrix3d& target_from_source) const {
  if (!enabled) return true;
  double twist = 0, tilt = 0;
  Decompose(target_from_source * nominal.transpose(), &twist, &tilt);
  return std::abs(twist) <= max_twist_deg && tilt <= max_tilt_deg;
}

void OrientationConstraint::Decompose(const Eigen::Matrix3d& d, double* twist_deg,
                                      double* tilt_deg) {
  // Swing-twist about z: the twist is the rotation about z left after tilting z back into place.
  const Eigen::Quaterniond q(d);
  *twist_deg = 2 * std::atan2(q.z(), q.w()) * kRadToDeg;
  if (*twist_deg > 180) *twist_deg -= 360;
  if (*twist_deg < -180) *twist_deg += 360;
  *tilt_deg = std::acos(std::clamp(d(2, 2), -1.0, 1.0)) * kRadToDeg;
}

void ModelOptions::Check() const {
  if (descriptor != Descriptor::kAuto && descriptor != Descriptor::kLabelContext &&
      descriptor != Descriptor::kFpfh) {
    throw InputError(fmt::format("ModelOptions.descriptor is not a Descriptor: {}",
                                 static_cast<int>(descriptor)));
  }
  CheckLength(voxel_mm, "ModelOptions.voxel_mm", true);
  CheckLength(normal_radius_mm, "ModelOptions.normal_radius_mm", true);
  CheckLength(feature_radius_mm, "ModelOptions.feature_radius_mm", true);
  CheckLength(icp_voxel_mm, "ModelOptions.icp_voxel_mm", true);
  CheckLength(icp_normal_radius_mm, "ModelOptions.icp_normal_radius_mm", true);
  if (icp_gradient_neighbours < -1 ||
      (icp_gradient_neighbours > 0 &&
       static_cast<size_t>(icp_gradient_neighbours) < kMinIcpGradientNeighbours)) {
    throw InputError(fmt::format(
        "ModelOptions.icp_gradient_neighbours must be -1 (all), 0 (derived) or >= {}, got {}",
        kMinIcpGradientNeighbours, icp_gradient_neighbours));
  }
  if (!(fpfh_colour_weight >= 0) || !std::isfinite(fpfh_colour_weight)) {
    throw InputError(fmt::format("ModelOptions.fpfh_colour_weight must be >= 0 and finite, got {}",
                                 fpfh_colour_weight));
  }
  if (!viewpoint.allFinite()) throw InputError("ModelOptions.viewpoint must be finite");
}

void RansacOptions::Check() const {
  if (iterations < 1)
    throw InputError(fmt::format("RansacOptions.iterations must be >= 1, got {}", iterations));
  CheckLength(inlier_mm, "RansacOptions.inlier_mm", true);
  if (!(edge_similarity > 0 && edge_similarity <= 1)) {
    throw InputError(
        fmt::format("RansacOptions.edge_similarity must be in (0, 1], got {}", edge_similarity));
  }
  if (shortlist < 1)
    throw InputError(fmt::format("RansacOptions.shortlist must be >= 1, got {}", shortlist));
  if (verify_samples < 1) {
    throw InputError(
        fmt::format("RansacOptions.verify_samples must be >= 1, got {}", verify_samples));
  }
  CheckLength(verify_reach_mm, "RansacOptions.verify_reach_mm", true);
}

void RegistrationOptions::Check() const {
  model.Check();
  ransac.Check();
  constraint.Check();
  icp.Check();
  if (icp_classes != ClassRule::kAuto && icp_classes != ClassRule::kOn &&
      icp_classes != ClassRule::kOff) {
    throw InputError(fmt::format("RegistrationOptions.icp_classes is not a ClassRule: {}",
                                 static_cast<int>(icp_classes)));
  }
  CheckReaches(icp_max_correspondence_mm, "RegistrationOptions.icp_max_correspondence_mm");
  CheckReaches(roi_max_correspondence_mm, "RegistrationOptions.roi_max_correspondence_mm");
  if (!roi_center_mm.allFinite())
    throw InputError("RegistrationOptions.roi_center_mm must be finite");
  CheckLength(roi_radius_mm, "RegistrationOptions.roi_radius_mm", true);
  CheckInRange(roi_lambda_geometric, 0, 1, "RegistrationOptions.roi_lambda_geometric");
  if (!(max_icp_turn_deg > 0 && max_icp_turn_deg <= 180)) {
    throw InputError(fmt::format("RegistrationOptions.max_icp_turn_deg must be in (0, 180], got {}",
                                 max_icp_turn_deg));
  }
  if (max_starts < 1)
    throw InputError(
        fmt::format("RegistrationOptions.max_starts must be >= 1, got {}", max_starts));
  if (min_points < 3)
    throw InputError(
        fmt::format("RegistrationOptions.min_points must be >= 3, got {}", min_points));
  CheckInRange(min_fitness, 0, 1, "RegistrationOptions.min_fitness");
  if (!(max_rmse_fraction > 0)) {
    throw InputError(fmt::format("RegistrationOptions.max_rmse_fraction must be > 0, got {}",
                                 max_rmse_fraction));
  }
  CheckLength(agreement_mm, "RegistrationOptions.agreement_mm", true);
  CheckLength(icp_geometric_scale_mm, "RegistrationOptions.icp_geometric_scale_mm", true);
  CheckInRange(ambiguity_fitness, 0, 1, "RegistrationOptions.ambiguity_fitness");
  CheckInRange(second_opinion_score, 0, 1, "RegistrationOptions.second_opinion_score");
  if (target_viewpoint && !target_viewpoint->allFinite())
    throw InputError("RegistrationOptions.target_viewpoint must be finite");
}

io::ColoredCloud VoxelDownsample(const io::ColoredCloud& c, double voxel_mm) {
  if (!(voxel_mm > 0)) throw InputError(fmt::format("voxel size must be > 0, got {}", voxel_mm));
  CheckFinite(c, "cloud");
  for (const Eigen::Vector3f& p : c.points_mm) {
    if (p.cwiseAbs().maxCoeff() / voxel_mm > 1e15)
      throw InputError("cloud: a point is too far out for the voxel grid");
  }
  using Key = std::array<int64_t, 3>;
  std::vector<std::pair<Key, uint32_t>> keys(c.points_mm.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    const Eigen::Vector3f& p = c.points_mm[i];
    keys[i] = {{static_cast<int64_t>(std::floor(p.x() / voxel_mm)),
                static_cast<int64_t>(std::floor(p.y() / voxel_mm)),
                static_cast<int64_t>(std::floor(p.z() / voxel_mm))},
               static_cast<uint32_t>(i)};
  }
  std::sort(keys.begin(), keys.end());
  io::ColoredCloud out;
  const bool labels = !c.labels.empty();
  for (size_t i = 0; i < keys.size();) {
    size_t j = i;
    Eigen::Vector3d sum = Eigen::Vector3d::Zero(), rgb = Eigen::Vector3d::Zero();
    std::array<uint32_t, 256> votes{};
    while (j < keys.size() && keys[j].first == keys[i].first) {
      const uint32_t k = keys[j].second;
      sum += c.points_mm[k].cast<double>();
      rgb += c.rgb[k].cast<double>();
      if (labels) ++votes[c.labels[k]];
      ++j;
    }
    const double n = static_cast<double>(j - i);
    out.points_mm.push_back((sum / n).cast<float>());
    out.rgb.push_back((rgb / n).array().round().cast<uint8_t>().matrix());
    if (labels) {
      out.labels.push_back(
          static_cast<uint8_t>(std::max_element(votes.begin(), votes.end()) - votes.begin()));
    }
    i = j;
  }
  return out;
}

struct PreparedModel::Impl {
  ModelOptions options;  // derived lengths filled in
  double extent_mm = 0, spacing_mm = 0;
  bool labels = false;                     // the model carries labels
  io::ColoredCloud thin;                   // RANSAC grid
  std::unique_ptr<DescriptorSet> context;  // label context per class; null: not prepared
  std::unique_ptr<DescriptorSet> fpfh;     // FPFH, class-blind; null: not prepared
  std::unique_ptr<IcpTarget> icp;
  // The model's centroid and principal axes (columns, by ascending variance): the half turns
  // about them are the symmetries a shape close to symmetric comes near.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Matrix3d axes = Eigen::Matrix3d::Identity();
  double long_span_mm = 0;  // the extent of the thinned cloud along its longest axis
};

PreparedModel::PreparedModel(const io::ColoredCloud& source, const ModelOptions& given)
    : impl_(std::make_unique<Impl>()) {
  given.Check();
  CheckFinite(source, "model cloud");
  if (source.points_mm.size() < 10)
    throw InputError(
        fmt::format("model cloud has {} points; need at least 10", source.points_mm.size()));
  Impl& m = *impl_;
  m.labels = CarriesLabels(source);
  if (given.descriptor == Descriptor::kLabelContext && !m.labels) {
    throw InputError(
        "model cloud carries no labels (none, or all 0): label-context descriptors need them "
        "(use Descriptor::kAuto or kFpfh)");
  }
  m.extent_mm = Extent(source);
  ModelOptions& o = m.options;
  o = given;
  if (o.voxel_mm == 0) {
    m.spacing_mm = MedianSpacing(source);
    o.voxel_mm = std::max(m.extent_mm / kVoxelsAcross, kVoxelsPerSpacing * m.spacing_mm);
    if (!(o.voxel_mm > 0) || !std::isfinite(o.voxel_mm))
      throw InputError("model cloud: its points span no extent to derive a scale from");
  }
  const double v = o.voxel_mm;
  if (o.normal_radius_mm == 0) o.normal_radius_mm = kNormalRadiusVoxels * v;
  if (o.feature_radius_mm == 0) o.feature_radius_mm = kFeatureRadiusVoxels * v;
  if (o.icp_voxel_mm == 0) o.icp_voxel_mm = kIcpVoxelVoxels * v;
  if (o.icp_normal_radius_mm == 0) o.icp_normal_radius_mm = kIcpNormalRadiusVoxels * v;
  if (o.icp_gradient_neighbours == 0) o.icp_gradient_neighbours = kIcpGradientNeighbours;

  m.thin = VoxelDownsample(source, v);
  {
    for (const auto& p : m.thin.points_mm) m.centroid += p.cast<double>();
    m.centroid /= static_cast<double>(m.thin.points_mm.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto& p : m.thin.points_mm) {
      const Eigen::Vector3d d = p.cast<double>() - m.centroid;
      cov.noalias() += d * d.transpose();
    }
    m.axes = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov).eigenvectors();
    double lo = 0, hi = 0;
    for (const auto& p : m.thin.points_mm) {
      const double x = m.axes.col(2).dot(p.cast<double>() - m.centroid);
      lo = std::min(lo, x);
      hi = std::max(hi, x);
    }
    m.long_span_mm = hi - lo;
  }
  const bool context =
      o.descriptor == Descriptor::kLabelContext || (o.descriptor == Descriptor::kAuto && m.labels);
  const bool fpfh = o.descriptor != Descriptor::kLabelContext;
  if (context) {
    m.context = std::make_unique<DescriptorSet>();
    BuildSet(m.thin, LabelContext(m.thin, o.feature_radius_mm), true, m.context.get());
  }
  if (fpfh) {
    m.fpfh = std::make_unique<DescriptorSet>();
    BuildSet(
        m.thin,
        Fpfh(m.thin, o.normal_radius_mm, o.feature_radius_mm, o.viewpoint, o.fpfh_colour_weight),
        false, m.fpfh.get());
  }
  if (!context) o.descriptor = Descriptor::kFpfh;
  const io::ColoredCloud fine = VoxelDownsample(source, o.icp_voxel_mm);
  m.icp = std::make_unique<IcpTarget>(fine, o.icp_normal_radius_mm, o.viewpoint,
                                      IcpGradientNeighbours(o));
}

PreparedModel::~PreparedModel() = default;
PreparedModel::PreparedModel(PreparedModel&&) noexcept = default;
const ModelOptions& PreparedModel::options() const { return impl_->options; }

RegistrationResult Register(const PreparedModel& model, const io::ColoredCloud& target,
                            const RegistrationOptions& o) {
  const auto t0 = std::chrono::steady_clock::now();
  o.Check();
  CheckFinite(target, "target cloud");
  const PreparedModel::Impl& m = model.impl();
  const ModelOptions& mo = m.options;  // the model's own, never o.model
  RegistrationResult r;
  UsedSettings& u = r.used;
  const double v = mo.voxel_mm;
  u.voxel_mm = v;
  u.normal_radius_mm = mo.normal_radius_mm;
  u.feature_radius_mm = mo.feature_radius_mm;
  u.icp_voxel_mm = mo.icp_voxel_mm;
  u.icp_normal_radius_mm = mo.icp_normal_radius_mm;
  u.icp_gradient_neighbours = static_cast<int>(IcpGradientNeighbours(mo));
  u.inlier_mm = o.ransac.inlier_mm > 0 ? o.ransac.inlier_mm : kInlierVoxels * v;
  u.verify_reach_mm = o.ransac.verify_reach_mm > 0 ? o.ransac.verify_reach_mm : 2 * u.inlier_mm;
  u.icp_max_correspondence_mm = o.icp_max_correspondence_mm;
  if (u.icp_max_correspondence_mm.empty()) {
    for (double k : kIcpReachVoxels) u.icp_max_correspondence_mm.push_back(k * v);
  }
  const std::vector<double>& reaches = u.icp_max_correspondence_mm;
  u.roi_max_correspondence_mm = o.roi_max_correspondence_mm;
  if (u.roi_max_correspondence_mm.empty()) {
    u.roi_max_correspondence_mm.assign(reaches.end() - std::min<std::ptrdiff_t>(2, reaches.size()),
                                       reaches.end());
  }
  if (o.roi_wide_start && u.roi_max_correspondence_mm.front() < reaches.front()) {
    u.roi_wide_max_correspondence_mm = u.roi_max_correspondence_mm;
    u.roi_wide_max_correspondence_mm.insert(u.roi_wide_max_correspondence_mm.begin(),
                                            reaches.front());
  }
  u.agreement_mm = o.agreement_mm > 0 ? o.agreement_mm : reaches.back();
  u.max_rmse_mm = o.max_rmse_fraction * reaches.back();
  u.icp_geometric_scale_mm =
      o.icp_geometric_scale_mm > 0 ? o.icp_geometric_scale_mm : kGeometricScaleVoxels * v;
  u.target_viewpoint = o.target_viewpoint     ? *o.target_viewpoint
                       : o.constraint.enabled ? Eigen::Vector3d(o.constraint.nominal * mo.viewpoint)
                                              : mo.viewpoint;
  u.model_extent_mm = m.extent_mm;
  u.model_spacing_mm = m.spacing_mm;
  const bool target_labels = CarriesLabels(target);
  // A model prepared with kAuto carries labels and has both kinds (PreparedModel).
  u.descriptor = mo.descriptor == Descriptor::kAuto
                     ? (m.labels && target_labels ? Descriptor::kLabelContext : Descriptor::kFpfh)
                     : mo.descriptor;
  u.icp_same_class = o.icp_classes == ClassRule::kOn ||
                     (o.icp_classes == ClassRule::kAuto && m.labels && target_labels);

  r.source_points = m.thin.points_mm.size();
  const io::ColoredCloud thin =
      target.points_mm.empty() ? io::ColoredCloud{} : VoxelDownsample(target, v);
  r.target_points = thin.points_mm.size();
  auto fail = [&](std::string why) {
    r.success = false;
    r.reason = std::move(why);
    r.total_ms = Ms(t0, std::chrono::steady_clock::now());
    return r;
  };
  if (thin.points_mm.size() < o.min_points) {
    return fail(fmt::format("too few points: {} after thinning to {} mm, need {}",
                            thin.points_mm.size(), v, o.min_points));
  }
  if (u.descriptor == Descriptor::kLabelContext && !target_labels) {
    throw InputError(
        "target cloud carries no labels (none, or all 0) but the model was prepared for "
        "label-context descriptors only (use Descriptor::kAuto or kFpfh)");
  }
  if (o.icp_classes == ClassRule::kOn && !(m.labels && target_labels)) {
    throw InputError(
        fmt::format("RegistrationOptions.icp_classes is kOn but the {} cloud carries no labels "
                    "(none, or all 0)",
                    m.labels ? "target" : "model"));
  }
  const bool same_class = u.descriptor == Descriptor::kLabelContext;
  const DescriptorSet& set = same_class ? *m.context : *m.fpfh;
  // Correspondences: each target point to its nearest model point in descriptor space, within
  // its class.
  const Descriptors td = same_class ? LabelContext(thin, mo.feature_radius_mm)
                                    : Fpfh(thin, mo.normal_radius_mm, mo.feature_radius_mm,
                                           u.target_viewpoint, mo.fpfh_colour_weight);
  std::vector<Eigen::Vector3d> cs, ct;  // model and target ends
  cs.reserve(td.kept.size());
  ct.reserve(td.kept.size());
  for (size_t k = 0; k < td.kept.size(); ++k) {
    const uint8_t label = same_class ? LabelOf(thin, td.kept[k]) : 0;
    const auto f = set.features.find(label);
    size_t model_index = 0;
    float d2 = 0;
    if (f == set.features.end() ||
        !f->second.Nearest(td.rows.row(static_cast<Eigen::Index>(k)).data(), &model_index, &d2))
      continue;
    cs.push_back(m.thin.points_mm[model_index].cast<double>());
    ct.push_back(thin.points_mm[td.kept[k]].cast<double>());
  }
  r.correspondences = static_cast<int>(cs.size());
  if (cs.size() < 3)
    return fail(fmt::format("no consensus: {} feature correspondences", cs.size()));

  // RANSAC: three correspondences a hypothesis, prerejected by edge lengths and orientation and
  // ranked by the correspondences it explains; the best few are then checked against the model
  // itself (the share of target points with a model point of their class nearby), which tells a
  // true pose from one that slides along a suture.
  std::mt19937_64 rng(o.ransac.seed);
  std::uniform_int_distribution<size_t> pick(0, cs.size() - 1);
  const double inlier2 = u.inlier_mm * u.inlier_mm;
  const double min_edge = 2 * v;
  const size_t shortlist_size = static_cast<size_t>(o.ransac.shortlist);
  std::vector<std::pair<int, Eigen::Isometry3d>> shortlist;  // (inliers, hypothesis)
  // For the second opinion: as many distinct hypotheses (modes), the best of each cluster, where
  // hypotheses that put a few probe points of the target within the first ICP reach (RMS) of
  // each other share a cluster. Kept apart from the shortlist, which they do not change.
  struct Mode {
    int inliers;
    Eigen::Isometry3d h;
    std::vector<Eigen::Vector3d> probes;  // the probe points in the model frame
  };
  std::vector<Mode> modes;  // best first
  std::vector<Eigen::Vector3d> probes;
  {
    const size_t step = std::max<size_t>(1, thin.points_mm.size() / kProbes);
    for (size_t i = 0; i < thin.points_mm.size(); i += step) {
      probes.push_back(thin.points_mm[i].cast<double>());
    }
  }
  const double cluster2 = reaches.front() * reaches.front() * static_cast<double>(probes.size());
  std::vector<Eigen::Vector3d> q(probes.size());  // scratch: no allocation per hypothesis
  auto add_mode = [&](int inliers, const Eigen::Isometry3d& h) {
    if (modes.size() == shortlist_size && inliers <= modes.back().inliers) return;
    const Eigen::Isometry3d model_from_target = h.inverse();
    for (size_t i = 0; i < probes.size(); ++i) q[i] = model_from_target * probes[i];
    for (size_t k = 0; k < modes.size(); ++k) {
      double sum = 0;
      for (size_t i = 0; i < q.size(); ++i) sum += (q[i] - modes[k].probes[i]).squaredNorm();
      if (sum > cluster2) continue;
      if (inliers <= modes[k].inliers) return;  // its cluster has a better one
      modes.erase(modes.begin() + static_cast<std::ptrdiff_t>(k));
      break;
    }
    if (modes.size() == shortlist_size) modes.pop_back();
    const auto at = std::upper_bound(modes.begin(), modes.end(), inliers,
                                     [](int v, const Mode& e) { return v > e.inliers; });
    modes.insert(at, Mode{inliers, h, q});
  };
  // The draws and their prerejection by edge lengths in draw order (cheap, and the generator's
  // sequence fixes them); the hypotheses and their inlier counts in parallel; the shortlist and
  // the modes again in draw order, so the result does not depend on the thread count.
  struct Draw {
    std::array<size_t, 3> ids;
    Eigen::Isometry3d h;
    int inliers = -1;  // -1: not a hypothesis (non-finite, or out of the orientation bounds)
  };
  // The draws are kept whole: their storage is checked against the memory limit first.
  const double draws_mb = static_cast<double>(o.ransac.iterations) * sizeof(Draw) / 1e6;
  if (const double limit_mb = io::MemoryLimitMb(0); draws_mb > limit_mb) {
    throw InputError(fmt::format(
        "RANSAC with {} iterations (--ransac-iterations) needs about {:.0f} MB for its draws, "
        "above the memory limit of {:.0f} MB",
        o.ransac.iterations, draws_mb, limit_mb));
  }
  std::vector<Draw> draws;
  draws.reserve(static_cast<size_t>(o.ransac.iterations));
  // Three distinct correspondences whose edges are long enough and agree in length.
  auto edges_agree = [&](const std::array<size_t, 3>& ids) {
    if (ids[0] == ids[1] || ids[1] == ids[2] || ids[0] == ids[2]) return false;
    for (int k = 0; k < 3; ++k) {
      const size_t i = ids[k], j = ids[(k + 1) % 3];
      const double ds = (cs[i] - cs[j]).norm(), dt = (ct[i] - ct[j]).norm();
      if (!(ds > min_edge && dt > min_edge &&
            std::min(ds, dt) >= o.ransac.edge_similarity * std::max(ds, dt)))
        return false;
    }
    return true;
  };
  for (int it = 0; it < o.ransac.iterations; ++it) {
    const size_t a = pick(rng), b = pick(rng), c = pick(rng);
    const std::array<size_t, 3> ids = {a, b, c};
    if (edges_agree(ids)) draws.push_back({ids, Eigen::Isometry3d::Identity()});
  }
  tbb::parallel_for(tbb::blocked_range<size_t>(0, draws.size(), 64),
                    [&](const tbb::blocked_range<size_t>& range) {
                      Eigen::Matrix3Xd s3(3, 3), t3(3, 3);
                      for (size_t d = range.begin(); d != range.end(); ++d) {
                        Draw& w = draws[d];
                        for (int k = 0; k < 3; ++k) {
                          s3.col(k) = cs[w.ids[k]];
                          t3.col(k) = ct[w.ids[k]];
                        }
                        w.h = Kabsch(s3, t3);
                        if (!w.h.matrix().allFinite() || !o.constraint.Allows(w.h.linear()))
                          continue;
                        w.inliers = 0;
                        for (size_t i = 0; i < cs.size(); ++i)
                          w.inliers += (w.h * cs[i] - ct[i]).squaredNorm() < inlier2;
                      }
                    });
  for (const Draw& w : draws) {
    if (w.inliers < 0) continue;
    ++r.ransac_iterations;
    if (w.inliers < 3) continue;
    const int inliers = w.inliers;
    const Eigen::Isometry3d& h = w.h;
    if (o.second_opinion) add_mode(inliers, h);
    if (shortlist.size() < shortlist_size || inliers > shortlist.back().first) {
      if (shortlist.size() == shortlist_size) shortlist.pop_back();
      const auto at = std::upper_bound(shortlist.begin(), shortlist.end(), inliers,
                                       [](int v, const auto& e) { return v > e.first; });
      shortlist.insert(at, {inliers, h});
    }
  }
  if (shortlist.empty()) {
    return fail(fmt::format("no consensus: no hypothesis of {} draws{} kept 3 correspondences",
                            o.ransac.iterations,
                            o.constraint.enabled ? " within the orientation bounds" : ""));
  }
  const size_t stride =
      std::max<size_t>(1, thin.points_mm.size() / static_cast<size_t>(o.ransac.verify_samples));
  const float reach2 = static_cast<float>(u.verify_reach_mm * u.verify_reach_mm);
  // Calls visit(d2) for every `every`-th target point with its squared distance to the nearest
  // model point (of its class) after the model is moved by h; infinity without one.
  auto probe = [&](const Eigen::Isometry3d& h, size_t every, auto&& visit) {
    const Eigen::Isometry3d model_from_target = h.inverse();
    for (size_t i = 0; i < thin.points_mm.size(); i += every) {
      float d2 = std::numeric_limits<float>::infinity();
      const auto p = set.positions.find(same_class ? LabelOf(thin, i) : 0);
      if (p != set.positions.end()) {
        const Eigen::Vector3f q =
            (model_from_target * thin.points_mm[i].cast<double>()).cast<float>();
        size_t id = 0;
        float e2 = 0;
        if (p->second.Nearest(q.data(), &id, &e2)) d2 = e2;
      }
      visit(d2);
    }
  };
  // The target points within the verification reach of the model moved by h.
  auto check = [&](const Eigen::Isometry3d& h) {
    int score = 0;
    probe(h, stride, [&](float d2) { score += d2 < reach2; });
    return score;
  };
  // The mean over the target points (every `every`-th) of the squared distance to the model moved
  // by h, each at most cap2: lower fits better, and it still tells apart poses that bring all the
  // points within the cap.
  auto misfit = [&](const Eigen::Isometry3d& h, float cap2, size_t every) {
    double sum = 0;
    size_t n = 0;
    probe(h, every, [&](float d2) {
      sum += std::min(d2, cap2);
      ++n;
    });
    return n == 0 ? static_cast<double>(cap2) : sum / static_cast<double>(n);
  };
  // Checked order: the best first; the next ones are fallbacks if ICP rejects a start.
  std::vector<std::pair<int, size_t>> ranked;  // (-score, shortlist index)
  for (size_t k = 0; k < shortlist.size(); ++k) ranked.emplace_back(-check(shortlist[k].second), k);
  std::stable_sort(ranked.begin(), ranked.end());
  const auto t1 = std::chrono::steady_clock::now();
  r.ransac_ms = Ms(t0, t1);

  // Colored ICP moves the (partial) target onto the (whole) model, coarse to fine, then the
  // region's ICP. A start that ICP turns far away, or out of bounds, or that ends below the
  // fitness or above the RMSE, was wrong: the next checked hypothesis is tried, up to max_starts.
  const io::ColoredCloud fine = VoxelDownsample(target, mo.icp_voxel_mm);
  IcpOptions icp_options = o.icp;
  icp_options.same_class = u.icp_same_class;
  icp_options.geometric_scale_mm = u.icp_geometric_scale_mm;
  struct Refined {
    Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
    double fitness = 0, rmse_mm = 0;
    std::string rejection;  // empty: it passed every gate
    double roi_fitness = -1;
    size_t roi_points = 0;
    bool roi_wide = false;
    bool joined = false;     // it came within agreement_mm of `near` after a stage (and stopped)
    FitQuality quality;      // at the last reach, where it passed the gates
    bool geometric = false;  // its last reach ran again without colour (they did not agree)
    bool out_of_bounds = false;  // rejected for the orientation constraint alone
  };
  // `near` (the second opinion): stop after the stage that brings the pose within agreement_mm
  // of it; the stages are those of RunIcpStages.
  auto refine = [&](const Eigen::Isometry3d& start, const Eigen::Isometry3d* near) {
    Refined out;
    IcpResult icp;
    if (near == nullptr) {
      icp = RunIcpStages(fine, *m.icp, start.inverse(), icp_options, reaches);
    } else {
      icp.target_from_source = start.inverse();
      for (double reach : reaches) {
        const IcpResult stage = RunIcpStages(fine, *m.icp, icp.target_from_source, icp_options,
                                             std::vector<double>{reach});
        icp.iterations += stage.iterations;
        icp.fitness = stage.fitness;
        icp.inlier_rmse_mm = stage.inlier_rmse_mm;
        if (stage.fitness == 0) break;
        icp.target_from_source = stage.target_from_source;
        if (RmsApart(icp.target_from_source.inverse(), *near, fine) <= u.agreement_mm) {
          out.joined = true;
          break;
        }
      }
    }
    // Colours that do not agree at the fit (random, or none) make the photometric term noise that
    // pulls the pose along the shape's weakest direction (a vault: 1 % of the size with random
    // colours): the last reach again, geometry alone.
    std::optional<FitQuality> quality;
    if (!out.joined && icp_options.colored && icp.fitness > 0) {
      quality =
          EvaluateFit(fine, *m.icp, icp.target_from_source, reaches.back(), icp_options.same_class);
      if (quality->colour_agreement < kMinColourAgreement) {
        IcpOptions geometric = icp_options;
        geometric.colored = false;
        const IcpResult g = RunIcpStages(fine, *m.icp, icp.target_from_source, geometric,
                                         std::vector<double>{reaches.back()});
        icp.iterations += g.iterations;
        if (g.fitness > 0) {
          icp.target_from_source = g.target_from_source;
          icp.fitness = g.fitness;
          icp.inlier_rmse_mm = g.inlier_rmse_mm;
          out.geometric = true;
          quality.reset();
        }
      }
    }
    r.icp_iterations += icp.iterations;
    Eigen::Isometry3d model_from_target = icp.target_from_source;
    if (out.joined) {
      out.target_from_source = model_from_target.inverse();
      out.fitness = icp.fitness;
      out.rmse_mm = icp.inlier_rmse_mm;
      return out;
    }
    if (o.roi_radius_mm > 0 && icp.fitness > 0) {
      io::ColoredCloud local;
      const double r2 = o.roi_radius_mm * o.roi_radius_mm;
      for (size_t i = 0; i < fine.points_mm.size(); ++i) {
        if ((model_from_target * fine.points_mm[i].cast<double>() - o.roi_center_mm).squaredNorm() >
            r2)
          continue;
        local.points_mm.push_back(fine.points_mm[i]);
        local.rgb.push_back(fine.rgb[i]);
        if (!fine.labels.empty()) local.labels.push_back(fine.labels[i]);
      }
      if (local.points_mm.size() >= o.min_points) {
        IcpOptions roi_icp = icp_options;
        roi_icp.lambda_geometric = o.roi_lambda_geometric;
        IcpResult l =
            RunIcpStages(local, *m.icp, model_from_target, roi_icp, u.roi_max_correspondence_mm);
        r.icp_iterations += l.iterations;
        if (!u.roi_wide_max_correspondence_mm.empty()) {
          // The same region from a wider first stage: a start far off along the vault (another
          // individual's global compromise) can stop short in a local minimum at the region's
          // own reaches. Both end at the same last reach, so their fitness compares.
          const IcpResult w = RunIcpStages(local, *m.icp, model_from_target, roi_icp,
                                           u.roi_wide_max_correspondence_mm);
          r.icp_iterations += w.iterations;
          out.roi_wide = w.fitness > l.fitness;
          if (out.roi_wide) l = w;
        }
        model_from_target = l.target_from_source;
        out.roi_fitness = l.fitness;
        out.roi_points = local.points_mm.size();
      }
    }
    out.target_from_source = model_from_target.inverse();
    out.fitness = icp.fitness;
    out.rmse_mm = icp.inlier_rmse_mm;
    if (!out.target_from_source.matrix().allFinite()) {
      out.rejection = "divergence: ICP gave a non-finite pose";
      return out;
    }
    const Eigen::Isometry3d step = out.target_from_source * start.inverse();
    const double moved_deg = Eigen::AngleAxisd(step.linear()).angle() * kRadToDeg;
    if (moved_deg > o.max_icp_turn_deg) {
      out.rejection =
          fmt::format("divergence: ICP turned {:.1f} deg away from its start", moved_deg);
    } else if (!o.constraint.Allows(out.target_from_source.linear())) {
      double twist = 0, tilt = 0;
      OrientationConstraint::Decompose(
          out.target_from_source.linear() * o.constraint.nominal.transpose(), &twist, &tilt);
      out.out_of_bounds = true;
      out.rejection = fmt::format(
          "out of the orientation bounds: twist {:.1f} deg, tilt {:.1f} deg from the nominal "
          "rotation (bounds {:g}, {:g})",
          twist, tilt, o.constraint.max_twist_deg, o.constraint.max_tilt_deg);
    } else if (out.fitness < o.min_fitness) {
      out.rejection = fmt::format("no consensus: fitness {:.3f} after ICP, need {:.3f}",
                                  out.fitness, o.min_fitness);
    } else if (out.rmse_mm > u.max_rmse_mm) {
      out.rejection = fmt::format("no consensus: inlier RMSE {:.4g} mm after ICP, need <= {:.4g}",
                                  out.rmse_mm, u.max_rmse_mm);
    } else {
      // The global fit's, before the region's ICP where that ran: it refines locally, and its
      // conditioning and colour agreement are the shape's.
      out.quality = quality ? *quality
                            : EvaluateFit(fine, *m.icp, icp.target_from_source, reaches.back(),
                                          icp_options.same_class);
    }
    return out;
  };
  // Another pose that passed every gate, apart from `a`: fitness first; at comparable fitness the
  // colours, when they agree with one pose clearly better; else as good (ambiguous).
  auto compare = [&](const Refined& a, const Refined& other) {
    if (other.fitness > a.fitness + o.ambiguity_fitness) return SecondOpinion::kBetter;
    if (other.fitness < a.fitness - o.ambiguity_fitness) return SecondOpinion::kWorse;
    const double ca = a.quality.colour_agreement, cb = other.quality.colour_agreement;
    if (std::max(ca, cb) >= kMinColourAgreement && std::abs(ca - cb) >= kColourAgreementMargin)
      return cb > ca ? SecondOpinion::kBetter : SecondOpinion::kWorse;
    return SecondOpinion::kAmbiguous;
  };
  // The result takes a refined start's pose and figures.
  auto adopt = [&](const Refined& x) {
    r.target_from_source = x.target_from_source;
    r.geometric_last_reach = x.geometric;
    r.fitness = x.fitness;
    r.inlier_rmse_mm = x.rmse_mm;
    r.roi_fitness = x.roi_fitness;
    r.roi_points = x.roi_points;
    r.roi_wide = x.roi_wide;
  };
  const size_t starts = std::min(static_cast<size_t>(o.max_starts), ranked.size());
  std::string why;
  size_t accepted = ranked.size();  // index into ranked
  Refined best;
  for (size_t attempt = 0; attempt < starts && accepted == ranked.size(); ++attempt) {
    const auto& [inliers, start] = shortlist[ranked[attempt].second];
    r.ransac_inliers = inliers;
    r.initial_target_from_source = start;
    r.starts_tried = static_cast<int>(attempt + 1);
    best = refine(start, nullptr);
    adopt(best);
    if (best.rejection.empty()) {
      accepted = attempt;
    } else {
      why = best.rejection;
    }
  }
  if (accepted == ranked.size()) {
    r.icp_ms = Ms(t1, std::chrono::steady_clock::now());
    return fail(fmt::format("{} (best {} RANSAC starts tried)", why, starts));
  }

  // The second opinion: the best checked mode apart from the accepted pose, if it explains
  // enough of the target; then the accepted pose's half turns.
  // Judges one rival against `best` (adopting it when better) and records it in r.second_* unless
  // an earlier rival's record says more: ambiguous, then better, worse, rejected, agrees.
  auto weight = [](SecondOpinion s) {
    switch (s) {
      case SecondOpinion::kAmbiguous:
        return 5;
      case SecondOpinion::kBetter:
        return 4;
      case SecondOpinion::kWorse:
        return 3;
      case SecondOpinion::kRejected:
        return 2;
      case SecondOpinion::kAgrees:
        return 1;
      default:
        return 0;
    }
  };
  auto judge = [&](const Refined& other, const Eigen::Isometry3d& start, int inliers,
                   const char* origin) {
    const double apart = RmsApart(other.target_from_source, best.target_from_source, fine);
    SecondOpinion verdict = SecondOpinion::kAgrees;
    if (!other.joined && !other.rejection.empty()) {
      verdict = SecondOpinion::kRejected;
    } else if (!other.joined && apart > u.agreement_mm) {
      verdict = compare(best, other);
    }
    // The other: the rival, or the pose it replaced.
    const Refined second = verdict == SecondOpinion::kBetter ? best : other;
    if (verdict == SecondOpinion::kBetter) {
      r.ransac_inliers = inliers;
      r.initial_target_from_source = start;
      adopt(other);
      best = other;
    }
    if (weight(verdict) < weight(r.second_opinion)) return verdict;
    r.second_opinion = verdict;
    r.second_fitness = second.fitness;
    r.second_inlier_rmse_mm = second.rmse_mm;
    r.second_distance_mm = apart;
    r.second_origin = origin;
    r.second_rejection = verdict == SecondOpinion::kRejected ? other.rejection : "";
    const bool compared = verdict != SecondOpinion::kRejected && verdict != SecondOpinion::kAgrees;
    r.second_colour_agreement = compared ? second.quality.colour_agreement : -1;
    r.second_target_from_source = second.target_from_source;
    return verdict;
  };
  if (o.second_opinion) {
    r.second_opinion = SecondOpinion::kNone;
    std::vector<std::pair<int, size_t>> by_score;  // (-score, mode)
    for (size_t k = 0; k < modes.size(); ++k) by_score.emplace_back(-check(modes[k].h), k);
    std::stable_sort(by_score.begin(), by_score.end());
    const double accepted_score = -ranked[accepted].first;
    // Where geometry alone decides (the colours do not agree at the fit), noisy FPFH can leave
    // RANSAC's best start with a pose that fits much of a vault tilted (21 deg off, fitness
    // 0.6-0.75, the right pose 1.0): then up to kGeometryOnlyRivals modes are refined, whatever
    // their check score, and the best verified one is kept.
    const bool geometry_only = best.quality.colour_agreement < kMinColourAgreement;
    int refined = 0;
    for (const auto& [minus_score, k] : by_score) {
      if (!geometry_only && -minus_score < o.second_opinion_score * accepted_score) break;
      const Eigen::Isometry3d& start = modes[k].h;
      const int inliers = modes[k].inliers;
      if (RmsApart(start, best.target_from_source, fine) <= reaches.front()) continue;
      judge(refine(start, &best.target_from_source), start, inliers, "RANSAC");
      if (!geometry_only || ++refined == kGeometryOnlyRivals ||
          r.second_opinion == SecondOpinion::kAmbiguous)
        break;
    }
    // Half turns: a shape close to symmetric under one (a vault about its dorsal axis, a box, a
    // dome on a plate) fits nearly as well turned, and RANSAC may have drawn only the wrong one.
    // The accepted pose composed with a half turn of the model about each of its principal axes
    // (through its centroid) is checked like a hypothesis, and refined and judged like the second
    // opinion when it scores as well.
    const char* names[3] = {"half turn about the model's least axis",
                            "half turn about the model's middle axis",
                            "half turn about the model's longest axis"};
    // Not where the colours agree closely at the accepted pose (the skull's classes, paint): it
    // is then no half-turned copy of the right pose, whose colours would disagree, and the three
    // ICPs are saved. A render's shading is symmetric with the shape: a flipped dome on its plate
    // still agrees 0.49 (0.64 the right pose).
    const bool settled_by_colour = best.quality.colour_agreement >= kSettledColourAgreement;
    // A half turn that fits better replaces the pose, whose own half turns are then tried from
    // the first axis again (a flipped dome on its plate is the half turn about another axis of
    // RANSAC's poor start; the true pose, its twin under the turn about the dome's axis, shows
    // the result ambiguous): up to kHalfTurnRestarts times.
    int restarts = 0;
    const double step = reaches.front();  // the scan's shifts, and its misfit's cap
    const float coarse2 = static_cast<float>(step * step);
    const int shifts = static_cast<int>(std::min(0.5 * m.long_span_mm / step, 64.0));
    const size_t scan_stride = kHalfTurnScanThinning * stride;
    for (int k = 0; k < 3 && !settled_by_colour && r.second_opinion != SecondOpinion::kAmbiguous;
         ++k) {
      // A part of an elongated shape, turned, can fit best shifted along it (a vault's caudal
      // half on its rostral one, a quarter of the skull's length away), and a vault's dorsal axis
      // leans from its least principal axis by its slope (9 deg): the turn is scanned over axes
      // tilted up to 16 deg and shifts along the longest axis one ICP reach apart; the start of
      // least misfit at that reach is refined when it checks at least half as well as the pose.
      Eigen::Isometry3d start = Eigen::Isometry3d::Identity();
      double start_misfit = std::numeric_limits<double>::infinity();
      for (const double ta : kHalfTurnTiltsDeg) {
        for (const double tb : kHalfTurnTiltsDeg) {
          const Eigen::Vector3d axis =
              Eigen::AngleAxisd(ta * geom::kDegToRad, m.axes.col((k + 1) % 3)) *
              (Eigen::AngleAxisd(tb * geom::kDegToRad, m.axes.col((k + 2) % 3)) * m.axes.col(k));
          Eigen::Isometry3d turn = Eigen::Isometry3d::Identity();  // model frame
          turn.linear() = Eigen::AngleAxisd(std::numbers::pi, axis).matrix();
          turn.translation() = m.centroid - turn.linear() * m.centroid;
          for (int j = -shifts; j <= shifts; ++j) {
            Eigen::Isometry3d shifted = turn;
            shifted.pretranslate(j * step * m.axes.col(2));
            const Eigen::Isometry3d h = best.target_from_source * shifted;
            const double e = misfit(h, coarse2, scan_stride);
            if (e < start_misfit) {
              start = h;
              start_misfit = e;
            }
          }
        }
      }
      if (check(start) < o.second_opinion_score * check(best.target_from_source)) continue;
      const Refined other = refine(start, &best.target_from_source);
      if (other.joined) continue;  // no rival
      // A half turn that ends well but outside the orientation bounds: the constraint settles
      // the symmetry, and the record says so.
      if (other.out_of_bounds && other.fitness >= o.min_fitness) judge(other, start, 0, names[k]);
      if (!other.rejection.empty()) continue;  // no rival
      if (RmsApart(other.target_from_source, best.target_from_source, fine) <= u.agreement_mm)
        continue;
      if (judge(other, start, 0, names[k]) == SecondOpinion::kBetter &&
          restarts++ < kHalfTurnRestarts)
        k = -1;
    }
  }
  r.conditioning = best.quality.conditioning;
  r.colour_agreement = best.quality.colour_agreement;

  // A continuous symmetry (a plane, a sphere): some motion keeps the target on the model, and the
  // colours do not pin it. The other pose is the accepted one moved along it by a tenth of the
  // target's radius.
  if (o.second_opinion && r.second_opinion != SecondOpinion::kAmbiguous &&
      r.conditioning < kMinConditioning && r.colour_agreement < kMinColourAgreement) {
    const FitQuality& q = best.quality;
    // free_motion: (rotation x radius, translation), mm; scaled so that it moves the points at
    // the radius by about a tenth of it.
    const Eigen::Vector3d w = q.free_motion.head<3>() / std::max(q.radius_mm, 1e-12);
    const Eigen::Vector3d t = q.free_motion.tail<3>();
    const double step =
        0.1 * q.radius_mm / std::max(1e-12, q.free_motion.head<3>().norm() + t.norm());
    Eigen::Isometry3d slide = Eigen::Isometry3d::Identity();  // in the model's frame
    if (w.norm() > 0) slide.linear() = Eigen::AngleAxisd(step * w.norm(), w.normalized()).matrix();
    slide.translation() = q.centroid - slide.linear() * q.centroid + step * t;
    r.second_target_from_source = (slide * best.target_from_source.inverse()).inverse();
    r.second_fitness = best.fitness;
    r.second_inlier_rmse_mm = best.rmse_mm;
    r.second_colour_agreement = best.quality.colour_agreement;
    r.second_distance_mm = RmsApart(r.second_target_from_source, best.target_from_source, fine);
    r.second_rejection.clear();
    r.second_origin = "free motion";
    r.second_opinion = SecondOpinion::kAmbiguous;
    r.icp_ms = Ms(t1, std::chrono::steady_clock::now());
    r.ambiguous = true;
    return fail(fmt::format(
        "ambiguous: the geometry leaves the pose free (conditioning {:.2g}, below {:.2g}) and the "
        "colours do not fix it (agreement {:.2f}, below {:.2f})",
        r.conditioning, kMinConditioning, r.colour_agreement, kMinColourAgreement));
  }
  r.icp_ms = Ms(t1, std::chrono::steady_clock::now());
  if (r.second_opinion == SecondOpinion::kAmbiguous) {
    r.ambiguous = true;
    return fail(fmt::format(
        "ambiguous: two poses {:.4g} mm apart (RMS) both verified, with fitness {:.3f} and {:.3f} "
        "(the other from {})",
        r.second_distance_mm, r.fitness, r.second_fitness, r.second_origin));
  }
  r.success = true;
  r.total_ms = Ms(t0, std::chrono::steady_clock::now());
  return r;
}

}  // namespace twin::pipeline
