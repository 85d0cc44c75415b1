// Colored ICP (Park, Zhou and Koltun, ICCV 2017) with the linearisation of Open3D's
// TransformationEstimationForColoredICP; point-to-plane ICP is its lambda = 1 case.
#include "pipeline/registration/icp.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <nanoflann.hpp>
#include <string>
#include <utility>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {
namespace {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;

constexpr uint32_t kNoMatch = std::numeric_limits<uint32_t>::max();
constexpr size_t kMinTargetPoints = 10;
// Fewer radius neighbours than this make the PCA plane unreliable; then the 10 nearest are used.
constexpr size_t kMinNormalNeighbours = 5;
constexpr size_t kFallbackNeighbours = 10;
// Small leaves suit the 1-nearest queries that dominate the run time.
constexpr size_t kLeafSize = 8;
// LDLT pivots below this fraction of the largest mean a direction the data does not constrain
// (e.g. in-plane motion on a plane without colour); double rounding sits near 1e-16.
constexpr double kRankTolerance = 1e-12;
// RMSE changes below this mean nothing for float clouds (they resolve ~1e-6 mm at 10 mm); it lets
// an exact fit, whose RMSE dithers around zero, converge. Above 1e-3 mm RMSE the relative
// threshold is the stricter one.
constexpr double kRmseResolutionMm = 1e-9;

// Each searchable point knows its nearest kRing neighbours: most queries start next to last
// iteration's match and are settled by scanning those instead of descending the tree.
constexpr size_t kRing = 12;

// Mean squared RGB difference of unrelated pairs (channels in [0, 1], summed) below which a cloud
// has no colour to speak of (a spread of about 1 % of the range).
constexpr double kMinColourVariance = 1e-4;

// Source points per block of an ICP evaluation: the unit of work of its threads and of its
// sums' fixed order.
constexpr size_t kBlock = 256;

using Rgb8 = Eigen::Matrix<uint8_t, 3, 1>;

// What the inner loop reads of a target point besides its position.
struct Surfel {
  Eigen::Vector3d n;
  Eigen::Vector3d grad;  // intensity gradient in the tangent plane, 1/mm
  double intensity;
  double ring_r2;  // every point closer than sqrt(ring_r2) is in the ring (or the point itself)
};

// nanoflann reads coordinates through this; the points live in the owning Index and never move.
struct PointsAdaptor {
  const std::vector<Eigen::Vector3d>* points;
  size_t kdtree_get_point_count() const { return points->size(); }
  double kdtree_get_pt(uint32_t i, size_t dim) const { return (*points)[i][dim]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const {
    return false;
  }
};

using KdTree =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, PointsAdaptor>,
                                        PointsAdaptor, 3, uint32_t>;

// One searchable set: the whole target or one class of it. Not movable (the tree refers to the
// adaptor), hence always held by unique_ptr.
struct Index {
  Index(std::vector<Eigen::Vector3d> pts, const std::vector<Surfel>& attributes,
        const std::vector<Rgb8>& colours)
      : points(std::move(pts)),
        adaptor{&points},
        tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize)) {
    // Store the points in tree order so a leaf scan reads contiguous memory; the tree's bounding
    // boxes stay valid because the point set is unchanged.
    const size_t m = points.size();
    std::vector<Eigen::Vector3d> ordered(m);
    surfels.resize(m);
    rgb.resize(m);
    for (size_t i = 0; i < m; ++i) {
      ordered[i] = points[tree.vAcc[i]];
      surfels[i] = attributes[tree.vAcc[i]];
      rgb[i] = colours[tree.vAcc[i]];
    }
    points = std::move(ordered);
    for (uint32_t i = 0; i < m; ++i) tree.vAcc[i] = i;

    const size_t k = std::min(kRing, m - 1);
    ring.assign(m * kRing, kNoMatch);
    std::array<uint32_t, kRing + 1> idx;
    std::array<double, kRing + 1> d2;
    for (uint32_t i = 0; i < m; ++i) {
      const size_t found = tree.knnSearch(points[i].data(), k + 1, idx.data(), d2.data());
      // Sorted by distance: all points closer than the last one found are in the list. With
      // the whole set in the list, no other point exists.
      surfels[i].ring_r2 = (k + 1 == m) ? std::numeric_limits<double>::infinity() : d2[found - 1];
      size_t out = 0;
      for (size_t f = 0; f < found && out < k; ++f) {
        if (idx[f] != i) ring[i * kRing + out++] = idx[f];
      }
    }
  }
  Index(const Index&) = delete;
  Index& operator=(const Index&) = delete;

  std::vector<Eigen::Vector3d> points;
  PointsAdaptor adaptor;
  KdTree tree;
  std::vector<Surfel> surfels;
  std::vector<Rgb8> rgb;       // EvaluateFit's colour agreement (the ICP reads intensity alone)
  std::vector<uint32_t> ring;  // kRing per point, kNoMatch where the set is smaller
};

// nanoflann result set for the single nearest point closer than a bound (squared). Starting with
// a tight bound (last iteration's match) prunes most of the tree.
struct NearestWithin {
  double worst;
  uint32_t index;
  size_t size() const { return index == kNoMatch ? 0 : 1; }
  bool full() const { return true; }
  double worstDist() const { return worst; }
  bool addPoint(double dist, uint32_t i) {
    if (dist < worst) {
      worst = dist;
      index = i;
    }
    return true;
  }
};

// The nearest point of `idx` to q closer than sqrt(max_d2), or none (index kNoMatch); `prev` (or
// kNoMatch) is a point of idx near q to start from: last iteration's match, or the previous
// source point's. Exact either way.
NearestWithin FindNearest(const Index& idx, const Eigen::Vector3d& q, uint32_t prev, double max_d2,
                          const nanoflann::SearchParams& params) {
  NearestWithin nearest{max_d2, kNoMatch};
  if (!q.allFinite()) return nearest;
  if (prev != kNoMatch) {
    const double d2 = (q - idx.points[prev]).squaredNorm();
    // The nearest point lies within d of q, so within 2d of the previous match: if the ring
    // reaches that far, the nearest is the match itself or in its ring.
    if (4 * d2 < idx.surfels[prev].ring_r2) {
      uint32_t best = prev;
      double best_d2 = d2;
      const uint32_t* ring = &idx.ring[size_t(prev) * kRing];
      for (size_t r = 0; r < kRing && ring[r] != kNoMatch; ++r) {
        const double r2 = (q - idx.points[ring[r]]).squaredNorm();
        if (r2 < best_d2) {
          best_d2 = r2;
          best = ring[r];
        }
      }
      if (best_d2 < max_d2) nearest = {best_d2, best};
      return nearest;
    }
    if (d2 < max_d2) nearest = {d2, prev};  // a tight bound prunes most of the tree
  }
  idx.tree.findNeighbors(nearest, q.data(), params);
  return nearest;
}

double Intensity(const Eigen::Matrix<uint8_t, 3, 1>& rgb) {
  return (double(rgb[0]) + double(rgb[1]) + double(rgb[2])) / (3.0 * 255.0);
}

IcpResult Failure(const Eigen::Isometry3d& init) {
  IcpResult r;
  r.target_from_source = init;
  return r;
}

std::string Num(double v) { return fmt::format("{:g}", v); }

}  // namespace

void IcpOptions::Check() const {
  if (!(lambda_geometric >= 0 && lambda_geometric <= 1)) {
    throw InputError("IcpOptions.lambda_geometric must be in [0, 1], got " + Num(lambda_geometric));
  }
  if (!(geometric_scale_mm > 0) || !std::isfinite(geometric_scale_mm)) {
    throw InputError("IcpOptions.geometric_scale_mm must be > 0 and finite, got " +
                     Num(geometric_scale_mm));
  }
  if (!(max_correspondence_mm > 0) || !std::isfinite(max_correspondence_mm)) {
    throw InputError("IcpOptions.max_correspondence_mm must be > 0 and finite, got " +
                     Num(max_correspondence_mm));
  }
  if (max_iterations < 0) {
    throw InputError("IcpOptions.max_iterations must be >= 0, got " +
                     std::to_string(max_iterations));
  }
  if (!std::isfinite(relative_rmse)) {
    throw InputError("IcpOptions.relative_rmse must be finite, got " + Num(relative_rmse));
  }
  if (!std::isfinite(relative_fitness)) {
    throw InputError("IcpOptions.relative_fitness must be finite, got " + Num(relative_fitness));
  }
  if (!std::isfinite(coarse_relative)) {
    throw InputError("IcpOptions.coarse_relative must be finite, got " + Num(coarse_relative));
  }
}

struct IcpTarget::Impl {
  std::vector<Eigen::Vector3d> normals;    // input order, for the accessors
  std::vector<Eigen::Vector3d> gradients;  // input order
  std::unique_ptr<Index> all;
  std::array<std::unique_ptr<Index>, 256> by_label;  // null where the label is absent
  bool has_labels = false;
};

IcpTarget::IcpTarget(const io::ColoredCloud& cloud, double normal_radius_mm,
                     const Eigen::Vector3d& viewpoint, size_t gradient_neighbours)
    : impl_(std::make_unique<Impl>()) {
  const size_t n = cloud.points_mm.size();
  if (n >= kNoMatch) throw InputError("ICP target has too many points: " + std::to_string(n));
  if (n < kMinTargetPoints) {
    throw InputError("ICP target has " + std::to_string(n) + " points; need at least " +
                     std::to_string(kMinTargetPoints));
  }
  if (cloud.rgb.size() != n) {
    throw InputError("ICP target has " + std::to_string(n) + " points but " +
                     std::to_string(cloud.rgb.size()) + " colours");
  }
  if (!cloud.labels.empty() && cloud.labels.size() != n) {
    throw InputError("ICP target has " + std::to_string(n) + " points but " +
                     std::to_string(cloud.labels.size()) + " labels");
  }
  if (!(normal_radius_mm > 0) || !std::isfinite(normal_radius_mm)) {
    throw InputError("ICP normal radius must be positive and finite, got " +
                     std::to_string(normal_radius_mm) + " mm");
  }
  if (gradient_neighbours != 0 && gradient_neighbours < kMinIcpGradientNeighbours) {
    throw InputError(fmt::format("ICP gradient neighbours must be 0 (all) or at least {}, got {}",
                                 kMinIcpGradientNeighbours, gradient_neighbours));
  }
  std::vector<Eigen::Vector3d> points(n);
  std::vector<Surfel> surfels(n);
  for (size_t i = 0; i < n; ++i) {
    if (!cloud.points_mm[i].allFinite()) {
      throw InputError("ICP target point " + std::to_string(i) + " is not finite");
    }
    points[i] = cloud.points_mm[i].cast<double>();
    surfels[i].intensity = Intensity(cloud.rgb[i]);
  }

  // A temporary tree in input order for the neighbourhoods; the searchable ones are reordered.
  const PointsAdaptor adaptor{&points};
  const KdTree tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize));
  const double r2 = normal_radius_mm * normal_radius_mm;
  std::vector<std::pair<uint32_t, double>> in_radius;
  std::array<uint32_t, kFallbackNeighbours> knn_idx;
  std::array<double, kFallbackNeighbours> knn_d2;
  Impl& m = *impl_;
  m.normals.resize(n);
  m.gradients.assign(n, Eigen::Vector3d::Zero());
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector3d& pk = points[k];
    tree.radiusSearch(pk.data(), r2, in_radius, nanoflann::SearchParams(32, 0, false));

    // Normal: least-variance direction of the neighbourhood (includes the point itself).
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    Eigen::Matrix3d second = Eigen::Matrix3d::Zero();
    auto accumulate = [&](uint32_t j) {
      const Eigen::Vector3d d = points[j] - pk;  // relative to pk for numerical accuracy
      mean += d;
      second.noalias() += d * d.transpose();
    };
    size_t count;
    if (in_radius.size() >= kMinNormalNeighbours) {
      for (const auto& [j, d2] : in_radius) accumulate(j);
      count = in_radius.size();
    } else {
      count = tree.knnSearch(pk.data(), kFallbackNeighbours, knn_idx.data(), knn_d2.data());
      for (size_t i = 0; i < count; ++i) accumulate(knn_idx[i]);
    }
    mean /= double(count);
    const Eigen::Matrix3d cov = second / double(count) - mean * mean.transpose();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
    Eigen::Vector3d nk = eig.eigenvectors().col(0);  // eigenvalues ascend
    if (nk.dot(viewpoint - pk) < 0) nk = -nk;
    m.normals[k] = nk;
    surfels[k].n = nk;

    // Gradient (Park et al. eq. 10, as Open3D): the intensity change to each radius neighbour
    // projected into the tangent plane, plus the row (nn - 1) * n^T d = 0 that keeps d tangent.
    // Over the nearest ones only when asked: the gradient is a derivative, and the normal's wider
    // neighbourhood smooths it (Open3D also caps it, at 30).
    if (gradient_neighbours != 0 && in_radius.size() > gradient_neighbours) {
      std::partial_sort(in_radius.begin(), in_radius.begin() + gradient_neighbours, in_radius.end(),
                        [](const auto& a, const auto& b) {
                          return a.second < b.second || (a.second == b.second && a.first < b.first);
                        });
      in_radius.resize(gradient_neighbours);
    }
    const size_t nn = in_radius.size();
    if (nn < kMinIcpGradientNeighbours) continue;
    Eigen::Matrix3d ata = Eigen::Matrix3d::Zero();
    Eigen::Vector3d atb = Eigen::Vector3d::Zero();
    for (const auto& [j, d2] : in_radius) {
      if (j == k) continue;
      const Eigen::Vector3d off = points[j] - pk;
      const Eigen::Vector3d a = off - off.dot(nk) * nk;
      ata.noalias() += a * a.transpose();
      atb += a * (surfels[j].intensity - surfels[k].intensity);
    }
    const double w = double(nn - 1);
    ata.noalias() += (w * w) * nk * nk.transpose();
    const Eigen::Vector3d grad = ata.ldlt().solve(atb);
    if (grad.allFinite()) m.gradients[k] = grad;
  }
  for (size_t k = 0; k < n; ++k) surfels[k].grad = m.gradients[k];

  if (!cloud.labels.empty()) {
    m.has_labels = true;
    std::array<std::vector<Eigen::Vector3d>, 256> class_points;
    std::array<std::vector<Surfel>, 256> class_surfels;
    std::array<std::vector<Rgb8>, 256> class_rgb;
    for (size_t k = 0; k < n; ++k) {
      class_points[cloud.labels[k]].push_back(points[k]);
      class_surfels[cloud.labels[k]].push_back(surfels[k]);
      class_rgb[cloud.labels[k]].push_back(cloud.rgb[k]);
    }
    for (size_t l = 0; l < class_points.size(); ++l) {
      if (class_points[l].empty()) continue;
      m.by_label[l] =
          std::make_unique<Index>(std::move(class_points[l]), class_surfels[l], class_rgb[l]);
    }
  }
  m.all = std::make_unique<Index>(std::move(points), surfels, cloud.rgb);
}

IcpTarget::~IcpTarget() = default;
IcpTarget::IcpTarget(IcpTarget&&) noexcept = default;
IcpTarget& IcpTarget::operator=(IcpTarget&&) noexcept = default;

size_t IcpTarget::size() const { return impl_->normals.size(); }
const std::vector<Eigen::Vector3d>& IcpTarget::normals() const { return impl_->normals; }
const std::vector<Eigen::Vector3d>& IcpTarget::gradients() const { return impl_->gradients; }

namespace {

// The sums of one evaluation: the normal equations, the correspondences and their distances.
struct Evaluation {
  Matrix6d jtj;
  Vector6d jtr;
  size_t count;
  double sum_d2;
  double Fitness(size_t n) const { return double(count) / double(n); }
  double Rmse() const { return count ? std::sqrt(sum_d2 / double(count)) : 0.0; }
};

// What RunIcp's evaluations share: the residuals' weights, the per-source data resolved once (so
// the inner loop only searches and accumulates), the matches carried from one evaluation to the
// next, and the blocks' sums.
struct IcpProblem {
  size_t n = 0;
  double max_d2 = 0;
  double sqrt_geo = 0, sqrt_photo = 0;
  bool photometric = false;
  std::vector<Eigen::Vector3d> src{};
  std::vector<double> src_intensity{};
  std::vector<const Index*> index{};
  std::vector<uint32_t> match{};  // per source point, local to its index
  nanoflann::SearchParams search_params{};
  size_t blocks = 0;
  std::vector<Evaluation> partial{};
};

// Per-source data resolved once, so the inner loop only searches and accumulates.
void ResolveSource(const io::ColoredCloud& source, const IcpTarget::Impl& tgt, bool by_class,
                   IcpProblem& p) {
  const size_t n = p.n;
  p.src.resize(n);
  p.src_intensity.resize(p.photometric ? n : 0);
  p.index.resize(n);
  for (size_t i = 0; i < n; ++i) {
    p.src[i] = source.points_mm[i].cast<double>();
    if (p.photometric) p.src_intensity[i] = Intensity(source.rgb[i]);
    // A class the target lacks has nothing to match.
    p.index[i] = by_class ? tgt.by_label[source.labels[i]].get() : tgt.all.get();
  }
  p.match.assign(n, kNoMatch);
}

// One block of the source's correspondences at `pose` and its share of the normal equations.
void EvaluateBlock(IcpProblem& p, const Eigen::Isometry3d& pose, size_t block) {
  const size_t n = p.n;
  const double max_d2 = p.max_d2, sqrt_geo = p.sqrt_geo, sqrt_photo = p.sqrt_photo;
  const bool photometric = p.photometric;
  const std::vector<Eigen::Vector3d>& src = p.src;
  const std::vector<double>& src_intensity = p.src_intensity;
  const std::vector<const Index*>& index = p.index;
  std::vector<uint32_t>& match = p.match;
  // Sums kept local and written back once.
  Matrix6d jtj = Matrix6d::Zero();
  Vector6d jtr = Vector6d::Zero();
  size_t count = 0;
  double sum_d2 = 0;
  const Eigen::Matrix3d rot = pose.linear();
  const Eigen::Vector3d trans = pose.translation();
  uint32_t hint = kNoMatch;
  const Index* hint_index = nullptr;
  const size_t end = std::min(n, (block + 1) * kBlock);
  for (size_t i = block * kBlock; i < end; ++i) {
    const Index* idx = index[i];
    if (idx == nullptr) continue;
    const Eigen::Vector3d q = rot * src[i] + trans;
    // Start from last iteration's match or, failing that, the previous source point's (sources
    // are usually scanned in spatial order).
    const uint32_t prev = match[i] != kNoMatch ? match[i] : idx == hint_index ? hint : kNoMatch;
    const NearestWithin nearest = FindNearest(*idx, q, prev, max_d2, p.search_params);
    match[i] = nearest.index;
    if (nearest.index == kNoMatch) continue;
    hint = nearest.index;
    hint_index = idx;
    const Surfel& t = idx->surfels[nearest.index];
    ++count;
    sum_d2 += nearest.worst;

    const Eigen::Vector3d diff = q - idx->points[nearest.index];
    const double dist_n = diff.dot(t.n);
    Vector6d jg;
    jg << q.cross(t.n), t.n;
    jg *= sqrt_geo;
    const double r_geo = sqrt_geo * dist_n;
    jtr += jg * r_geo;
    jtj.noalias() += jg * jg.transpose();
    if (!photometric) continue;
    // Intensity the target predicts at q's projection onto its tangent plane, and the
    // derivative of the residual: -(I - n n^T) grad.
    const Eigen::Vector3d tangent = diff - dist_n * t.n;
    const double predicted = t.intensity + t.grad.dot(tangent);
    const Eigen::Vector3d dr = t.n * t.n.dot(t.grad) - t.grad;
    Vector6d jp;
    jp << q.cross(dr), dr;
    jp *= sqrt_photo;
    const double r_photo = sqrt_photo * (src_intensity[i] - predicted);
    jtr += jp * r_photo;
    jtj.noalias() += jp * jp.transpose();
  }
  p.partial[block] = {jtj, jtr, count, sum_d2};
}

// Correspondences at `pose` and the normal equations of the step from there (one pass). The
// source is cut into fixed blocks summed in block order, so the result does not depend on how
// many threads ran them (tbb's partitioner only decides who runs a block).
void Evaluate(IcpProblem& p, const Eigen::Isometry3d& pose, Evaluation& e) {
  tbb::parallel_for(tbb::blocked_range<size_t>(0, p.blocks, 1),
                    [&](const tbb::blocked_range<size_t>& r) {
                      for (size_t b = r.begin(); b != r.end(); ++b) EvaluateBlock(p, pose, b);
                    });
  e = {Matrix6d::Zero(), Vector6d::Zero(), 0, 0};
  for (const Evaluation& part : p.partial) {
    e.jtj += part.jtj;
    e.jtr += part.jtr;
    e.count += part.count;
    e.sum_d2 += part.sum_d2;
  }
}

// The Gauss-Newton step from `pose` by the normal equations of `cur`, into `moved`. False when
// the equations are degenerate or the step is not finite.
bool StepPose(const Evaluation& cur, const Eigen::Isometry3d& pose, Eigen::Isometry3d& moved) {
  const Eigen::LDLT<Matrix6d> ldlt(cur.jtj);
  const Vector6d d = ldlt.vectorD().cwiseAbs();
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive() ||
      !(d.minCoeff() > kRankTolerance * d.maxCoeff())) {
    return false;
  }
  const Vector6d x = ldlt.solve(-cur.jtr);
  if (!x.allFinite()) return false;

  // Small-angle step q' = exp([w]x) q + t, composed on the left like Open3D.
  const Eigen::Vector3d w = x.head<3>();
  const double angle = w.norm();
  Eigen::Isometry3d step = Eigen::Isometry3d::Identity();
  if (angle > 0) step.linear() = Eigen::AngleAxisd(angle, w / angle).toRotationMatrix();
  step.translation() = x.tail<3>();
  moved = step * pose;
  // Re-orthonormalise so rounding does not accumulate over iterations.
  moved.linear() = Eigen::Quaterniond(moved.linear()).normalized().toRotationMatrix();
  return true;
}

}  // namespace

IcpResult RunIcp(const io::ColoredCloud& source, const IcpTarget& target,
                 const Eigen::Isometry3d& init, const IcpOptions& options) {
  options.Check();
  IcpProblem p;
  const size_t n = p.n = source.points_mm.size();
  p.max_d2 = options.max_correspondence_mm * options.max_correspondence_mm;
  // A malformed source is reported as a failed registration, never as an exception.
  if (n < 3 || !init.matrix().allFinite() || (options.colored && source.rgb.size() != n) ||
      (!source.labels.empty() && source.labels.size() != n)) {
    return Failure(init);
  }
  const IcpTarget::Impl& tgt = target.impl();
  const bool by_class = options.same_class && tgt.has_labels && !source.labels.empty();
  const double lambda = options.colored ? options.lambda_geometric : 1.0;
  // Geometric residuals in units of geometric_scale_mm (exactly Park et al.'s at 1).
  p.sqrt_geo = std::sqrt(lambda) / options.geometric_scale_mm;
  p.sqrt_photo = std::sqrt(1.0 - lambda);
  p.photometric = p.sqrt_photo > 0;
  ResolveSource(source, tgt, by_class, p);
  p.blocks = (n + kBlock - 1) / kBlock;
  p.partial.resize(p.blocks);

  IcpResult result;
  result.target_from_source = init;
  Evaluation cur;
  Evaluate(p, init, cur);
  if (cur.count == 0) return Failure(init);
  result.fitness = cur.Fitness(n);
  result.inlier_rmse_mm = cur.Rmse();

  Evaluation next;
  Eigen::Isometry3d pose = init;
  for (int it = 0; it < options.max_iterations; ++it) {
    Eigen::Isometry3d moved;
    // Degenerate: keep the current estimate, not converged.
    if (!StepPose(cur, pose, moved)) return result;
    Evaluate(p, moved, next);
    if (next.count == 0) return result;  // stepped off the target: keep the last good pose
    pose = moved;
    const double prev_fitness = cur.Fitness(n), prev_rmse = cur.Rmse();
    std::swap(cur, next);
    result.target_from_source = pose;
    result.fitness = cur.Fitness(n);
    result.inlier_rmse_mm = cur.Rmse();
    result.iterations = it + 1;
    const double d_fitness = std::abs(result.fitness - prev_fitness);
    const double d_rmse = std::abs(result.inlier_rmse_mm - prev_rmse);
    if (d_fitness <= options.relative_fitness * prev_fitness &&
        (d_rmse <= options.relative_rmse * prev_rmse || d_rmse < kRmseResolutionMm)) {
      result.converged = true;
      break;
    }
  }
  return result;
}

FitQuality EvaluateFit(const io::ColoredCloud& source, const IcpTarget& target,
                       const Eigen::Isometry3d& pose, double reach_mm, bool same_class) {
  FitQuality f;
  const size_t n = source.points_mm.size();
  if (n == 0 || source.rgb.size() != n || !pose.matrix().allFinite() || !(reach_mm > 0)) return f;
  const IcpTarget::Impl& tgt = target.impl();
  const bool by_class = same_class && tgt.has_labels && source.labels.size() == n;
  const double max_d2 = reach_mm * reach_mm;
  struct Pair {
    const Index* index = nullptr;
    uint32_t match = kNoMatch;
    double d2 = 0;
  };
  std::vector<Pair> pairs(n);
  std::vector<Eigen::Vector3d> moved(n);
  // Fixed blocks, each search starting from the previous point's match, sums in order afterwards:
  // the same figures for any thread count.
  const size_t blocks = (n + kBlock - 1) / kBlock;
  tbb::parallel_for(
      tbb::blocked_range<size_t>(0, blocks, 1), [&](const tbb::blocked_range<size_t>& r) {
        const nanoflann::SearchParams params;
        for (size_t b = r.begin(); b != r.end(); ++b) {
          uint32_t hint = kNoMatch;
          const Index* hint_index = nullptr;
          for (size_t i = b * kBlock; i < std::min(n, (b + 1) * kBlock); ++i) {
            const Index* idx = by_class ? tgt.by_label[source.labels[i]].get() : tgt.all.get();
            moved[i] = pose * source.points_mm[i].cast<double>();
            if (idx == nullptr) continue;
            const NearestWithin nearest =
                FindNearest(*idx, moved[i], idx == hint_index ? hint : kNoMatch, max_d2, params);
            pairs[i] = {idx, nearest.index, nearest.worst};
            if (nearest.index == kNoMatch) continue;
            hint = nearest.index;
            hint_index = idx;
          }
        }
      });
  std::vector<size_t> used;
  double sum_d2 = 0;
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < n; ++i) {
    if (pairs[i].match == kNoMatch) continue;
    used.push_back(i);
    sum_d2 += pairs[i].d2;
    centroid += moved[i];
  }
  if (used.empty()) return f;
  const double m = static_cast<double>(used.size());
  f.fitness = m / static_cast<double>(n);
  f.rmse_mm = std::sqrt(sum_d2 / m);
  centroid /= m;
  double r2 = 0;
  for (size_t i : used) r2 += (moved[i] - centroid).squaredNorm();
  f.centroid = centroid;
  f.radius_mm = std::sqrt(r2 / m);
  const double radius = f.radius_mm > 0 ? f.radius_mm : 1;
  Matrix6d info = Matrix6d::Zero();
  // Colour sums, in RGB (label colours are of equal intensity but not hue): the pairs' squared
  // differences, and the moments that give the mean squared difference of unrelated pairs
  // (independent draws: var s + var t + (mean s - mean t)^2, per channel).
  double matched = 0;
  Eigen::Vector3d s1 = Eigen::Vector3d::Zero(), s2 = s1, t1 = s1, t2 = s1;
  for (size_t i : used) {
    const Surfel& t = pairs[i].index->surfels[pairs[i].match];
    Vector6d j;
    j << (moved[i] - centroid).cross(t.n) / radius, t.n;
    info.noalias() += j * j.transpose();
    const Eigen::Vector3d s = source.rgb[i].cast<double>() / 255.0;
    const Eigen::Vector3d c = pairs[i].index->rgb[pairs[i].match].cast<double>() / 255.0;
    matched += (s - c).squaredNorm();
    s1 += s;
    s2 += s.cwiseProduct(s);
    t1 += c;
    t2 += c.cwiseProduct(c);
  }
  s1 /= m, s2 /= m, t1 /= m, t2 /= m;
  const double unrelated =
      ((s2 - s1.cwiseProduct(s1)) + (t2 - t1.cwiseProduct(t1)) + (s1 - t1).cwiseAbs2()).sum();
  const Eigen::SelfAdjointEigenSolver<Matrix6d> eig(info / m);
  const double top = eig.eigenvalues()(5);
  f.conditioning = top > 0 ? std::max(0.0, eig.eigenvalues()(0)) / top : 0;
  f.free_motion = eig.eigenvectors().col(0);
  // Unrelated pairs that barely differ (one colour everywhere) say nothing either way.
  f.colour_agreement = unrelated > kMinColourVariance ? 1 - (matched / m) / unrelated : 0;
  return f;
}

IcpResult RunIcpStages(const io::ColoredCloud& source, const IcpTarget& target,
                       const Eigen::Isometry3d& init, IcpOptions options,
                       const std::vector<double>& reaches_mm) {
  for (double reach : reaches_mm) {
    if (!(reach > 0) || !std::isfinite(reach))
      throw InputError("ICP reach must be > 0 and finite, got " + Num(reach) + " mm");
  }
  IcpResult out;
  out.target_from_source = init;
  int iterations = 0;
  const double fine_rmse = options.relative_rmse, fine_fitness = options.relative_fitness;
  for (size_t k = 0; k < reaches_mm.size(); ++k) {
    options.max_correspondence_mm = reaches_mm[k];
    const bool coarse = k + 1 < reaches_mm.size() && options.coarse_relative >= 0;
    options.relative_rmse = coarse ? std::max(fine_rmse, options.coarse_relative) : fine_rmse;
    options.relative_fitness =
        coarse ? std::max(fine_fitness, options.coarse_relative) : fine_fitness;
    const IcpResult stage = RunIcp(source, target, out.target_from_source, options);
    iterations += stage.iterations;
    out.fitness = stage.fitness;
    out.inlier_rmse_mm = stage.inlier_rmse_mm;
    out.converged = stage.converged;
    if (stage.fitness == 0) break;
    out.target_from_source = stage.target_from_source;
  }
  out.iterations = iterations;
  return out;
}

}  // namespace twin::pipeline
