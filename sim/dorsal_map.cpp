#include "sim/dorsal_map.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/ray_caster.hpp"

namespace twin::sim {
namespace {
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
// The four neighbours of a cell: row and column steps.
constexpr int kDr[4] = {1, -1, 0, 0}, kDc[4] = {0, 0, 1, -1};

// The first hit seen from z_start straight down at each cell (cell (r, c) at origin + (c, r) s):
// its height into `top` and its face normal's z into `normal_z` (NaN: no hit).
void CastDown(const MeshRayCaster& caster, const Eigen::Vector2d& origin, double s, double z_start,
              cv::Mat* top_out, cv::Mat* normal_z_out) {
  cv::Mat& top = *top_out;
  cv::Mat& normal_z = *normal_z_out;
  const int rows = top.rows, cols = top.cols;
  tbb::parallel_for(tbb::blocked_range<int>(0, rows), [&](const tbb::blocked_range<int>& r) {
    for (int row = r.begin(); row < r.end(); ++row) {
      for (int c = 0; c < cols; ++c) {
        const Eigen::Vector3d from(origin.x() + c * s, origin.y() + row * s, z_start);
        const MeshRayCaster::Hit h = caster.Cast(from, -Eigen::Vector3d::UnitZ());
        top.at<float>(row, c) = h.hit ? static_cast<float>(h.point_mm.z()) : kNaN;
        normal_z.at<float>(row, c) = h.hit ? static_cast<float>(h.face_normal.z()) : kNaN;
      }
    }
  });
}

// The up-facing cell nearest to bregma (the origin, at cell (rb, cb)) at bregma's height, within
// seed_radius_mm, into (r0, c0); they stay as they are when there is none.
void FindSeed(const cv::Mat& top, const cv::Mat& normal_z, const Eigen::Vector2d& origin, double s,
              int rb, int cb, const DorsalMapOptions& o, int* r0, int* c0) {
  const int rows = top.rows, cols = top.cols;
  double best = o.seed_radius_mm;
  const int reach = static_cast<int>(std::ceil(o.seed_radius_mm / s));
  for (int r = std::max(0, rb - reach); r <= std::min(rows - 1, rb + reach); ++r) {
    for (int c = std::max(0, cb - reach); c <= std::min(cols - 1, cb + reach); ++c) {
      const double d = std::hypot(origin.x() + c * s, origin.y() + r * s);
      if (d <= best && std::abs(top.at<float>(r, c)) < o.seed_radius_mm &&
          normal_z.at<float>(r, c) >= o.min_normal_z) {
        best = d;
        *r0 = r;
        *c0 = c;
      }
    }
  }
}

// Flood fill from (r0, c0) over up-facing cells without steps into `vault` (255).
void FloodVault(const cv::Mat& top, const cv::Mat& normal_z, double s, const DorsalMapOptions& o,
                int r0, int c0, cv::Mat* vault_out) {
  cv::Mat& vault = *vault_out;
  const int rows = top.rows, cols = top.cols;
  const double max_step = o.max_step_cells * s;
  auto open = [&](int r, int c) {
    return r >= 0 && c >= 0 && r < rows && c < cols && vault.at<uint8_t>(r, c) == 0 &&
           normal_z.at<float>(r, c) >= o.min_normal_z;  // NaN compares false
  };
  std::deque<std::pair<int, int>> queue{{r0, c0}};
  vault.at<uint8_t>(r0, c0) = 255;
  while (!queue.empty()) {
    const auto [r, c] = queue.front();
    queue.pop_front();
    for (int k = 0; k < 4; ++k) {
      const int rn = r + kDr[k], cn = c + kDc[k];
      if (!open(rn, cn)) continue;
      if (std::abs(top.at<float>(rn, cn) - top.at<float>(r, c)) > max_step) continue;
      vault.at<uint8_t>(rn, cn) = 255;
      queue.emplace_back(rn, cn);
    }
  }
}

// Cut thin bridges (a flat ridge out to a zygomatic root): open with a disk, keep bregma's part.
void CutBridges(double s, const DorsalMapOptions& o, int r0, int c0, cv::Mat* vault) {
  const int k = std::max(1, static_cast<int>(std::lround(o.bridge_mm / 2 / s)));
  cv::Mat opened, parts;
  cv::morphologyEx(*vault, opened, cv::MORPH_OPEN,
                   cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * k + 1, 2 * k + 1)));
  cv::connectedComponents(opened, parts, 4, CV_32S);
  const int keep = parts.at<int>(r0, c0);
  if (keep > 0) *vault = parts == keep;
}

// Gaps inside the vault (bone thinner than the CT resolves leaves holes in the isosurface):
// the outer surface there is interpolated from the gap's rim, by inverse squared distance, into
// `outer`; the gap's cells are marked in `filled` and counted in `filled_cells`.
void BridgeGaps(const cv::Mat& top, const cv::Mat& vault, double s, const DorsalMapOptions& o,
                cv::Mat* outer, cv::Mat* filled, size_t* filled_cells) {
  const int rows = top.rows, cols = top.cols;
  cv::Mat gaps;
  const int n = cv::connectedComponents(vault == 0, gaps, 4, CV_32S);
  std::vector<char> touches(n, 0);
  std::vector<std::vector<std::pair<int, int>>> cells(n);
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const int g = gaps.at<int>(r, c);
      if (g == 0) continue;
      cells[g].emplace_back(r, c);
      if (r == 0 || c == 0 || r == rows - 1 || c == cols - 1) touches[g] = 1;
    }
  }
  const double max_cells = o.max_gap_mm2 / (s * s);
  for (int g = 1; g < n; ++g) {
    if (touches[g] || cells[g].size() > max_cells) continue;
    std::vector<std::pair<int, int>> rim;
    for (const auto& [r, c] : cells[g]) {
      for (int k = 0; k < 4; ++k) {
        const int rn = r + kDr[k], cn = c + kDc[k];
        if (vault.at<uint8_t>(rn, cn)) rim.emplace_back(rn, cn);
      }
    }
    for (const auto& [r, c] : cells[g]) {
      double w_sum = 0, z_sum = 0;
      for (const auto& [rr, cc] : rim) {
        const double w = 1.0 / ((rr - r) * (rr - r) + (cc - c) * (cc - c));
        w_sum += w;
        z_sum += w * top.at<float>(rr, cc);
      }
      outer->at<float>(r, c) = static_cast<float>(z_sum / w_sum);
      filled->at<uint8_t>(r, c) = 255;
      ++*filled_cells;
    }
  }
}

// Thickness: from the outer surface along the inward normal of the bone plate (the height map's
// gradient over +-0.25 mm, wider than a suture's groove, whose walls would turn it) to where
// the ray leaves the bone. Into `thick` (NaN elsewhere); returns the cells with a thickness.
size_t MeasureThickness(const MeshRayCaster& caster, const cv::Mat& top, const cv::Mat& outer,
                        const cv::Mat& vault, const cv::Mat& filled, const Eigen::Vector2d& origin,
                        double s, const DorsalMapOptions& o, cv::Mat* thick_out) {
  const int rows = top.rows, cols = top.cols;
  cv::Mat& thick = *thick_out;
  const int g = std::max(1, static_cast<int>(std::lround(0.25 / s)));
  thick = cv::Mat(rows, cols, CV_32F, cv::Scalar(kNaN));
  std::vector<size_t> found(rows, 0);
  tbb::parallel_for(tbb::blocked_range<int>(0, rows), [&](const tbb::blocked_range<int>& rr) {
    for (int r = rr.begin(); r < rr.end(); ++r) {
      for (int c = 0; c < cols; ++c) {
        if (vault.at<uint8_t>(r, c) == 0 || filled.at<uint8_t>(r, c) != 0) continue;
        auto h = [&](int rq, int cq) {
          rq = std::clamp(rq, 0, rows - 1);
          cq = std::clamp(cq, 0, cols - 1);
          const float v = outer.at<float>(rq, cq);
          return vault.at<uint8_t>(rq, cq) ? static_cast<double>(v) : outer.at<float>(r, c);
        };
        const double dx = (h(r, c + g) - h(r, c - g)) / (2 * g * s),
                     dy = (h(r + g, c) - h(r - g, c)) / (2 * g * s);
        const Eigen::Vector3d n = Eigen::Vector3d(-dx, -dy, 1).normalized();
        const Eigen::Vector3d p(origin.x() + c * s, origin.y() + r * s, top.at<float>(r, c));
        const MeshRayCaster::Hit hit = caster.Cast(p, -n, 1e-3, o.max_thickness_mm);
        // Leaving the bone: the inner table's outward side faces along the ray.
        if (hit.hit && hit.face_normal.dot(-n) > 0) {
          thick.at<float>(r, c) = static_cast<float>(hit.t_mm);
          ++found[r];
        }
      }
    }
  });
  size_t cells = 0;
  for (size_t f : found) cells += f;
  return cells;
}
}  // namespace

void DorsalMapOptions::Check() const {
  if (!(spacing_mm >= 0.005 && spacing_mm <= 1))
    throw InputError(
        fmt::format("DorsalMapOptions.spacing_mm must be in [0.005, 1], got {}", spacing_mm));
  if (!(min_normal_z > 0 && min_normal_z < 1))
    throw InputError(
        fmt::format("DorsalMapOptions.min_normal_z must be in (0, 1), got {}", min_normal_z));
  if (!(max_step_cells > 0))
    throw InputError(
        fmt::format("DorsalMapOptions.max_step_cells must be > 0, got {}", max_step_cells));
  if (!(bridge_mm >= 0.02))
    throw InputError(fmt::format("DorsalMapOptions.bridge_mm must be >= 0.02, got {}", bridge_mm));
  if (!(max_gap_mm2 >= 0))
    throw InputError(fmt::format("DorsalMapOptions.max_gap_mm2 must be >= 0, got {}", max_gap_mm2));
  if (!(seed_radius_mm > 0))
    throw InputError(
        fmt::format("DorsalMapOptions.seed_radius_mm must be > 0, got {}", seed_radius_mm));
  if (!(max_thickness_mm > 0))
    throw InputError(
        fmt::format("DorsalMapOptions.max_thickness_mm must be > 0, got {}", max_thickness_mm));
}

DorsalMap::DorsalMap(const TriangleMesh& mesh, const SkullParams& layout, const DorsalMapOptions& o)
    : layout_(layout), s_(o.spacing_mm) {
  o.Check();
  if (mesh.vertices_mm.empty() || mesh.faces.empty()) throw InputError("the skull mesh is empty");
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (const Eigen::Vector3f& v : mesh.vertices_mm) {
    lo = lo.cwiseMin(v.cast<double>());
    hi = hi.cwiseMax(v.cast<double>());
  }
  origin_ = {std::floor(lo.x() / s_) * s_, std::floor(lo.y() / s_) * s_};
  const int cols = static_cast<int>(std::ceil((hi.x() - origin_.x()) / s_)) + 1,
            rows = static_cast<int>(std::ceil((hi.y() - origin_.y()) / s_)) + 1;
  if (static_cast<double>(cols) * rows > 4e7) {
    throw InputError(
        fmt::format("the skull mesh spans {:.0f} x {:.0f} mm: too large for a {} mm "
                    "dorsal map (is it in mm?)",
                    hi.x() - lo.x(), hi.y() - lo.y(), s_));
  }
  top_.create(rows, cols, CV_32F);
  cv::Mat normal_z(rows, cols, CV_32F);
  const MeshRayCaster caster(mesh);
  CastDown(caster, origin_, s_, hi.z() + 1, &top_, &normal_z);
  // The vault: flood fill from bregma over up-facing cells without steps.
  vault_ = cv::Mat::zeros(rows, cols, CV_8U);
  // The fill starts at the up-facing cell nearest to bregma at bregma's height (bregma itself may
  // sit over a gap of the isosurface where the bone is thinner than the CT resolves).
  int r0 = -1, c0 = -1;
  int rb = 0, cb = 0;
  if (Cell(0, 0, &rb, &cb)) FindSeed(top_, normal_z, origin_, s_, rb, cb, o, &r0, &c0);
  if (r0 < 0) {
    throw InputError(fmt::format(
        "no up-facing part of the mesh within {} mm of bregma (the skull frame's origin): are "
        "the landmarks and the dorsal direction right?",
        o.seed_radius_mm));
  }
  FloodVault(top_, normal_z, s_, o, r0, c0, &vault_);
  CutBridges(s_, o, r0, c0, &vault_);
  outer_ = top_.clone();
  filled_ = cv::Mat::zeros(rows, cols, CV_8U);
  BridgeGaps(top_, vault_, s_, o, &outer_, &filled_, &filled_cells_);
  vault_ |= filled_;
  vault_min_ = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity());
  vault_max_ = -vault_min_;
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      if (vault_.at<uint8_t>(r, c) == 0) continue;
      ++vault_cells_;
      const Eigen::Vector2d p(origin_.x() + c * s_, origin_.y() + r * s_);
      vault_min_ = vault_min_.cwiseMin(p);
      vault_max_ = vault_max_.cwiseMax(p);
    }
  }
  thickness_cells_ +=
      MeasureThickness(caster, top_, outer_, vault_, filled_, origin_, s_, o, &thick_);
}

bool DorsalMap::Cell(double x, double y, int* r, int* c) const {
  const double fc = std::round((x - origin_.x()) / s_), fr = std::round((y - origin_.y()) / s_);
  if (!(fc >= 0 && fr >= 0 && fc < top_.cols && fr < top_.rows)) return false;
  *r = static_cast<int>(fr);
  *c = static_cast<int>(fc);
  return true;
}

bool DorsalMap::Contains(double x, double y) const {
  int r = 0, c = 0;
  return Cell(x, y, &r, &c) && vault_.at<uint8_t>(r, c) != 0;
}

double DorsalMap::TopHeight(double x, double y) const { return Sample(top_, x, y); }

double DorsalMap::Sample(const cv::Mat& raster, double x, double y) const {
  const double fx = (x - origin_.x()) / s_, fy = (y - origin_.y()) / s_;
  const double x0 = std::floor(fx), y0 = std::floor(fy);
  if (!(x0 >= 0 && y0 >= 0 && x0 + 1 < raster.cols && y0 + 1 < raster.rows)) {
    int r = 0, c = 0;
    return Cell(x, y, &r, &c) ? raster.at<float>(r, c) : kNaN;
  }
  const int c = static_cast<int>(x0), r = static_cast<int>(y0);
  const double tx = fx - x0, ty = fy - y0;
  const float a = raster.at<float>(r, c), b = raster.at<float>(r, c + 1),
              d = raster.at<float>(r + 1, c), e = raster.at<float>(r + 1, c + 1);
  // Across an edge of the outline or a step, the nearest cell: no blend of two surfaces.
  const float m = std::max({a, b, d, e}), n = std::min({a, b, d, e});
  if (!std::isfinite(a + b + d + e) || m - n > 3 * s_) {
    int rn = 0, cn = 0;
    return Cell(x, y, &rn, &cn) ? raster.at<float>(rn, cn) : kNaN;
  }
  return (a + (b - a) * tx) * (1 - ty) + (d + (e - d) * tx) * ty;
}

double DorsalMap::OuterHeight(double x, double y) const { return Sample(outer_, x, y); }

double DorsalMap::Thickness(double x, double y) const {
  int r = 0, c = 0;
  return Cell(x, y, &r, &c) ? static_cast<double>(thick_.at<float>(r, c)) : kNaN;
}

uint8_t DorsalMap::Label(double x, double y) const {
  return Contains(x, y) ? layout_.Label(x, y) : 0;
}

}  // namespace twin::sim
