// The registration's descriptors (descriptors.hpp); the only file of it with PCL's features.
#include "pipeline/registration/descriptors.hpp"

#include <pcl/features/fpfh.h>
#include <pcl/features/normal_3d.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>

namespace twin::pipeline::registration_detail {

Descriptors Fpfh(const io::ColoredCloud& c, double normal_radius_mm, double feature_radius_mm,
                 const Eigen::Vector3d& viewpoint, double colour_weight) {
  Descriptors d;
  if (c.points_mm.size() < 3) return d;
  pcl::PointCloud<pcl::PointXYZ>::Ptr xyz(new pcl::PointCloud<pcl::PointXYZ>);
  xyz->reserve(c.points_mm.size());
  for (const Eigen::Vector3f& p : c.points_mm) xyz->emplace_back(p.x(), p.y(), p.z());
  auto tree = std::make_shared<pcl::search::KdTree<pcl::PointXYZ>>();
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setInputCloud(xyz);
  ne.setSearchMethod(tree);
  ne.setRadiusSearch(normal_radius_mm);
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
  if (good->size() < 3) return d;
  pcl::FPFHEstimation<pcl::PointXYZ, pcl::Normal, pcl::FPFHSignature33> fe;
  fe.setInputCloud(good);
  fe.setInputNormals(good_n);
  fe.setSearchMethod(std::make_shared<pcl::search::KdTree<pcl::PointXYZ>>());
  fe.setRadiusSearch(feature_radius_mm);
  pcl::PointCloud<pcl::FPFHSignature33> all;
  fe.compute(all);
  std::vector<size_t> ok;
  for (size_t i = 0; i < all.size(); ++i) {
    const float* h = all[i].histogram;
    if (std::all_of(h, h + kFpfhBins, [](float v) { return std::isfinite(v); })) ok.push_back(i);
  }
  const int colour_cols = colour_weight > 0 ? 3 * kShells : 0;
  d.rows.resize(static_cast<Eigen::Index>(ok.size()), kFpfhBins + colour_cols);
  for (size_t k = 0; k < ok.size(); ++k) {
    d.kept.push_back(idx[ok[k]]);
    for (int j = 0; j < kFpfhBins; ++j) {
      d.rows(static_cast<Eigen::Index>(k), j) = all[ok[k]].histogram[j];
    }
  }
  if (colour_cols == 0) return d;
  IndexedSet pts;
  pts.BuildOverPoints(c);
  const float r = static_cast<float>(feature_radius_mm);
  const std::array<float, kShells> shell2 = Shells2(r);
  const float scale = static_cast<float>(100 * colour_weight / 255);
  std::vector<std::pair<Eigen::Index, float>> hits;
  for (size_t k = 0; k < d.kept.size(); ++k) {
    hits.clear();
    pts.tree->index->radiusSearch(c.points_mm[d.kept[k]].data(), shell2[kShells - 1], hits,
                                  nanoflann::SearchParams(32, 0, false));
    Eigen::Vector3f sum[kShells] = {Eigen::Vector3f::Zero(), Eigen::Vector3f::Zero(),
                                    Eigen::Vector3f::Zero()};
    int count[kShells] = {};
    for (const auto& [j, dist2] : hits) {
      const Eigen::Vector3f rgb = c.rgb[static_cast<size_t>(j)].cast<float>();
      for (int s = 0; s < kShells; ++s) {
        if (dist2 <= shell2[s]) {
          sum[s] += rgb;
          ++count[s];
        }
      }
    }
    for (int s = 0; s < kShells; ++s) {
      const Eigen::Vector3f mean = count[s] > 0 ? Eigen::Vector3f(sum[s] / count[s]) : sum[s];
      d.rows.block<1, 3>(static_cast<Eigen::Index>(k), kFpfhBins + 3 * s) =
          scale * mean.transpose();
    }
  }
  return d;
}

Descriptors LabelContext(const io::ColoredCloud& c, double feature_radius_mm) {
  Descriptors d;
  if (c.points_mm.empty()) return d;
  IndexedSet pts;
  pts.BuildOverPoints(c);
  const float r = static_cast<float>(feature_radius_mm);
  const std::array<float, kShells> shell2 = Shells2(r);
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

void BuildSet(const io::ColoredCloud& thin, const Descriptors& d, bool by_class,
              DescriptorSet* set) {
  std::map<uint8_t, std::vector<size_t>> rows_of;  // class -> rows of d
  for (size_t k = 0; k < d.kept.size(); ++k) {
    rows_of[by_class ? LabelOf(thin, d.kept[k]) : 0].push_back(k);
  }
  for (const auto& [label, rows] : rows_of) {
    IndexedSet& f = set->features[label];
    f.rows.resize(static_cast<Eigen::Index>(rows.size()), d.rows.cols());
    for (size_t k = 0; k < rows.size(); ++k) {
      f.rows.row(static_cast<Eigen::Index>(k)) = d.rows.row(static_cast<Eigen::Index>(rows[k]));
      f.ids.push_back(d.kept[rows[k]]);
    }
    f.Build();
  }
  std::map<uint8_t, std::vector<size_t>> members;
  for (size_t i = 0; i < thin.points_mm.size(); ++i) {
    members[by_class ? LabelOf(thin, i) : 0].push_back(i);
  }
  for (const auto& [label, ids] : members) {
    IndexedSet& p = set->positions[label];
    p.rows.resize(static_cast<Eigen::Index>(ids.size()), 3);
    for (size_t k = 0; k < ids.size(); ++k) {
      p.rows.row(static_cast<Eigen::Index>(k)) = thin.points_mm[ids[k]].transpose();
    }
    p.ids = ids;
    p.Build();
  }
}

}  // namespace twin::pipeline::registration_detail
