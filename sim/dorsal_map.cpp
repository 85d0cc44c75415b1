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
  const double z_start = hi.z() + 1;
  tbb::parallel_for(tbb::blocked_range<int>(0, rows), [&](const tbb::blocked_range<int>& r) {
    for (int row = r.begin(); row < r.end(); ++row) {
      for (int c = 0; c < cols; ++c) {
        const Eigen::Vector3d from(origin_.x() + c * s_, origin_.y() + row * s_, z_start);
        const MeshRayCaster::Hit h = caster.Cast(from, -Eigen::Vector3d::UnitZ());
        top_.at<float>(row, c) = h.hit ? static_cast<float>(h.point_mm.z()) : kNaN;
        normal_z.at<float>(row, c) = h.hit ? static_cast<float>(h.face_normal.z()) : kNaN;
      }
    }
  });
  // The vault: flood fill from bregma over up-facing cells without steps.
  vault_ = cv::Mat::zeros(rows, cols, CV_8U);
  // The fill starts at the up-facing cell nearest to bregma at bregma's height (bregma itself may
  // sit over a gap of the isosurface where the bone is thinner than the CT resolves).
  int r0 = -1, c0 = -1;
  {
    double best = o.seed_radius_mm;
    const int reach = static_cast<int>(std::ceil(o.seed_radius_mm / s_));
    int rb = 0, cb = 0;
    if (Cell(0, 0, &rb, &cb)) {
      for (int r = std::max(0, rb - reach); r <= std::min(rows - 1, rb + reach); ++r) {
        for (int c = std::max(0, cb - reach); c <= std::min(cols - 1, cb + reach); ++c) {
          const double d = std::hypot(origin_.x() + c * s_, origin_.y() + r * s_);
          if (d <= best && std::abs(top_.at<float>(r, c)) < o.seed_radius_mm &&
              normal_z.at<float>(r, c) >= o.min_normal_z) {
            best = d;
            r0 = r;
            c0 = c;
          }
        }
      }
    }
  }
  if (r0 < 0) {
    throw InputError(fmt::format(
        "no up-facing part of the mesh within {} mm of bregma (the skull frame's origin): are "
        "the landmarks and the dorsal direction right?",
        o.seed_radius_mm));
  }
  const double max_step = o.max_step_cells * s_;
  auto open = [&](int r, int c) {
    return r >= 0 && c >= 0 && r < rows && c < cols && vault_.at<uint8_t>(r, c) == 0 &&
           normal_z.at<float>(r, c) >= o.min_normal_z;  // NaN compares false
  };
  std::deque<std::pair<int, int>> queue{{r0, c0}};
  vault_.at<uint8_t>(r0, c0) = 255;
  const int dr[4] = {1, -1, 0, 0}, dc[4] = {0, 0, 1, -1};
  while (!queue.empty()) {
    const auto [r, c] = queue.front();
    queue.pop_front();
    for (int k = 0; k < 4; ++k) {
      const int rn = r + dr[k], cn = c + dc[k];
      if (!open(rn, cn)) continue;
      if (std::abs(top_.at<float>(rn, cn) - top_.at<float>(r, c)) > max_step) continue;
      vault_.at<uint8_t>(rn, cn) = 255;
      queue.emplace_back(rn, cn);
    }
  }
  // Cut thin bridges (a flat ridge out to a zygomatic root): open with a disk, keep bregma's part.
  const int k = std::max(1, static_cast<int>(std::lround(o.bridge_mm / 2 / s_)));
  cv::Mat opened, parts;
  cv::morphologyEx(vault_, opened, cv::MORPH_OPEN,
                   cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * k + 1, 2 * k + 1)));
  cv::connectedComponents(opened, parts, 4, CV_32S);
  const int keep = parts.at<int>(r0, c0);
  if (keep > 0) vault_ = parts == keep;
  // Gaps inside the vault (bone thinner than the CT resolves leaves holes in the isosurface):
  // the outer surface there is interpolated from the gap's rim, by inverse squared distance.
  outer_ = top_.clone();
  filled_ = cv::Mat::zeros(rows, cols, CV_8U);
  {
    cv::Mat gaps;
    const int n = cv::connectedComponents(vault_ == 0, gaps, 4, CV_32S);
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
    const double max_cells = o.max_gap_mm2 / (s_ * s_);
    for (int g = 1; g < n; ++g) {
      if (touches[g] || cells[g].size() > max_cells) continue;
      std::vector<std::pair<int, int>> rim;
      for (const auto& [r, c] : cells[g]) {
        for (int k = 0; k < 4; ++k) {
          const int rn = r + dr[k], cn = c + dc[k];
          if (vault_.at<uint8_t>(rn, cn)) rim.emplace_back(rn, cn);
        }
      }
      for (const auto& [r, c] : cells[g]) {
        double w_sum = 0, z_sum = 0;
        for (const auto& [rr, cc] : rim) {
          const double w = 1.0 / ((rr - r) * (rr - r) + (cc - c) * (cc - c));
          w_sum += w;
          z_sum += w * top_.at<float>(rr, cc);
        }
        outer_.at<float>(r, c) = static_cast<float>(z_sum / w_sum);
        filled_.at<uint8_t>(r, c) = 255;
        ++filled_cells_;
      }
    }
  }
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
  // Thickness: from the outer surface along the inward normal of the bone plate (the height map's
  // gradient over +-0.25 mm, wider than a suture's groove, whose walls would turn it) to where
  // the ray leaves the bone.
  const int g = std::max(1, static_cast<int>(std::lround(0.25 / s_)));
  thick_ = cv::Mat(rows, cols, CV_32F, cv::Scalar(kNaN));
  std::vector<size_t> found(rows, 0);
  tbb::parallel_for(tbb::blocked_range<int>(0, rows), [&](const tbb::blocked_range<int>& rr) {
    for (int r = rr.begin(); r < rr.end(); ++r) {
      for (int c = 0; c < cols; ++c) {
        if (vault_.at<uint8_t>(r, c) == 0 || filled_.at<uint8_t>(r, c) != 0) continue;
        auto h = [&](int rq, int cq) {
          rq = std::clamp(rq, 0, rows - 1);
          cq = std::clamp(cq, 0, cols - 1);
          const float v = outer_.at<float>(rq, cq);
          return vault_.at<uint8_t>(rq, cq) ? static_cast<double>(v) : outer_.at<float>(r, c);
        };
        const double dx = (h(r, c + g) - h(r, c - g)) / (2 * g * s_),
                     dy = (h(r + g, c) - h(r - g, c)) / (2 * g * s_);
        const Eigen::Vector3d n = Eigen::Vector3d(-dx, -dy, 1).normalized();
        const Eigen::Vector3d p(origin_.x() + c * s_, origin_.y() + r * s_, top_.at<float>(r, c));
        const MeshRayCaster::Hit hit = caster.Cast(p, -n, 1e-3, o.max_thickness_mm);
        // Leaving the bone: the inner table's outward side faces along the ray.
        if (hit.hit && hit.face_normal.dot(-n) > 0) {
          thick_.at<float>(r, c) = static_cast<float>(hit.t_mm);
          ++found[r];
        }
      }
    }
  });
  for (size_t f : found) thickness_cells_ += f;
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
