// PCL stays inside this file (normals, FPFH, feature k-d trees, PLY reading).
#include "pipeline/registration/register.hpp"

#include <pcl/PCLPointCloud2.h>
#include <pcl/console/print.h>
#include <pcl/features/fpfh.h>
#include <pcl/features/normal_3d.h>
#include <pcl/io/ply_io.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <nanoflann.hpp>
#include <numbers>
#include <random>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::pipeline {
namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;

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

uint8_t LabelOf(const io::ColoredCloud& c, size_t i) { return c.labels.empty() ? 0 : c.labels[i]; }

using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Tree = nanoflann::KDTreeEigenMatrixAdaptor<RowMatrixXf>;

// A k-d tree with the matrix it indexes (nanoflann keeps a reference).
struct IndexedSet {
  RowMatrixXf rows;
  std::vector<size_t> ids;  // what each row stands for
  std::unique_ptr<Tree> tree;
  void Build() {
    tree = std::make_unique<Tree>(rows.cols(), std::cref(rows), 10);
    tree->index->buildIndex();
  }
  // Nearest row; false when empty.
  bool Nearest(const float* q, size_t* id, float* d2) const {
    if (ids.empty()) return false;
    size_t row = 0;
    nanoflann::KNNResultSet<float> rs(1);
    rs.init(&row, d2);
    tree->index->findNeighbors(rs, q, nanoflann::SearchParams(32));
    *id = ids[row];
    return true;
  }
};

// Descriptors of a thinned cloud; points whose descriptor could not be computed (too few
// neighbours) are left out of `kept`.
struct Descriptors {
  std::vector<size_t> kept;  // indices into the thinned cloud
  RowMatrixXf rows;          // one descriptor per kept point
};

// FPFH (PCL) on normals towards `viewpoint`: geometry alone.
Descriptors Fpfh(const io::ColoredCloud& c, const RansacOptions& o,
                 const Eigen::Vector3d& viewpoint) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr xyz(new pcl::PointCloud<pcl::PointXYZ>);
  xyz->reserve(c.points_mm.size());
  for (const Eigen::Vector3f& p : c.points_mm) xyz->emplace_back(p.x(), p.y(), p.z());
  auto tree = std::make_shared<pcl::search::KdTree<pcl::PointXYZ>>();
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setInputCloud(xyz);
  ne.setSearchMethod(tree);
  ne.setRadiusSearch(o.normal_radius_mm);
  ne.setViewPoint(static_cast<float>(viewpoint.x()), static_cast<float>(viewpoint.y()),
                  static_cast<float>(viewpoint.z()));
  ne.compute(*normals);
  // FPFH needs finite normals everywhere in the support: drop the others first.
  pcl::PointCloud<pcl::PointXYZ>::Ptr good(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::PointCloud<pcl::Normal>::Ptr good_n(new pcl::PointCloud<pcl::Normal>);
  std::vector<size_t> idx;
  for (size_t i = 0; i < xyz->size(); ++i) {
    const pcl::Normal& n = (*normals)[i];
    if (std::isfinite(n.normal_x) && std::isfinite(n.normal_y) && std::isfinite(n.normal_z)) {
      good->push_back((*xyz)[i]);
      good_n->push_back(n);
      idx.push_back(i);
    }
  }
  Descriptors d;
  if (good->size() < 3) return d;
  pcl::FPFHEstimation<pcl::PointXYZ, pcl::Normal, pcl::FPFHSignature33> fe;
  fe.setInputCloud(good);
  fe.setInputNormals(good_n);
  fe.setSearchMethod(std::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
  fe.setRadiusSearch(o.feature_radius_mm);
  pcl::PointCloud<pcl::FPFHSignature33> all;
  fe.compute(all);
  std::vector<size_t> ok;
  for (size_t i = 0; i < all.size(); ++i) {
    const float* h = all[i].histogram;
    if (std::all_of(h, h + 33, [](float v) { return std::isfinite(v); })) ok.push_back(i);
  }
  d.rows.resize(static_cast<Eigen::Index>(ok.size()), 33);
  for (size_t k = 0; k < ok.size(); ++k) {
    d.kept.push_back(idx[ok[k]]);
    for (int j = 0; j < 33; ++j) d.rows(static_cast<Eigen::Index>(k), j) = all[ok[k]].histogram[j];
  }
  return d;
}

// Label context: the share of each class among the neighbours in three shells (a quarter, half
// and all of the feature radius). Suture crossings such as bregma and lambda get descriptors no
// other place has, which geometry on a smooth vault cannot give.
constexpr int kContextClasses = 8;  // ids >= 7 share the last bin
constexpr int kShells = 3;
Descriptors LabelContext(const io::ColoredCloud& c, const RansacOptions& o) {
  IndexedSet pts;
  pts.rows.resize(static_cast<Eigen::Index>(c.points_mm.size()), 3);
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    pts.rows.row(static_cast<Eigen::Index>(i)) = c.points_mm[i].transpose();
    pts.ids.push_back(i);
  }
  pts.Build();
  const float r = static_cast<float>(o.feature_radius_mm);
  const float shell2[kShells] = {r * r / 16, r * r / 4, r * r};
  Descriptors d;
  d.rows.setZero(static_cast<Eigen::Index>(c.points_mm.size()), kShells * kContextClasses);
  std::vector<std::pair<Eigen::Index, float>> hits;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    hits.clear();
    pts.tree->index->radiusSearch(c.points_mm[i].data(), shell2[kShells - 1], hits,
                                  nanoflann::SearchParams(32, 0, false));
    if (hits.size() < 4) continue;
    int count[kShells] = {};
    Eigen::Matrix<float, 1, kShells* kContextClasses> h =
        Eigen::Matrix<float, 1, kShells * kContextClasses>::Zero();
    for (const auto& [j, dist2] : hits) {
      const int cls = std::min<int>(LabelOf(c, static_cast<size_t>(j)), kContextClasses - 1);
      for (int s = 0; s < kShells; ++s) {
        if (dist2 <= shell2[s]) {
          h[s * kContextClasses + cls] += 1;
          ++count[s];
        }
      }
    }
    for (int s = 0; s < kShells; ++s) {
      if (count[s] > 0) h.segment<kContextClasses>(s * kContextClasses) /= count[s];
    }
    d.rows.row(static_cast<Eigen::Index>(d.kept.size())) = h;
    d.kept.push_back(i);
  }
  d.rows.conservativeResize(static_cast<Eigen::Index>(d.kept.size()), Eigen::NoChange);
  return d;
}

Descriptors Describe(const io::ColoredCloud& c, const RansacOptions& o,
                     const Eigen::Vector3d& viewpoint) {
  return o.same_class ? LabelContext(c, o) : Fpfh(c, o, viewpoint);
}

Eigen::Isometry3d Kabsch(const Eigen::Matrix3Xd& src, const Eigen::Matrix3Xd& dst) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.matrix() = Eigen::umeyama(src, dst, false);
  return t;
}

}  // namespace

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
  io::ColoredCloud thin;                    // RANSAC grid
  std::map<uint8_t, IndexedSet> features;   // per class (one class 0 without same_class)
  std::map<uint8_t, IndexedSet> positions;  // 3-D, per class likewise: hypothesis checks
  std::unique_ptr<IcpTarget> icp;
  RegistrationOptions options;  // what the structures above were built with
};

PreparedModel::PreparedModel(const io::ColoredCloud& source, const RegistrationOptions& o)
    : impl_(std::make_unique<Impl>()) {
  CheckFinite(source, "model cloud");
  if (source.points_mm.size() < 10)
    throw InputError(
        fmt::format("model cloud has {} points; need at least 10", source.points_mm.size()));
  pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);  // library code does not print
  Impl& m = *impl_;
  m.options = o;
  m.thin = VoxelDownsample(source, o.ransac.voxel_mm);
  const Descriptors d = Describe(m.thin, o.ransac, o.source_viewpoint);
  std::map<uint8_t, std::vector<size_t>> rows_of;  // class -> rows of d
  for (size_t k = 0; k < d.kept.size(); ++k) {
    rows_of[o.ransac.same_class ? LabelOf(m.thin, d.kept[k]) : 0].push_back(k);
  }
  for (const auto& [label, rows] : rows_of) {
    IndexedSet& f = m.features[label];
    f.rows.resize(static_cast<Eigen::Index>(rows.size()), d.rows.cols());
    for (size_t k = 0; k < rows.size(); ++k) {
      f.rows.row(static_cast<Eigen::Index>(k)) = d.rows.row(static_cast<Eigen::Index>(rows[k]));
      f.ids.push_back(d.kept[rows[k]]);
    }
    f.Build();
  }
  std::map<uint8_t, std::vector<size_t>> members;
  for (size_t i = 0; i < m.thin.points_mm.size(); ++i) {
    members[o.ransac.same_class ? LabelOf(m.thin, i) : 0].push_back(i);
  }
  for (const auto& [label, ids] : members) {
    IndexedSet& p = m.positions[label];
    p.rows.resize(static_cast<Eigen::Index>(ids.size()), 3);
    for (size_t k = 0; k < ids.size(); ++k) {
      p.rows.row(static_cast<Eigen::Index>(k)) = m.thin.points_mm[ids[k]].transpose();
    }
    p.ids = ids;
    p.Build();
  }
  const io::ColoredCloud fine = VoxelDownsample(source, o.icp_voxel_mm);
  m.icp = std::make_unique<IcpTarget>(fine, o.icp_normal_radius_mm, o.source_viewpoint);
}

PreparedModel::~PreparedModel() = default;
PreparedModel::PreparedModel(PreparedModel&&) noexcept = default;

RegistrationResult Register(const PreparedModel& model, const io::ColoredCloud& target,
                            const RegistrationOptions& o) {
  const auto t0 = std::chrono::steady_clock::now();
  CheckFinite(target, "target cloud");
  const PreparedModel::Impl& m = model.impl();
  // The model's descriptors, trees and grids follow the options it was prepared with.
  const RegistrationOptions& p = m.options;
  if (p.ransac.same_class != o.ransac.same_class || p.ransac.voxel_mm != o.ransac.voxel_mm ||
      p.ransac.feature_radius_mm != o.ransac.feature_radius_mm ||
      p.ransac.normal_radius_mm != o.ransac.normal_radius_mm || p.icp_voxel_mm != o.icp_voxel_mm ||
      p.icp_normal_radius_mm != o.icp_normal_radius_mm || p.icp.same_class != o.icp.same_class ||
      p.source_viewpoint != o.source_viewpoint) {
    throw InputError("registration options differ from those the model was prepared with");
  }
  RegistrationResult r;
  r.source_points = m.thin.points_mm.size();
  const io::ColoredCloud thin =
      target.points_mm.empty() ? io::ColoredCloud{} : VoxelDownsample(target, o.ransac.voxel_mm);
  r.target_points = thin.points_mm.size();
  auto fail = [&](std::string why) {
    r.success = false;
    r.reason = std::move(why);
    r.total_ms = Ms(t0, std::chrono::steady_clock::now());
    return r;
  };
  if (thin.points_mm.size() < o.min_points) {
    return fail(fmt::format("too few points: {} after thinning to {} mm, need {}",
                            thin.points_mm.size(), o.ransac.voxel_mm, o.min_points));
  }
  // Correspondences: each target point to its nearest model point in descriptor space, within
  // its class.
  const Descriptors td = Describe(thin, o.ransac, o.target_viewpoint);
  std::vector<Eigen::Vector3d> cs, ct;  // model and target ends
  cs.reserve(td.kept.size());
  ct.reserve(td.kept.size());
  for (size_t k = 0; k < td.kept.size(); ++k) {
    const uint8_t label = o.ransac.same_class ? LabelOf(thin, td.kept[k]) : 0;
    const auto f = m.features.find(label);
    size_t model_index = 0;
    float d2 = 0;
    if (f == m.features.end() ||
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
  const double inlier2 = o.ransac.inlier_mm * o.ransac.inlier_mm;
  const double min_edge = 2 * o.ransac.voxel_mm;
  constexpr size_t kShortlist = 16;
  std::vector<std::pair<int, Eigen::Isometry3d>> shortlist;  // (inliers, hypothesis)
  Eigen::Matrix3Xd s3(3, 3), t3(3, 3);
  for (int it = 0; it < o.ransac.iterations; ++it) {
    const size_t a = pick(rng), b = pick(rng), c = pick(rng);
    if (a == b || b == c || a == c) continue;
    const size_t ids[3] = {a, b, c};
    bool ok = true;
    for (int k = 0; k < 3 && ok; ++k) {
      const size_t i = ids[k], j = ids[(k + 1) % 3];
      const double ds = (cs[i] - cs[j]).norm(), dt = (ct[i] - ct[j]).norm();
      ok = ds > min_edge && dt > min_edge &&
           std::min(ds, dt) >= o.ransac.edge_similarity * std::max(ds, dt);
    }
    if (!ok) continue;
    for (int k = 0; k < 3; ++k) {
      s3.col(k) = cs[ids[k]];
      t3.col(k) = ct[ids[k]];
    }
    const Eigen::Isometry3d h = Kabsch(s3, t3);
    if (!h.matrix().allFinite() || !o.ransac.constraint.Allows(h.linear())) continue;
    ++r.ransac_iterations;
    int inliers = 0;
    for (size_t i = 0; i < cs.size(); ++i) inliers += (h * cs[i] - ct[i]).squaredNorm() < inlier2;
    if (inliers < 3) continue;
    if (shortlist.size() < kShortlist || inliers > shortlist.back().first) {
      if (shortlist.size() == kShortlist) shortlist.pop_back();
      const auto at = std::upper_bound(shortlist.begin(), shortlist.end(), inliers,
                                       [](int v, const auto& e) { return v > e.first; });
      shortlist.insert(at, {inliers, h});
    }
  }
  if (shortlist.empty()) {
    return fail(fmt::format("no consensus: no hypothesis of {} draws{} kept 3 correspondences",
                            o.ransac.iterations,
                            o.ransac.constraint.enabled ? " within the orientation bounds" : ""));
  }
  const size_t stride = std::max<size_t>(1, thin.points_mm.size() / 400);
  const float reach2 = static_cast<float>(4 * inlier2);
  // Verified order: the best first; the next ones are fallbacks if ICP rejects a start.
  std::vector<std::pair<int, size_t>> ranked;  // (-score, shortlist index)
  for (size_t k = 0; k < shortlist.size(); ++k) {
    const Eigen::Isometry3d model_from_target = shortlist[k].second.inverse();
    int score = 0;
    for (size_t i = 0; i < thin.points_mm.size(); i += stride) {
      const auto p = m.positions.find(o.ransac.same_class ? LabelOf(thin, i) : 0);
      if (p == m.positions.end()) continue;
      const Eigen::Vector3f q =
          (model_from_target * thin.points_mm[i].cast<double>()).cast<float>();
      size_t id = 0;
      float d2 = 0;
      score += p->second.Nearest(q.data(), &id, &d2) && d2 < reach2;
    }
    ranked.emplace_back(-score, k);
  }
  std::stable_sort(ranked.begin(), ranked.end());
  const auto t1 = std::chrono::steady_clock::now();
  r.ransac_ms = Ms(t0, t1);

  // Colored ICP moves the (partial) reconstruction onto the (whole) model, coarse to fine. A
  // start that ICP turns far away, or out of bounds, or that ends below the fitness, was wrong:
  // the next verified hypothesis is tried, up to kStarts.
  constexpr size_t kStarts = 3;
  const io::ColoredCloud fine = VoxelDownsample(target, o.icp_voxel_mm);
  std::string why;
  bool accepted = false;
  for (size_t attempt = 0; attempt < std::min(kStarts, ranked.size()) && !accepted; ++attempt) {
    const Eigen::Isometry3d best = shortlist[ranked[attempt].second].second;
    r.ransac_inliers = shortlist[ranked[attempt].second].first;
    r.initial_target_from_source = best;
    const IcpResult icp =
        RunIcpStages(fine, *m.icp, best.inverse(), o.icp, o.icp_max_correspondence_mm);
    r.icp_iterations += icp.iterations;
    Eigen::Isometry3d model_from_target = icp.target_from_source;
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
        IcpOptions io = o.icp;
        io.lambda_geometric = o.roi_lambda_geometric;
        const IcpResult l = RunIcpStages(local, *m.icp, model_from_target, io, {0.3, 0.15});
        r.icp_iterations += l.iterations;
        model_from_target = l.target_from_source;
      }
    }
    r.target_from_source = model_from_target.inverse();
    r.fitness = icp.fitness;
    r.inlier_rmse_mm = icp.inlier_rmse_mm;
    if (!r.target_from_source.matrix().allFinite()) {
      why = "divergence: ICP gave a non-finite pose";
      continue;
    }
    const Eigen::Isometry3d step = r.target_from_source * best.inverse();
    const double moved_deg = Eigen::AngleAxisd(step.linear()).angle() * kRadToDeg;
    if (moved_deg > o.max_icp_turn_deg ||
        !o.ransac.constraint.Allows(r.target_from_source.linear())) {
      why = fmt::format("divergence: ICP turned {:.1f} deg away from the RANSAC start{}", moved_deg,
                        o.ransac.constraint.enabled ? " or out of the orientation bounds" : "");
      continue;
    }
    if (r.fitness < o.min_fitness) {
      why = fmt::format("no consensus: fitness {:.3f} after ICP, need {:.3f}", r.fitness,
                        o.min_fitness);
      continue;
    }
    r.starts_tried = static_cast<int>(attempt + 1);
    accepted = true;
  }
  r.icp_ms = Ms(t1, std::chrono::steady_clock::now());
  if (!accepted) {
    return fail(
        fmt::format("{} (best {} RANSAC starts tried)", why, std::min(kStarts, ranked.size())));
  }
  r.success = true;
  r.total_ms = Ms(t0, std::chrono::steady_clock::now());
  return r;
}

io::ColoredCloud ReadPly(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    throw InputError(fmt::format("'{}': no such file", path.string()));
  pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);
  pcl::PCLPointCloud2 blob;
  pcl::PLYReader reader;
  if (reader.read(path.string(), blob) < 0 || (blob.data.empty() && blob.width * blob.height > 0))
    throw InputError(fmt::format("'{}': not a readable PLY point cloud", path.string()));
  const pcl::PCLPointField* f[7] = {};  // x y z rgb label red green blue
  const pcl::PCLPointField *red = nullptr, *green = nullptr, *blue = nullptr;
  for (const pcl::PCLPointField& field : blob.fields) {
    if (field.name == "x") f[0] = &field;
    if (field.name == "y") f[1] = &field;
    if (field.name == "z") f[2] = &field;
    if (field.name == "rgb" || field.name == "rgba") f[3] = &field;
    if (field.name == "label") f[4] = &field;
    if (field.name == "red") red = &field;
    if (field.name == "green") green = &field;
    if (field.name == "blue") blue = &field;
  }
  if (!f[0] || !f[1] || !f[2])
    throw InputError(fmt::format("'{}': the PLY has no x, y, z vertex properties", path.string()));
  auto value = [&](const pcl::PCLPointField& field, const uint8_t* p) -> double {
    p += field.offset;
    switch (field.datatype) {
      case pcl::PCLPointField::INT8:
        return *reinterpret_cast<const int8_t*>(p);
      case pcl::PCLPointField::UINT8:
        return *p;
      case pcl::PCLPointField::INT16: {
        int16_t v;
        std::memcpy(&v, p, 2);
        return v;
      }
      case pcl::PCLPointField::UINT16: {
        uint16_t v;
        std::memcpy(&v, p, 2);
        return v;
      }
      case pcl::PCLPointField::INT32: {
        int32_t v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::UINT32: {
        uint32_t v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::FLOAT32: {
        float v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::FLOAT64: {
        double v;
        std::memcpy(&v, p, 8);
        return v;
      }
      default:
        return std::numeric_limits<double>::quiet_NaN();
    }
  };
  const size_t n = static_cast<size_t>(blob.width) * blob.height;
  io::ColoredCloud c;
  c.points_mm.reserve(n);
  c.rgb.reserve(n);
  for (size_t i = 0; i < n; ++i) {
    const uint8_t* p = blob.data.data() + i * blob.point_step;
    const Eigen::Vector3f x(static_cast<float>(value(*f[0], p)),
                            static_cast<float>(value(*f[1], p)),
                            static_cast<float>(value(*f[2], p)));
    if (!x.allFinite()) {  // PCL's NaN points are no points; an unreadable type is an error
      if (f[0]->datatype > pcl::PCLPointField::FLOAT64 || f[0]->datatype < 1)
        throw InputError(fmt::format("'{}': x has an unsupported type", path.string()));
      continue;
    }
    c.points_mm.push_back(x);
    Eigen::Matrix<uint8_t, 3, 1> rgb(128, 128, 128);
    if (f[3] != nullptr) {
      uint32_t v;
      std::memcpy(&v, p + f[3]->offset, 4);
      rgb = {static_cast<uint8_t>(v >> 16), static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v)};
    } else if (red && green && blue) {
      // Integer colours are 0..255; float colours 0..1 (as Open3D and MeshLab write them).
      for (int k = 0; k < 3; ++k) {
        const pcl::PCLPointField& field = *(k == 0 ? red : k == 1 ? green : blue);
        double v = value(field, p);
        if (field.datatype == pcl::PCLPointField::FLOAT32 ||
            field.datatype == pcl::PCLPointField::FLOAT64)
          v *= 255;
        if (!(v >= -0.5 && v <= 255.5)) {
          throw InputError(fmt::format("'{}': colour property '{}' is {} at vertex {}",
                                       path.string(), field.name, value(field, p), i));
        }
        rgb[k] = static_cast<uint8_t>(std::lround(v));
      }
    }
    c.rgb.push_back(rgb);
    if (f[4] != nullptr) {
      const double l = value(*f[4], p);
      if (!(l >= 0 && l <= 255 && l == std::floor(l))) {
        throw InputError(fmt::format("'{}': label {} at vertex {} is not a class id 0..255",
                                     path.string(), l, i));
      }
      c.labels.push_back(static_cast<uint8_t>(l));
    }
  }
  return c;
}

}  // namespace twin::pipeline
