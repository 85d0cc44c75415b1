#include "sim/objects.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "sim/random.hpp"
#include "sim/simd.hpp"

namespace twin::sim {
namespace {

constexpr double kSutureHalfWidthMm = 0.08;
constexpr double kLambdaYMm = -4.2;  // bregma-lambda distance of DESIGN.md

enum Label : uint8_t {
  kUndefined = 0,
  kInterfrontal = 1,
  kSagittal = 2,
  kCoronal = 3,
  kLambdoid = 4,
  kLeftParietal = 5,
  kRightParietal = 6,
};

// Suture curves of the stand-in: coronal and lambdoid bend rostrally with |x|.
double CoronalY(double x) { return 0.08 * x * x; }
double LambdoidY(double x) { return kLambdaYMm + 0.10 * x * x; }

uint8_t SkullStandInLabel(double x, double y) {
  const double w = kSutureHalfWidthMm;
  if (std::abs(y - CoronalY(x)) < w) return kCoronal;
  if (std::abs(y - LambdoidY(x)) < w) return kLambdoid;
  if (std::abs(x) < w) {
    if (y > CoronalY(x)) return kInterfrontal;
    if (y > LambdoidY(x)) return kSagittal;
    return kUndefined;
  }
  if (y < CoronalY(x) && y > LambdoidY(x)) return x < 0 ? kLeftParietal : kRightParietal;
  return kUndefined;
}

// SkullStandInLabel with its branches as selects, for the row kernels to vectorise (the tests
// compare the two).
[[gnu::always_inline]] inline uint8_t StandInLabelSelects(double x, double y) {
  const double w = kSutureHalfWidthMm, coronal = CoronalY(x), lambdoid = LambdoidY(x);
  const uint8_t side = x < 0 ? kLeftParietal : kRightParietal;
  const uint8_t midline = y > coronal ? kInterfrontal : (y > lambdoid ? kSagittal : kUndefined);
  const uint8_t parietal =
      (static_cast<int>(y < coronal) & static_cast<int>(y > lambdoid)) ? side : uint8_t{kUndefined};
  const uint8_t off_sutures = std::abs(x) < w ? midline : parietal;
  const uint8_t lambdoid_or = std::abs(y - lambdoid) < w ? uint8_t{kLambdoid} : off_sutures;
  return std::abs(y - coronal) < w ? uint8_t{kCoronal} : lambdoid_or;
}

// SkullStandInLabel(x, y) in [kInterfrontal, kLambdoid] (the darker grooves), with no branches:
// three tests where the full label needs eight selects.
[[gnu::always_inline]] inline bool OnStandInSuture(double x, double y) {
  const double w = kSutureHalfWidthMm, coronal = CoronalY(x), lambdoid = LambdoidY(x);
  const int on_coronal = (std::abs(y - coronal) < w), on_lambdoid = (std::abs(y - lambdoid) < w);
  const int midline = (std::abs(x) < w), rostral = (y > coronal), above = (y > lambdoid);
  return (on_coronal | on_lambdoid | (midline & (rostral | above))) != 0;
}

double Smooth(double t) { return t * t * (3 - 2 * t); }

// A cheap integer hash (lowbias32): the texture needs spatial decorrelation, not the
// statistical quality of the noise streams.
uint32_t Hash32(uint32_t x) {
  x ^= x >> 16;
  x *= 0x7feb352dU;
  x ^= x >> 15;
  x *= 0x846ca68bU;
  x ^= x >> 16;
  return x;
}

float LatticeValue(int64_t i, int64_t j, uint32_t seed) {
  const uint32_t h = Hash32(seed ^ (static_cast<uint32_t>(i) * 0x8da6b343U) ^
                            (static_cast<uint32_t>(j) * 0xd8163841U));
  return static_cast<float>(h >> 8) * (1.0f / 16777216.0f);
}

float ValueNoise(double x, double y, uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto i = static_cast<int64_t>(fx), j = static_cast<int64_t>(fy);
  const auto tx = static_cast<float>(Smooth(x - fx)), ty = static_cast<float>(Smooth(y - fy));
  const float a = LatticeValue(i, j, seed), b = LatticeValue(i + 1, j, seed);
  const float c = LatticeValue(i, j + 1, seed), d = LatticeValue(i + 1, j + 1, seed);
  return (a + (b - a) * tx) * (1 - ty) + (c + (d - c) * tx) * ty;
}

// UVs follow assimp's (OpenGL's) convention: v = 0 is the bottom row of the image.
template <typename T>
T SampleNearest(const cv::Mat& img, const Eigen::Vector2f& uv) {
  const int x = std::clamp(static_cast<int>(std::floor(uv.x() * img.cols)), 0, img.cols - 1);
  const int y = std::clamp(static_cast<int>(std::floor((1 - uv.y()) * img.rows)), 0, img.rows - 1);
  return img.at<T>(y, x);
}

Eigen::Vector3f SampleBilinear(const cv::Mat& img, const Eigen::Vector2f& uv) {
  // Texel centres at (i + 0.5) / size, clamped at the border.
  const double x = uv.x() * img.cols - 0.5, y = (1 - uv.y()) * img.rows - 0.5;
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double tx = x - x0, ty = y - y0;
  Eigen::Vector3f out = Eigen::Vector3f::Zero();
  for (int dy = 0; dy <= 1; ++dy) {
    for (int dx = 0; dx <= 1; ++dx) {
      const int xi = std::clamp(x0 + dx, 0, img.cols - 1),
                yi = std::clamp(y0 + dy, 0, img.rows - 1);
      const cv::Vec3b bgr = img.at<cv::Vec3b>(yi, xi);
      const auto w = static_cast<float>((dx ? tx : 1 - tx) * (dy ? ty : 1 - ty));
      out += w * Eigen::Vector3f(bgr[2], bgr[1], bgr[0]) / 255.0f;
    }
  }
  return out;
}

float SampleGrid(const Material& m, double x_mm, double y_mm) {
  const cv::Mat& g = m.speckle_grid;
  const double x = std::clamp((x_mm - m.speckle_grid_origin_mm.x()) / m.speckle_grid_texel_mm, 0.0,
                              g.cols - 1.0);
  const double y = std::clamp((y_mm - m.speckle_grid_origin_mm.y()) / m.speckle_grid_texel_mm, 0.0,
                              g.rows - 1.0);
  const int x0 = std::min(static_cast<int>(x), g.cols - 2),
            y0 = std::min(static_cast<int>(y), g.rows - 2);
  const auto tx = static_cast<float>(x - x0), ty = static_cast<float>(y - y0);
  const float* r0 = g.ptr<float>(y0) + x0;
  const float* r1 = g.ptr<float>(y0 + 1) + x0;
  return (r0[0] + (r0[1] - r0[0]) * tx) * (1 - ty) + (r1[0] + (r1[1] - r1[0]) * tx) * ty;
}

}  // namespace

void BakeSpeckle(TriangleMesh* mesh) {
  Material& m = mesh->material;
  if (m.texture != TextureKind::kSpeckle || mesh->vertices_mm.empty()) return;
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
  for (const Eigen::Vector3f& v : mesh->vertices_mm) {
    lo = lo.cwiseMin(v.head<2>().cast<double>());
    hi = hi.cwiseMax(v.head<2>().cast<double>());
  }
  const double texel = m.speckle_size_mm / 4;
  const double cols = std::ceil((hi.x() - lo.x()) / texel) + 2,
               rows = std::ceil((hi.y() - lo.y()) / texel) + 2;
  if (!(cols * rows <= double(1 << 24))) return;
  m.speckle_grid.create(static_cast<int>(rows), static_cast<int>(cols), CV_32F);
  m.speckle_grid_origin_mm = lo;
  m.speckle_grid_texel_mm = texel;
  for (int r = 0; r < m.speckle_grid.rows; ++r) {
    float* row = m.speckle_grid.ptr<float>(r);
    for (int c = 0; c < m.speckle_grid.cols; ++c) {
      row[c] =
          SpeckleNoise(lo.x() + c * texel, lo.y() + r * texel, m.speckle_size_mm, m.texture_seed);
    }
  }
}

TriangleMesh MakeRectangle(double width_mm, double height_mm) {
  TriangleMesh m;
  const auto w = static_cast<float>(width_mm / 2), h = static_cast<float>(height_mm / 2);
  m.vertices_mm = {{-w, -h, 0}, {w, -h, 0}, {w, h, 0}, {-w, h, 0}};
  m.normals.assign(4, Eigen::Vector3f(0, 0, 1));
  m.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};  // v up along +y
  m.faces = {{0, 1, 2}, {0, 2, 3}};
  return m;
}

TriangleMesh MakeCheckerboard(int cols, int rows, double square_mm, double margin_mm) {
  TriangleMesh m =
      MakeRectangle(cols * square_mm + 2 * margin_mm, rows * square_mm + 2 * margin_mm);
  m.material.texture = TextureKind::kChecker;
  m.material.checker_square_mm = square_mm;
  m.material.checker_origin_mm = {-cols * square_mm / 2, -rows * square_mm / 2};
  m.material.checker_extent_mm = {cols * square_mm / 2, rows * square_mm / 2};
  m.material.albedo = {0.9f, 0.9f, 0.9f};
  m.material.albedo_dark = {0.05f, 0.05f, 0.05f};
  return m;
}

std::vector<Eigen::Vector3d> CheckerboardCorners(int cols, int rows, double square_mm) {
  std::vector<Eigen::Vector3d> out;
  for (int j = 0; j < rows - 1; ++j) {
    for (int i = 0; i < cols - 1; ++i) {
      out.emplace_back((i + 1 - cols / 2.0) * square_mm, (j + 1 - rows / 2.0) * square_mm, 0);
    }
  }
  return out;
}

TriangleMesh MakeDome(double a, double b, double h, int rings) {
  TriangleMesh m;
  const int segments = 4 * rings;
  auto add = [&](double rho, double theta) {
    const double x = a * rho * std::cos(theta), y = b * rho * std::sin(theta);
    const double z = h * (1 - rho * rho);
    m.vertices_mm.emplace_back(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z));
    const Eigen::Vector3d n(2 * h * x / (a * a), 2 * h * y / (b * b), 1);
    m.normals.push_back(n.normalized().cast<float>());
  };
  add(0, 0);
  for (int r = 1; r <= rings; ++r) {
    for (int s = 0; s < segments; ++s)
      add(static_cast<double>(r) / rings, 2 * std::numbers::pi * s / segments);
  }
  auto idx = [&](int r, int s) { return r == 0 ? 0 : 1 + (r - 1) * segments + (s % segments); };
  for (int s = 0; s < segments; ++s) m.faces.emplace_back(0, idx(1, s), idx(1, s + 1));
  for (int r = 1; r < rings; ++r) {
    for (int s = 0; s < segments; ++s) {
      m.faces.emplace_back(idx(r, s), idx(r + 1, s), idx(r + 1, s + 1));
      m.faces.emplace_back(idx(r, s), idx(r + 1, s + 1), idx(r, s + 1));
    }
  }
  m.material.skull_standin_labels = true;
  return m;
}

TriangleMesh MakeBox(const Eigen::Vector3d& size) {
  TriangleMesh m;
  const Eigen::Vector3f h = (size / 2).cast<float>();
  // Each face its own four vertices, so the normals stay flat.
  const Eigen::Vector3f axes[3] = {Eigen::Vector3f::UnitX(), Eigen::Vector3f::UnitY(),
                                   Eigen::Vector3f::UnitZ()};
  for (int a = 0; a < 3; ++a) {
    for (float sign : {-1.0f, 1.0f}) {
      const Eigen::Vector3f n = sign * axes[a], u = axes[(a + 1) % 3], v = axes[(a + 2) % 3];
      const Eigen::Vector3f c = n.cwiseProduct(h);
      const Eigen::Vector3f du = u.cwiseProduct(h), dv = v.cwiseProduct(h);
      const int base = static_cast<int>(m.vertices_mm.size());
      for (const Eigen::Vector3f& corner :
           {Eigen::Vector3f(c - du - dv), Eigen::Vector3f(c + du - dv),
            Eigen::Vector3f(c + du + dv), Eigen::Vector3f(c - du + dv)}) {
        m.vertices_mm.push_back(corner);
        m.normals.push_back(n);
      }
      // Counter-clockwise seen from outside: u x v = n for sign > 0.
      if (sign > 0) {
        m.faces.emplace_back(base, base + 1, base + 2);
        m.faces.emplace_back(base, base + 2, base + 3);
      } else {
        m.faces.emplace_back(base, base + 2, base + 1);
        m.faces.emplace_back(base, base + 3, base + 2);
      }
    }
  }
  m.material.albedo = {0.12f, 0.12f, 0.13f};
  m.material.specular = 0.5;
  m.material.shininess = 30;
  return m;
}

TriangleMesh MakeFlap(double w, double h, double t, double bend) {
  TriangleMesh m;
  const int nu = 48, nv = 8;
  // Height of the lower face at x: a circular arc of radius `bend` (0: flat).
  auto z_at = [&](double x) {
    return bend > 0 ? std::sqrt(std::max(0.0, bend * bend - x * x)) - bend : 0.0;
  };
  for (int layer = 0; layer < 2; ++layer) {
    for (int j = 0; j <= nv; ++j) {
      for (int i = 0; i <= nu; ++i) {
        const double x = w * (static_cast<double>(i) / nu - 0.5),
                     y = h * (static_cast<double>(j) / nv - 0.5);
        m.vertices_mm.emplace_back(static_cast<float>(x), static_cast<float>(y),
                                   static_cast<float>(z_at(x) + layer * t));
      }
    }
  }
  const int per = (nu + 1) * (nv + 1);
  auto id = [&](int layer, int i, int j) { return layer * per + j * (nu + 1) + i; };
  for (int j = 0; j < nv; ++j) {
    for (int i = 0; i < nu; ++i) {
      m.faces.emplace_back(id(1, i, j), id(1, i + 1, j), id(1, i + 1, j + 1));  // top, +z
      m.faces.emplace_back(id(1, i, j), id(1, i + 1, j + 1), id(1, i, j + 1));
      m.faces.emplace_back(id(0, i, j), id(0, i + 1, j + 1), id(0, i + 1, j));  // bottom
      m.faces.emplace_back(id(0, i, j), id(0, i, j + 1), id(0, i + 1, j + 1));
    }
  }
  m.material.texture = TextureKind::kSpeckle;
  m.material.speckle_size_mm = 0.3;
  m.material.albedo = {0.85f, 0.55f, 0.5f};
  m.material.albedo_dark = {0.55f, 0.25f, 0.25f};
  m.material.specular = 0.6;  // wet
  m.material.shininess = 80;
  return m;
}

TriangleMesh MakeDrill(double r, double length, double tip) {
  TriangleMesh m;
  const int seg = 32;
  m.vertices_mm.emplace_back(0, 0, 0);  // the tip
  m.normals.emplace_back(0, 0, -1);
  for (int ring = 0; ring < 2; ++ring) {
    const double z = ring == 0 ? tip : length;
    for (int k = 0; k < seg; ++k) {
      const double a = 2 * std::numbers::pi * k / seg;
      m.vertices_mm.emplace_back(static_cast<float>(r * std::cos(a)),
                                 static_cast<float>(r * std::sin(a)), static_cast<float>(z));
      m.normals.emplace_back(static_cast<float>(std::cos(a)), static_cast<float>(std::sin(a)),
                             0.0f);
    }
  }
  m.vertices_mm.emplace_back(0, 0, static_cast<float>(length));  // top centre
  m.normals.emplace_back(0, 0, 1);
  const int top = static_cast<int>(m.vertices_mm.size()) - 1;
  for (int k = 0; k < seg; ++k) {
    const int a = 1 + k, b = 1 + (k + 1) % seg, c = 1 + seg + k, d = 1 + seg + (k + 1) % seg;
    m.faces.emplace_back(0, b, a);  // cone
    m.faces.emplace_back(a, b, d);  // shaft
    m.faces.emplace_back(a, d, c);
    m.faces.emplace_back(c, d, top);  // cap
  }
  m.material.albedo = {0.6f, 0.62f, 0.65f};
  m.material.specular = 1.2;
  m.material.shininess = 120;
  return m;
}

float SpeckleNoise(double x, double y, double size_mm, uint64_t seed) {
  // Three octaves from size to 4x size; the finest carries the most weight for matching.
  float v = 0;
  constexpr float kWeights[3] = {0.5f, 0.3f, 0.2f};
  double cell = size_mm;
  const auto seed32 = static_cast<uint32_t>(seed ^ (seed >> 32));
  for (int o = 0; o < 3; ++o, cell *= 2) {
    v += kWeights[o] * ValueNoise(x / cell, y / cell,
                                  Hash32(seed32 + 0x9e3779b9U * static_cast<uint32_t>(o + 1)));
  }
  return v;
}

namespace {

// Whether a planar-mapped point lies off the surface its images were made for.
bool OffPlanarSurface(const Material& m, const Eigen::Vector3d& p) {
  if (!m.planar || m.planar_surface_mm.empty()) return false;
  const cv::Mat& h = m.planar_surface_mm;
  const int c = static_cast<int>(
      std::lround((p.x() - m.planar_surface_origin_mm.x()) / m.planar_surface_spacing_mm));
  const int r = static_cast<int>(
      std::lround((p.y() - m.planar_surface_origin_mm.y()) / m.planar_surface_spacing_mm));
  if (c < 0 || r < 0 || c >= h.cols || r >= h.rows) return true;
  const float z = h.at<float>(r, c);
  return !(p.z() >= z - m.planar_surface_tolerance_mm);  // NaN: off
}

Eigen::Vector2f TextureUv(const Material& m, const Eigen::Vector3d& p, const Eigen::Vector2f& uv) {
  if (!m.planar) return uv;
  const Eigen::Vector2d span = m.planar_max_mm - m.planar_min_mm;
  return {static_cast<float>((p.x() - m.planar_min_mm.x()) / span.x()),
          static_cast<float>((p.y() - m.planar_min_mm.y()) / span.y())};
}

}  // namespace

Eigen::Vector3f EvalAlbedo(const Material& m, const Eigen::Vector3d& p, const Eigen::Vector2f& uv) {
  Eigen::Vector3f c = m.albedo;
  switch (m.texture) {
    case TextureKind::kConstant:
      break;
    case TextureKind::kChecker: {
      const double dx = p.x() - m.checker_origin_mm.x(), dy = p.y() - m.checker_origin_mm.y();
      const bool inside =
          std::abs(p.x()) < m.checker_extent_mm.x() && std::abs(p.y()) < m.checker_extent_mm.y();
      if (inside) {
        const auto i = static_cast<int64_t>(std::floor(dx / m.checker_square_mm));
        const auto j = static_cast<int64_t>(std::floor(dy / m.checker_square_mm));
        if (((i + j) & 1) == 0) c = m.albedo_dark;
      }
      break;
    }
    case TextureKind::kSpeckle: {
      const float n = m.speckle_grid.empty()
                          ? SpeckleNoise(p.x(), p.y(), m.speckle_size_mm, m.texture_seed)
                          : SampleGrid(m, p.x(), p.y());
      // Stretch the noise's narrow middle-heavy distribution for contrast.
      const float t = std::clamp((n - 0.5f) * 2.2f + 0.5f, 0.0f, 1.0f);
      c = m.albedo_dark + t * (m.albedo - m.albedo_dark);
      break;
    }
    case TextureKind::kSkin: {
      const float n = SpeckleNoise(p.x(), p.y(), m.speckle_size_mm, m.texture_seed);
      const float t = std::clamp((n - 0.5f) * 2.2f + 0.5f, 0.0f, 1.0f);
      c = m.albedo_dark + t * (m.albedo - m.albedo_dark);
      const double inside = (m.hair_edge_x_mm - p.x()) * m.hair_side;  // from the edge inwards
      if (m.hair_side != 0 && inside < m.hair_band_mm) {
        // Strands: noise stretched eightfold along the hair, which bends slowly over the skin;
        // denser towards the edge.
        const double bend =
            0.6 * (SpeckleNoise(p.x(), p.y(), 2.0, m.texture_seed ^ 0x4a1full) - 0.5);
        const double a = m.hair_angle_deg * std::numbers::pi / 180 + bend;
        const double u = std::cos(a) * p.x() + std::sin(a) * p.y(),
                     v = -std::sin(a) * p.x() + std::cos(a) * p.y();
        const float h = SpeckleNoise(u / 8, v, 0.035, m.texture_seed ^ 0x4a12ull);
        const auto density = static_cast<float>(1 - std::max(0.0, inside) / m.hair_band_mm);
        const float hair = std::clamp((h - (0.68f - 0.22f * density)) * 10.0f, 0.0f, 1.0f);
        c += hair * (Eigen::Vector3f(0.035f, 0.028f, 0.022f) - c);
      }
      break;
    }
    case TextureKind::kMuscle: {
      const double a = m.fiber_angle_deg * std::numbers::pi / 180;
      const double u = std::cos(a) * p.x() + std::sin(a) * p.y(),
                   v = -std::sin(a) * p.x() + std::cos(a) * p.y();
      const float fibre = SpeckleNoise(u / 10, v, 0.05, m.texture_seed);
      c = m.albedo * (0.75f + 0.5f * fibre);
      // Fascia: whitish connective tissue in patches.
      const float f = SpeckleNoise(p.x(), p.y(), 1.2, m.texture_seed ^ 0xfa5cull);
      const float fascia = std::clamp((f - 0.58f) * 4.0f, 0.0f, 0.65f);
      c += fascia * (Eigen::Vector3f(0.75f, 0.62f, 0.58f) - c);
      break;
    }
    case TextureKind::kImage:
      if (OffPlanarSurface(m, p)) {
        c = m.albedo * (0.72f + 0.28f * SpeckleNoise(p.x(), p.y(), 0.1, m.texture_seed));
      } else {
        c = SampleBilinear(m.image, TextureUv(m, p, uv));
      }
      break;
  }
  if (m.skull_standin_labels) {
    const uint8_t l = SkullStandInLabel(p.x(), p.y());
    if (l >= kInterfrontal && l <= kLambdoid) c *= 0.55f;  // sutures: darker grooves
  }
  return c;
}

namespace {

// std::clamp by value: the vectoriser cannot follow std::clamp's references.
template <class T>
inline T ClampValue(T v, T lo, T hi) {
  return v < lo ? lo : (hi < v ? hi : v);
}

// EvalAlbedo's kSpeckle case on a baked grid (SampleGrid, the stretch, the blend) and the
// stand-in's darker sutures, across n points.

TWIN_SIMD_CLONES void SpeckleGridAlbedo(const float* __restrict grid, int step, int cols, int rows,
                                        double origin_x, double origin_y, double texel,
                                        const float (&dark)[3], const float (&light)[3],
                                        bool sutures, const double* __restrict px,
                                        const double* __restrict py, size_t n, float* __restrict r,
                                        float* __restrict g, float* __restrict b) {
  for (size_t i = 0; i < n; ++i) {
    // SampleGrid, with its texel indices as offsets (gathers).
    const double x = ClampValue((px[i] - origin_x) / texel, 0.0, cols - 1.0);
    const double y = ClampValue((py[i] - origin_y) / texel, 0.0, rows - 1.0);
    const int xi = static_cast<int>(x), yi = static_cast<int>(y);
    const int x0 = cols - 2 < xi ? cols - 2 : xi, y0 = rows - 2 < yi ? rows - 2 : yi;
    const auto tx = static_cast<float>(x - x0), ty = static_cast<float>(y - y0);
    const int k = y0 * step + x0;
    const float t00 = grid[k], t01 = grid[k + 1], t10 = grid[k + step], t11 = grid[k + step + 1];
    const float noise = (t00 + (t01 - t00) * tx) * (1 - ty) + (t10 + (t11 - t10) * tx) * ty;
    const float t = ClampValue((noise - 0.5f) * 2.2f + 0.5f, 0.0f, 1.0f);
    float c0 = dark[0] + t * (light[0] - dark[0]), c1 = dark[1] + t * (light[1] - dark[1]),
          c2 = dark[2] + t * (light[2] - dark[2]);
    if (sutures) {
      const bool suture = OnStandInSuture(px[i], py[i]);
      c0 = suture ? c0 * 0.55f : c0;
      c1 = suture ? c1 * 0.55f : c1;
      c2 = suture ? c2 * 0.55f : c2;
    }
    r[i] = c0, g[i] = c1, b[i] = c2;
  }
}

}  // namespace

void EvalAlbedoRow(const Material& m, const double* x, const double* y, const double* z,
                   const float* u, const float* v, size_t n, float* r, float* g, float* b) {
  if (m.texture == TextureKind::kSpeckle && !m.speckle_grid.empty()) {
    const cv::Mat& grid = m.speckle_grid;
    const float dark[3] = {m.albedo_dark.x(), m.albedo_dark.y(), m.albedo_dark.z()};
    const float light[3] = {m.albedo.x(), m.albedo.y(), m.albedo.z()};
    // Fits int: BakeSpeckle bakes at most 2^24 texels.
    SpeckleGridAlbedo(grid.ptr<float>(0), static_cast<int>(grid.step1()), grid.cols, grid.rows,
                      m.speckle_grid_origin_mm.x(), m.speckle_grid_origin_mm.y(),
                      m.speckle_grid_texel_mm, dark, light, m.skull_standin_labels, x, y, n, r, g,
                      b);
    return;
  }
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f c = EvalAlbedo(m, {x[i], y[i], z[i]}, {u[i], v[i]});
    r[i] = c.x(), g[i] = c.y(), b[i] = c.z();
  }
}

namespace {

// SkullStandInLabel across n points.
TWIN_SIMD_CLONES void StandInLabels(const double* __restrict px, const double* __restrict py,
                                    size_t n, uint8_t* __restrict out) {
  for (size_t i = 0; i < n; ++i) out[i] = StandInLabelSelects(px[i], py[i]);
}

}  // namespace

void EvalLabelRow(const Material& m, const std::vector<uint8_t>& face_labels, const int* face,
                  const double* x, const double* y, const double* z, const float* u, const float* v,
                  size_t n, uint8_t* out) {
  if (m.label_image.empty() && face_labels.empty()) {
    if (m.skull_standin_labels) {
      StandInLabels(x, y, n, out);
    } else {
      std::fill(out, out + n, m.label);
    }
    return;
  }
  for (size_t i = 0; i < n; ++i) {
    out[i] = EvalLabel(m, {x[i], y[i], z[i]}, {u[i], v[i]},
                       face_labels.empty() ? -1 : face_labels[face[i]]);
  }
}

uint8_t EvalLabel(const Material& m, const Eigen::Vector3d& p, const Eigen::Vector2f& uv,
                  int face_label) {
  if (!m.label_image.empty()) {
    return OffPlanarSurface(m, p) ? 0 : SampleNearest<uint8_t>(m.label_image, TextureUv(m, p, uv));
  }
  if (face_label >= 0) return static_cast<uint8_t>(face_label);
  if (m.skull_standin_labels) return SkullStandInLabel(p.x(), p.y());
  return m.label;
}

}  // namespace twin::sim
