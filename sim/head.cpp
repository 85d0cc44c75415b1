#include "sim/head.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "sim/objects.hpp"
#include "sim/random.hpp"
#include "sim/skull.hpp"

namespace twin::sim {
namespace {

constexpr double kPi = std::numbers::pi;

// The head's anatomy about bregma (skull frame, mm), for an adult mouse: the snout's tip, the
// half-width of the head and body, the ears (lateral and caudal of bregma) and the eyes.
constexpr double kSnoutY = 16.0;
const Eigen::Vector2d kEarCentre(11.0, -5.5), kEarSemi(3.0, 3.6);
const Eigen::Vector2d kEyeCentre(5.2, 7.5), kEyeSemi(1.1, 0.8);
constexpr double kReachMm = 45;  // how far the body reaches from the opening's centre

double HalfWidth(double y) {
  if (y >= kSnoutY) return 0;
  if (y >= 4) return 9.5 * std::sqrt((kSnoutY - y) / (kSnoutY - 4));
  if (y >= -6) return 9.5 + 1.0 * (4 - y) / 10;
  return 10.5 + 1.5 * std::min(1.0, (-6 - y) / 8);
}

double EllipseR2(const Eigen::Vector2d& p, const Eigen::Vector2d& c, const Eigen::Vector2d& semi) {
  const Eigen::Vector2d d = (p - c).cwiseQuotient(semi);
  return d.squaredNorm();
}

bool InEar(double x, double y) { return EllipseR2({std::abs(x), y}, kEarCentre, kEarSemi) < 1; }
bool InEye(double x, double y) { return EllipseR2({std::abs(x), y}, kEyeCentre, kEyeSemi) < 1; }
bool InHead(double x, double y, bool ears) {
  return std::abs(x) < HalfWidth(y) || (ears && InEar(x, y));
}

float Smoothstep(double e0, double e1, double v) {
  const double t = std::clamp((v - e0) / (e1 - e0), 0.0, 1.0);
  return static_cast<float>(t * t * (3 - 2 * t));
}

// The template vault's outer height, continued beyond its footprint with a gentle slope (the
// tissue beside and beyond the vault).
class VaultHeight {
 public:
  VaultHeight() : model_(SkullParams()) {}
  double operator()(double x, double y) const {
    const SkullParams& p = model_.params();
    const double yc = std::clamp(y, p.y_min_mm + 0.05, p.y_max_mm - 0.05);
    const double hw = 0.97 * model_.HalfWidth(yc);
    const double xc = std::clamp(x, -hw, hw);
    return model_.OuterHeight(xc, yc) - 0.5 * std::abs(x - xc) - 0.4 * std::abs(y - yc);
  }

 private:
  SkullModel model_;
};

struct Random {
  uint64_t seed;
  double operator()(uint64_t stream, uint64_t i, uint64_t k) const {
    return ToUnit(HashKey(seed, stream, Stream::kTexture, i, k));
  }
};

cv::Vec3b Bgr(const Eigen::Vector3f& rgb) {
  return {cv::saturate_cast<uint8_t>(rgb.z() * 255), cv::saturate_cast<uint8_t>(rgb.y() * 255),
          cv::saturate_cast<uint8_t>(rgb.x() * 255)};
}
cv::Scalar BgrScalar(const Eigen::Vector3f& rgb) {
  return {rgb.z() * 255.0, rgb.y() * 255.0, rgb.x() * 255.0};
}

Eigen::Vector3f Mix(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float t) {
  return a + t * (b - a);
}

// The coat's undercoat (between the strands) and its strands' colours at a draw u in [0, 1).
Eigen::Vector3f Undercoat(Coat c) {
  switch (c) {
    case Coat::kBlack:
      return {0.030f, 0.027f, 0.026f};
    case Coat::kAgouti:
      return {0.075f, 0.060f, 0.045f};
    case Coat::kWhite:
      return {0.62f, 0.58f, 0.55f};
    case Coat::kGrey:
      return {0.20f, 0.20f, 0.21f};
  }
  return {0, 0, 0};
}

Eigen::Vector3f StrandColour(Coat c, double u, double along) {
  switch (c) {
    case Coat::kBlack:
      return Eigen::Vector3f(0.035f, 0.032f, 0.03f) * static_cast<float>(0.7 + 2.2 * u * u);
    case Coat::kAgouti: {
      // Agouti hair: a dark shaft with a yellow-brown band below a dark tip.
      const bool band = along > 0.55 && along < 0.85;
      const Eigen::Vector3f dark(0.06f, 0.05f, 0.04f), yellow(0.50f, 0.37f, 0.20f);
      return (band ? yellow : dark) * static_cast<float>(0.65 + 0.7 * u);
    }
    case Coat::kWhite:
      return Eigen::Vector3f(0.93f, 0.91f, 0.86f) * static_cast<float>(0.8 + 0.2 * u);
    case Coat::kGrey:
      return Eigen::Vector3f(0.33f, 0.33f, 0.34f) * static_cast<float>(0.75 + 0.7 * u);
  }
  return {0, 0, 0};
}

constexpr int kAround = 320, kFloorRings = 18, kSkinRings = 64;

// The opening's outline and the heights of the floor and the skin, drawn once from the head's
// seed and shared by the mesh and its texture.
struct HeadShape {
  explicit HeadShape(const HeadParams& params)
      : p(params),
        rnd{params.seed},
        c(params.opening_center_mm),
        semi(params.opening_mm),
        ph1(2 * kPi * rnd(6, 0, 0)),
        ph2(2 * kPi * rnd(6, 0, 1)),
        ph3(2 * kPi * rnd(6, 0, 2)) {}

  // The opening's edge point at angle a, and the outline reached along the same ray.
  // The cut is not a true ellipse: its radius wanders by a few per cent around it.
  double Wobble(double a) const {
    return 1 + 0.035 * std::sin(3 * a + ph1) + 0.025 * std::sin(5 * a + ph2) +
           0.012 * std::sin(11 * a + ph3);
  }
  Eigen::Vector2d Edge(double a) const {
    const double w = Wobble(a);
    return Eigen::Vector2d(c.x() + w * semi.x() * std::cos(a), c.y() + w * semi.y() * std::sin(a));
  }
  // Heights: the floor of the opening below the template vault; the skin from its cut (lifted
  // over the vault, with the retracted fold) falling to the head's sides; ears and eyes raised.
  double FloorZ(double x, double y) const { return vault(x, y) - 0.8; }
  double SkinZ(const Eigen::Vector2d& e, double d, double t, double x, double y) const {
    double z = vault(e.x(), e.y()) + p.skin_lift_mm + 0.3 * std::exp(-std::pow((d - 0.7) / 0.6, 2));
    z -= 5.0 * t * t;
    if (p.ears && InEar(x, y)) z += 0.6;
    const double eye = EllipseR2({std::abs(x), y}, kEyeCentre, kEyeSemi);
    if (p.eyes && eye < 1) z += 0.5 * std::sqrt(1 - eye);
    return z;
  }

  const HeadParams& p;
  const VaultHeight vault;
  const Random rnd;
  const Eigen::Vector2d c, semi;
  const double ph1, ph2, ph3;
};

// How far the skin reaches beyond the cut along each of the kAround rays, to the head's outline.
std::vector<double> OutlineReach(const HeadShape& h) {
  std::vector<double> reach(kAround);
  for (int k = 0; k < kAround; ++k) {
    const double a = 2 * kPi * k / kAround;
    const Eigen::Vector2d e = h.Edge(a), dir = (e - h.c).normalized();
    double lo = 0, hi = 0.25;
    while (hi < kReachMm && InHead(e.x() + hi * dir.x(), e.y() + hi * dir.y(), h.p.ears)) {
      lo = hi;
      hi += 0.25;
    }
    for (int i = 0; i < 20 && hi < kReachMm; ++i) {
      const double m = (lo + hi) / 2;
      (InHead(e.x() + m * dir.x(), e.y() + m * dir.y(), h.p.ears) ? lo : hi) = m;
    }
    reach[k] = std::max(lo, 0.5);
  }
  return reach;
}

int AddVertex(double x, double y, double z, TriangleMesh* m) {
  m->vertices_mm.emplace_back(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z));
  return static_cast<int>(m->vertices_mm.size()) - 1;
}

// A band of quads between two rings of kAround vertices (oriented below, by the sheet).
void AddBand(int ring0, int ring1, TriangleMesh* m) {
  for (int k = 0; k < kAround; ++k) {
    const int k1 = (k + 1) % kAround;
    m->faces.emplace_back(ring0 + k, ring1 + k1, ring0 + k1);
    m->faces.emplace_back(ring0 + k, ring1 + k, ring1 + k1);
  }
}

// Floor: centre, then rings out to the edge.
void AddFloor(const HeadShape& h, TriangleMesh* m) {
  const Eigen::Vector2d& c = h.c;
  const int centre = AddVertex(c.x(), c.y(), h.FloorZ(c.x(), c.y()), m);
  std::vector<int> floor_ring(kFloorRings + 1);
  for (int r = 1; r <= kFloorRings; ++r) {
    floor_ring[r] = static_cast<int>(m->vertices_mm.size());
    const double f = static_cast<double>(r) / kFloorRings;
    for (int k = 0; k < kAround; ++k) {
      const Eigen::Vector2d q = c + f * (h.Edge(2 * kPi * k / kAround) - c);
      AddVertex(q.x(), q.y(), h.FloorZ(q.x(), q.y()), m);
    }
  }
  for (int k = 0; k < kAround; ++k)
    m->faces.emplace_back(centre, floor_ring[1] + k, floor_ring[1] + (k + 1) % kAround);
  for (int r = 1; r < kFloorRings; ++r) AddBand(floor_ring[r], floor_ring[r + 1], m);
}

// The cut: a wall from the floor's edge up to the skin, its own vertices (sharp normals).
// Returns the wall's faces, [first, end).
std::pair<size_t, size_t> AddWall(const HeadShape& h, TriangleMesh* m) {
  const int wall_lo = static_cast<int>(m->vertices_mm.size());
  for (int k = 0; k < kAround; ++k) {
    const Eigen::Vector2d e = h.Edge(2 * kPi * k / kAround);
    AddVertex(e.x(), e.y(), h.FloorZ(e.x(), e.y()), m);
  }
  const int wall_hi = static_cast<int>(m->vertices_mm.size());
  for (int k = 0; k < kAround; ++k) {
    const Eigen::Vector2d e = h.Edge(2 * kPi * k / kAround);
    AddVertex(e.x(), e.y(), h.SkinZ(e, 0, 0, e.x(), e.y()), m);
  }
  const size_t wall_first = m->faces.size();
  AddBand(wall_lo, wall_hi, m);
  return {wall_first, m->faces.size()};
}

// Skin: rings from the cut to the outline, denser near the cut.
void AddSkin(const HeadShape& h, const std::vector<double>& reach, TriangleMesh* m) {
  std::vector<int> skin_ring(kSkinRings + 1);
  for (int j = 0; j <= kSkinRings; ++j) {
    skin_ring[j] = static_cast<int>(m->vertices_mm.size());
    const double t = std::pow(static_cast<double>(j) / kSkinRings, 1.7);
    for (int k = 0; k < kAround; ++k) {
      const double a = 2 * kPi * k / kAround;
      const Eigen::Vector2d e = h.Edge(a), dir = (e - h.c).normalized();
      const double d = t * reach[k];
      const Eigen::Vector2d q = e + d * dir;
      AddVertex(q.x(), q.y(), h.SkinZ(e, d, t, q.x(), q.y()), m);
    }
  }
  for (int j = 0; j < kSkinRings; ++j) AddBand(skin_ring[j], skin_ring[j + 1], m);
}

// Whiskers: thin ribbons from the snout's sides, sweeping out and back over whatever lies
// beside the head; their polylines are returned to be painted into the texture too, for their
// colour.
std::vector<std::vector<Eigen::Vector2d>> AddWhiskers(const HeadShape& h, TriangleMesh* m) {
  const Random& rnd = h.rnd;
  std::vector<std::vector<Eigen::Vector2d>> whisker_lines;
  for (int side = -1; side <= 1; side += 2) {
    for (int w = 0; w < h.p.whiskers; ++w) {
      const uint64_t id = static_cast<uint64_t>(w * 2 + (side > 0));
      const double root_y = kSnoutY - 2.0 - 3.0 * rnd(3, id, 0);
      const double root_x = side * (0.25 + 0.6 * rnd(3, id, 1)) * HalfWidth(root_y);
      const double length = 8 + 12 * rnd(3, id, 2), bend = 0.02 + 0.07 * rnd(3, id, 3);
      double heading = (-60 + 85 * rnd(3, id, 4)) * kPi / 180;  // from lateral, + rostral
      const double z0 = h.SkinZ(Eigen::Vector2d(root_x, root_y), 3, 0.3, root_x, root_y) + 0.15;
      std::vector<Eigen::Vector2d> line;
      Eigen::Vector2d q(root_x, root_y);
      const int segs = 24;
      const int first = static_cast<int>(m->vertices_mm.size());
      for (int i = 0; i <= segs; ++i) {
        const Eigen::Vector2d dir(side * std::cos(heading), std::sin(heading));
        const Eigen::Vector2d n(-dir.y(), dir.x());
        const double s = static_cast<double>(i) / segs;
        const double half = 0.5 * (0.05 - 0.035 * s);
        const double z = z0 + 0.9 * std::min(1.0, s * 4);
        AddVertex(q.x() + half * n.x(), q.y() + half * n.y(), z, m);
        AddVertex(q.x() - half * n.x(), q.y() - half * n.y(), z, m);
        line.push_back(q);
        q += (length / segs) * dir;
        heading -= bend * length / segs;  // curving caudally
      }
      for (int i = 0; i < segs; ++i) {
        const int a = first + 2 * i;
        m->faces.emplace_back(a, a + 1, a + 3);
        m->faces.emplace_back(a, a + 3, a + 2);
      }
      whisker_lines.push_back(std::move(line));
    }
  }
  return whisker_lines;
}

// Orientation: the floor, skin and whiskers face +z; the wall (faces [wall.first, wall.second))
// faces the opening at c. Then smooth normals within each sheet (the wall's vertices are its own).
void OrientAndSmooth(const Eigen::Vector2d& c, std::pair<size_t, size_t> wall, TriangleMesh* mesh) {
  TriangleMesh& m = *mesh;
  for (size_t f = 0; f < m.faces.size(); ++f) {
    Eigen::Vector3i& tri = m.faces[f];
    const Eigen::Vector3f a = m.vertices_mm[tri[0]], b = m.vertices_mm[tri[1]],
                          d = m.vertices_mm[tri[2]];
    const Eigen::Vector3f n = (b - a).cross(d - a);
    const bool is_wall = f >= wall.first && f < wall.second;
    const Eigen::Vector3f centroid = (a + b + d) / 3;
    const bool flip =
        is_wall ? n.head<2>().dot(c.cast<float>() - centroid.head<2>()) < 0 : n.z() < 0;
    if (flip) std::swap(tri[1], tri[2]);
  }
  m.normals.assign(m.vertices_mm.size(), Eigen::Vector3f::Zero());
  for (const Eigen::Vector3i& tri : m.faces) {
    const Eigen::Vector3f n = (m.vertices_mm[tri[1]] - m.vertices_mm[tri[0]])
                                  .cross(m.vertices_mm[tri[2]] - m.vertices_mm[tri[0]]);
    for (int i = 0; i < 3; ++i) m.normals[tri[i]] += n;
  }
  for (Eigen::Vector3f& n : m.normals) n = n.norm() > 0 ? n.normalized() : Eigen::Vector3f(0, 0, 1);
}

// The texture's raster over the mesh's (x, y) extent: texel (r, col) is centred at
// (lo.x + (col + 0.5) texel, hi.y - (r + 0.5) texel).
struct Texels {
  Eigen::Vector2d lo, hi;
  double texel = 0;
  int cols = 0, rows = 0;
  cv::Point2d ToPx(const Eigen::Vector2d& q) const {
    return cv::Point2d((q.x() - lo.x()) / texel - 0.5, (hi.y() - q.y()) / texel - 0.5);
  }
};

Texels TexelsOver(const TriangleMesh& m, double texel) {
  Texels t;
  Eigen::Vector2d lo(1e9, 1e9), hi(-1e9, -1e9);
  for (const Eigen::Vector3f& v : m.vertices_mm) {
    lo = lo.cwiseMin(v.head<2>().cast<double>());
    hi = hi.cwiseMax(v.head<2>().cast<double>());
  }
  lo -= Eigen::Vector2d(0.5, 0.5);
  hi += Eigen::Vector2d(0.5, 0.5);
  const int cols = static_cast<int>(std::ceil((hi.x() - lo.x()) / texel));
  const int rows = static_cast<int>(std::ceil((hi.y() - lo.y()) / texel));
  hi = lo + Eigen::Vector2d(cols * texel, rows * texel);
  t.lo = lo;
  t.hi = hi;
  t.texel = texel;
  t.cols = cols;
  t.rows = rows;
  return t;
}

// The base colours: muscle and fascia in the opening; the undercoat, ears, eyes and the cut
// skin's edge outside it. `fur_mask` marks the texels that strands may root in.
void PaintBase(const HeadShape& h, const Texels& t, cv::Mat* tex_out, cv::Mat* fur_mask_out) {
  const HeadParams& p = h.p;
  const Eigen::Vector2d &c = h.c, &semi = h.semi;
  const Eigen::Vector2d &lo = t.lo, &hi = t.hi;
  const double texel = t.texel;
  const int rows = t.rows, cols = t.cols;
  cv::Mat& tex = *tex_out;
  cv::Mat& fur_mask = *fur_mask_out;
  const uint64_t s32 = p.seed;
  const Eigen::Vector3f under = Undercoat(p.coat);
  const bool pale_coat = p.coat == Coat::kWhite;
  const Eigen::Vector3f skin_edge(0.46f, 0.41f, 0.43f), muscle(0.55f, 0.20f, 0.20f),
      fascia(0.78f, 0.66f, 0.64f);
  const Eigen::Vector3f ear =
      pale_coat ? Eigen::Vector3f(0.80f, 0.58f, 0.56f) : Eigen::Vector3f(0.52f, 0.43f, 0.43f);
  for (int r = 0; r < rows; ++r) {
    const double y = hi.y() - (r + 0.5) * texel;
    cv::Vec3b* row = tex.ptr<cv::Vec3b>(r);
    uint8_t* fm = fur_mask.ptr<uint8_t>(r);
    for (int col = 0; col < cols; ++col) {
      const double x = lo.x() + (col + 0.5) * texel;
      const double ang = std::atan2((y - c.y()) / semi.y(), (x - c.x()) / semi.x());
      const double rr = std::sqrt(EllipseR2({x, y}, c, semi)) / h.Wobble(ang);
      Eigen::Vector3f out;
      if (rr < 1) {
        // Temporal muscle with its fibres and fascia; redder near the vault's edge.
        const double a = std::atan2(y - c.y(), x - c.x());
        const double u = std::cos(a) * x + std::sin(a) * y, v = -std::sin(a) * x + std::cos(a) * y;
        const float fibre = SpeckleNoise(u / 8, v, 0.06, s32 ^ 0x3101ull);
        out = muscle * (0.75f + 0.5f * fibre);
        const float f = SpeckleNoise(x, y, 1.0, s32 ^ 0x3102ull);
        out = Mix(out, fascia, std::clamp((f - 0.5f) * 3.0f, 0.0f, 0.7f));
      } else {
        const Eigen::Vector2d e = h.Edge(ang);
        const double d = (rr - 1) * (e - c).norm();  // from the cut, about
        const float n = SpeckleNoise(x, y, 0.15, s32 ^ 0x3103ull);
        if (p.eyes && InEye(x, y)) {
          out = Eigen::Vector3f(0.025f, 0.02f, 0.025f);
        } else if (p.ears && InEar(x, y)) {
          const double er = EllipseR2({std::abs(x), y}, kEarCentre, kEarSemi);
          out = ear * (0.8f + 0.35f * n) * (1.0f - 0.35f * Smoothstep(0.7, 1.0, er));
        } else {
          out = under * (0.7f + 0.6f * n);
          fm[col] = 255;
        }
        // The cut skin's pale inner face, darkening into the coat.
        const double band = p.skin_edge_mm * (0.7 + 0.6 * SpeckleNoise(x, y, 0.8, s32 ^ 0x3104ull));
        if (d < band) {
          out = Mix(skin_edge * (0.85f + 0.3f * n), out, Smoothstep(0.6 * band, band, d));
          if (d < 0.7 * band) fm[col] = 0;
        }
      }
      row[col] = Bgr(out);
    }
  }
}

// Strands over the coat: roots spread over it, each following the coat's flow (caudal and
// outwards, turned by hair_angle_deg, with a slow swirl; pushed away from the cut near it).
void PaintStrands(const HeadShape& h, const Texels& t, const cv::Mat& fur_mask, cv::Mat* tex) {
  const HeadParams& p = h.p;
  const Random& rnd = h.rnd;
  const Eigen::Vector2d &c = h.c, &semi = h.semi;
  const Eigen::Vector2d &lo = t.lo, &hi = t.hi;
  const int rows = t.rows, cols = t.cols;
  const uint64_t s32 = p.seed;
  const double area = (hi.x() - lo.x()) * (hi.y() - lo.y());
  const auto strands = static_cast<uint64_t>(area * 40 * p.hair_density);
  const double turn = p.hair_angle_deg * kPi / 180;
  cv::Mat painted = tex->clone();
  for (uint64_t i = 0; i < strands; ++i) {
    Eigen::Vector2d q(lo.x() + rnd(4, i, 0) * (hi.x() - lo.x()),
                      lo.y() + rnd(4, i, 1) * (hi.y() - lo.y()));
    const cv::Point2d root = t.ToPx(q);
    const int rx = static_cast<int>(root.x), ry = static_cast<int>(root.y);
    if (rx < 0 || ry < 0 || rx >= cols || ry >= rows || !fur_mask.at<uint8_t>(ry, rx)) continue;
    const double len = p.hair_length_mm * (0.5 + 0.8 * rnd(4, i, 2));
    const double u = rnd(4, i, 3);
    const int segs = 4;
    for (int sgm = 0; sgm < segs; ++sgm) {
      const double rr =
          std::sqrt(EllipseR2(q, c, semi)) /
          h.Wobble(std::atan2((q.y() - c.y()) / semi.y(), (q.x() - c.x()) / semi.x()));
      const Eigen::Vector2d out_dir = (q - c).normalized();
      Eigen::Vector2d flow(0.6 * q.x() / (HalfWidth(q.y()) + 2), -1.0);
      flow = Eigen::Rotation2Dd(turn +
                                0.6 * (SpeckleNoise(q.x(), q.y(), 3.0, s32 ^ 0x3105ull) - 0.5)) *
             flow.normalized();
      const double near_cut = std::exp(-std::max(0.0, rr - 1) * 4);
      const Eigen::Vector2d dir = (flow + 1.5 * near_cut * out_dir).normalized();
      const Eigen::Vector2d next = q + (len / segs) * dir;
      const Eigen::Vector3f col = StrandColour(p.coat, u, (sgm + 0.5) / segs);
      cv::line(painted, t.ToPx(q), t.ToPx(next), BgrScalar(col), 1, cv::LINE_AA);
      q = next;
    }
  }
  // Strands stop at the cut (they lie on the skin).
  cv::Mat coat_area;
  cv::dilate(fur_mask, coat_area, cv::Mat(), cv::Point(-1, -1), 3);
  painted.copyTo(*tex, coat_area);
}

void PaintWhiskers(const HeadParams& p, const Texels& t,
                   const std::vector<std::vector<Eigen::Vector2d>>& whisker_lines, cv::Mat* tex) {
  const bool pale_coat = p.coat == Coat::kWhite;
  const Eigen::Vector3f whisker_colour =
      pale_coat ? Eigen::Vector3f(0.85f, 0.84f, 0.80f) : Eigen::Vector3f(0.06f, 0.055f, 0.05f);
  for (const auto& line : whisker_lines) {
    for (size_t i = 0; i + 1 < line.size(); ++i) {
      cv::line(*tex, t.ToPx(line[i]), t.ToPx(line[i + 1]), BgrScalar(whisker_colour),
               std::max(1, static_cast<int>(std::lround(0.05 / t.texel))), cv::LINE_AA);
    }
  }
}

}  // namespace

bool ParseCoat(const std::string& word, Coat* coat) {
  if (word == "black") {
    *coat = Coat::kBlack;
  } else if (word == "agouti") {
    *coat = Coat::kAgouti;
  } else if (word == "white") {
    *coat = Coat::kWhite;
  } else if (word == "grey") {
    *coat = Coat::kGrey;
  } else {
    return false;
  }
  return true;
}

TriangleMesh MakeHead(const HeadParams& p, Eigen::Vector3d* fur_point) {
  const HeadShape h(p);
  const std::vector<double> reach = OutlineReach(h);
  if (fur_point != nullptr) {
    const Eigen::Vector2d e = h.Edge(-kPi / 2), q = e + Eigen::Vector2d(0, -2.5);
    const double reach_caudal = reach[kAround * 3 / 4];
    *fur_point = {q.x(), q.y(), h.SkinZ(e, 2.5, 2.5 / reach_caudal, q.x(), q.y())};
  }
  TriangleMesh m;
  AddFloor(h, &m);
  const std::pair<size_t, size_t> wall = AddWall(h, &m);
  AddSkin(h, reach, &m);
  const std::vector<std::vector<Eigen::Vector2d>> whisker_lines = AddWhiskers(h, &m);
  OrientAndSmooth(h.c, wall, &m);

  // The texture over the mesh's (x, y) extent.
  const Texels t = TexelsOver(m, p.texel_mm);
  cv::Mat tex(t.rows, t.cols, CV_8UC3);
  cv::Mat fur_mask(t.rows, t.cols, CV_8U, cv::Scalar(0));
  PaintBase(h, t, &tex, &fur_mask);
  PaintStrands(h, t, fur_mask, &tex);
  PaintWhiskers(p, t, whisker_lines, &tex);
  m.material.texture = TextureKind::kImage;
  m.material.image = tex;
  m.material.planar = true;
  m.material.planar_min_mm = t.lo;
  m.material.planar_max_mm = t.hi;
  m.material.specular = 0.25;  // the coat's sheen
  m.material.shininess = 25;
  m.material.label = 0;
  return m;
}

}  // namespace twin::sim
