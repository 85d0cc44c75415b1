// The prepared model (PreparedModel), the voxel grid (VoxelDownsample), the options' checks and
// names: what a registration run (register.cpp) starts from. No PCL here: its features are in
// descriptors.cpp.
#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <nanoflann.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/registration/descriptors.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/registration/register_internal.hpp"

namespace twin::pipeline {
namespace {

using geom::kRadToDeg;
using registration_detail::BuildSet;
using registration_detail::CheckFinite;
using registration_detail::DescriptorSet;
using registration_detail::Fpfh;
using registration_detail::IndexedSet;
using registration_detail::LabelContext;

// Derived lengths (register.hpp, "Scale"): the RANSAC grid v from the model, the rest multiples
// of v, most in the ratios of the skull's settings (v = 0.2 mm; its values in the comments), the
// feature radius chosen on the generality test's objects (test_register_generality.cpp). Those
// a run derives (the ICP reaches, the inlier distance, the geometric scale): register.cpp.
constexpr double kVoxelsAcross = 70;          // v >= extent / this
constexpr double kVoxelsPerSpacing = 2;       // v >= this x median point spacing
constexpr double kNormalRadiusVoxels = 3;     // 0.6 mm
constexpr double kFeatureRadiusVoxels = 5;    // the skull's 1.5 mm is 7.5 v
constexpr double kIcpVoxelVoxels = 0.35;      // the skull's 0.1 mm is 0.5 v
constexpr double kIcpNormalRadiusVoxels = 2;  // 0.4 mm
constexpr int kIcpGradientNeighbours = 16;    // nearest points of a colour gradient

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

namespace registration_detail {

void CheckFinite(const io::ColoredCloud& c, const char* what) {
  if (c.rgb.size() != c.points_mm.size() ||
      (!c.labels.empty() && c.labels.size() != c.points_mm.size()))
    throw InputError(fmt::format("{}: point, colour and label counts differ", what));
  for (const Eigen::Vector3f& p : c.points_mm) {
    if (!p.allFinite()) throw InputError(fmt::format("{}: a point is not finite", what));
  }
}

}  // namespace registration_detail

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

PreparedModel::PreparedModel(const io::ColoredCloud& source, const ModelOptions& given)
    : impl_(std::make_unique<Impl>()) {
  given.Check();
  CheckFinite(source, "model cloud");
  if (source.points_mm.size() < 10)
    throw InputError(
        fmt::format("model cloud has {} points; need at least 10", source.points_mm.size()));
  Impl& m = *impl_;
  m.given = given;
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
const ModelOptions& PreparedModel::given() const { return impl_->given; }

}  // namespace twin::pipeline
