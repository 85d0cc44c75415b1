// Internal to registration: the descriptors that RANSAC matches (FPFH with colour shells, the
// label context) and the k-d trees over them and over points. Units: mm. PCL stays in
// descriptors.cpp.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <nanoflann.hpp>
#include <vector>

#include "pipeline/io/ply.hpp"

namespace twin::pipeline::registration_detail {

inline uint8_t LabelOf(const io::ColoredCloud& c, size_t i) {
  return c.labels.empty() ? 0 : c.labels[i];
}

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
  // Every point of `c`, row i standing for point i. In place: the tree refers to `rows`.
  void BuildOverPoints(const io::ColoredCloud& c) {
    rows.resize(static_cast<Eigen::Index>(c.points_mm.size()), 3);
    ids.resize(c.points_mm.size());
    for (size_t i = 0; i < c.points_mm.size(); ++i) {
      rows.row(static_cast<Eigen::Index>(i)) = c.points_mm[i].transpose();
      ids[i] = i;
    }
    Build();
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

constexpr int kFpfhBins = 33;
// Context shells of the colour and label descriptors: a quarter, half and all of the feature
// radius.
constexpr int kShells = 3;
inline std::array<float, kShells> Shells2(float r) { return {r * r / 16, r * r / 4, r * r}; }
// Geometry: FPFH (PCL) on normals towards `viewpoint`. Colour (colour_weight > 0): the mean R, G,
// B of the neighbours in three shells, like the label context, 0..100 x colour_weight (FPFH's
// three histograms sum to 100 each): holes and paint on a plane leave FPFH blind.
Descriptors Fpfh(const io::ColoredCloud& c, double normal_radius_mm, double feature_radius_mm,
                 const Eigen::Vector3d& viewpoint, double colour_weight);

// Label context: the share of each class among the neighbours in three shells (a quarter, half
// and all of the feature radius). Suture crossings such as bregma and lambda get descriptors no
// other place has, which geometry on a smooth vault cannot give.
constexpr int kContextClasses = 8;  // ids >= 7 share the last bin
Descriptors LabelContext(const io::ColoredCloud& c, double feature_radius_mm);

// The descriptors of one kind for the model, per class (one class 0 when class-blind), and the
// model's thinned points per class likewise (the hypotheses' check). Filled in place: the trees
// refer to their matrices.
struct DescriptorSet {
  std::map<uint8_t, IndexedSet> features;
  std::map<uint8_t, IndexedSet> positions;
};
// Fills `set` from the thinned model and its descriptors, per class when `by_class`.
void BuildSet(const io::ColoredCloud& thin, const Descriptors& d, bool by_class,
              DescriptorSet* set);

}  // namespace twin::pipeline::registration_detail
