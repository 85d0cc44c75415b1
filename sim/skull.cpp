#include "sim/skull.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "sim/objects.hpp"
#include "sim/random.hpp"

namespace twin::sim {
namespace {

constexpr double kPi = std::numbers::pi;

double Lerp(double a, double b, double t) { return a + (b - a) * t; }

// Cubic Hermite through knots (y ascending) with slopes averaged from the neighbouring chords.
double HermiteProfile(const std::vector<Eigen::Vector2d>& k, double y) {
  const size_t n = k.size();
  if (y <= k.front().x()) return k.front().y();
  if (y >= k.back().x()) return k.back().y();
  size_t i = 0;
  while (k[i + 1].x() < y) ++i;
  auto slope = [&](size_t j) {
    const double left = j > 0 ? (k[j].y() - k[j - 1].y()) / (k[j].x() - k[j - 1].x()) : 0;
    const double right = j + 1 < n ? (k[j + 1].y() - k[j].y()) / (k[j + 1].x() - k[j].x()) : 0;
    if (j == 0) return right;
    if (j + 1 == n) return left;
    return 0.5 * (left + right);
  };
  const double h = k[i + 1].x() - k[i].x(), t = (y - k[i].x()) / h;
  const double t2 = t * t, t3 = t2 * t;
  return (2 * t3 - 3 * t2 + 1) * k[i].y() + (t3 - 2 * t2 + t) * h * slope(i) +
         (-2 * t3 + 3 * t2) * k[i + 1].y() + (t3 - t2) * h * slope(i + 1);
}

double SegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                       const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (p - (a + t * ab)).norm();
}

}  // namespace

SkullParams SkullParams::FromSeed(uint64_t seed) {
  SkullParams p;
  p.texture_seed = Mix64(seed + 0x51ull);
  if (seed == 0) return p;  // the template
  int k = 0;
  auto u = [&](double lo, double hi) {
    return Lerp(lo, hi, ToUnit(HashKey(seed, 0, Stream::kTexture, k++, 0x5ull)));
  };
  // Uniform draws with the strains' mean and standard deviation (half-range sqrt(3) sd); the
  // strains' sizes vary dimension by dimension, so `scale` stays 1.
  p.lambda_y_mm = -u(3.33, 4.81);
  p.rostral_drop_mm = u(1.29, 4.29);
  p.caudal_drop_mm = u(0.10, 1.49);
  p.lateral_drop_mm = u(1.00, 1.36);
  p.lateral_quartic = u(0.21, 0.63);
  p.bulge_mm = u(0.27, 0.45);
  p.half_width_mm = u(4.23, 4.95);
  p.y_max_mm = u(9.9, 13.9);
  p.y_min_mm = -u(6.8, 8.5);
  p.suture_half_width_mm = u(0.07, 0.12);
  p.groove_depth_mm = u(0.025, 0.06);
  p.coronal_curvature = u(0.05, 0.09);
  p.lambdoid_curvature = u(0.02, 0.06);
  p.suture_wiggle_mm = u(0.02, 0.07);
  p.suture_phase = u(0, 2 * kPi);
  p.thickness_base_mm = u(0.32, 0.35);
  p.thickness_suture_mm = u(0.60, 0.69);
  p.bone_color +=
      Eigen::Vector3f(static_cast<float>(u(-0.03, 0.03)), static_cast<float>(u(-0.03, 0.03)),
                      static_cast<float>(u(-0.03, 0.03)));
  p.vessels = static_cast<int>(u(3, 8));
  p.blood_spots = static_cast<int>(u(0, 6));
  return p;
}

SkullModel::SkullModel(const SkullParams& p) : p_(p) {
  const double s = p.scale, l = p.lambda_y_mm;
  // Midline heights: bregma and lambda level, the rostral and caudal drops of DESIGN.md, a
  // slight bulge between bregma and lambda, quadratic continuation to the ends.
  const double caudal_at = -7 * s, rostral_at = 8 * s;
  auto caudal = [&](double y) {
    return -p.caudal_drop_mm * std::pow((y - l) / (caudal_at - l), 2);
  };
  auto rostral = [&](double y) { return -p.rostral_drop_mm * std::pow(y / rostral_at, 2); };
  // End knots beyond the shape knots, so that the knots stay in order for any patch.
  const double y0 = std::min(p.y_min_mm, caudal_at - 0.5),
               y1 = std::max(p.y_max_mm, rostral_at + 0.5);
  knots_ = {{y0, caudal(y0)},
            {caudal_at, -p.caudal_drop_mm},
            {l, 0.0},
            {l / 2, p.bulge_mm},
            {0.0, 0.0},
            {rostral_at / 2, rostral(rostral_at / 2)},
            {rostral_at, -p.rostral_drop_mm},
            {y1, rostral(y1)}};
  // Vessels: meandering polylines across the parietal and frontal bones.
  for (int v = 0; v < p.vessels; ++v) {
    auto r = [&](int k) { return ToUnit(HashKey(p.texture_seed, 1, Stream::kTexture, v, k)); };
    const double side = r(0) < 0.5 ? -1 : 1;
    const double x0 = side * Lerp(0.8, 0.9 * p.half_width_mm, r(1)),
                 y0 = Lerp(p.y_min_mm * 0.8, p.y_max_mm * 0.6, r(2));
    const double heading = Lerp(-kPi, kPi, r(3)), length = Lerp(3, 8, r(4)),
                 freq = Lerp(0.5, 1.5, r(5));
    std::vector<Eigen::Vector2d> line;
    for (int i = 0; i <= 40; ++i) {
      const double t = length * i / 40.0;
      const double wiggle = 0.4 * std::sin(freq * t + 6 * r(6));
      line.emplace_back(x0 + t * std::cos(heading) - wiggle * std::sin(heading),
                        y0 + t * std::sin(heading) + wiggle * std::cos(heading));
    }
    vessels_.push_back(std::move(line));
  }
  for (int b = 0; b < p.blood_spots; ++b) {
    auto r = [&](int k) { return ToUnit(HashKey(p.texture_seed, 2, Stream::kTexture, b, k)); };
    const double y = Lerp(p.y_min_mm * 0.7, p.y_max_mm * 0.7, r(0));
    spots_.emplace_back(Lerp(-0.8, 0.8, r(1)) * HalfWidth(y), y, Lerp(0.05, 0.18, r(2)));
  }
}

double SkullModel::HalfWidth(double y) const {
  const double yw = p_.widest_y_mm * p_.scale;
  const double t = y > yw ? (y - yw) / (p_.y_max_mm - yw) : (y - yw) / (p_.y_min_mm - yw);
  return p_.half_width_mm * (1 - (y > yw ? p_.rostral_taper : p_.caudal_taper) * t * t);
}

bool SkullModel::Contains(double x, double y) const {
  return y >= p_.y_min_mm && y <= p_.y_max_mm && std::abs(x) <= HalfWidth(y);
}

double SkullModel::Midline(double y) const { return HermiteProfile(knots_, y); }

double SkullModel::SagittalX(double y) const {
  return p_.suture_wiggle_mm *
         (std::sin(2.3 * y + p_.suture_phase) + 0.5 * std::sin(5.1 * y + 2 * p_.suture_phase));
}

double SkullModel::SutureDistance(double x, double y) const {
  const double l = p_.lambda_y_mm;
  // Midline sutures (interfrontal rostral of bregma, sagittal to lambda).
  double d = y >= l ? std::abs(x - SagittalX(y)) : std::hypot(x - SagittalX(l), y - l);
  // Coronal and lambdoid: vertical distance to y = f(x), divided by the curve's secant.
  const double kc = p_.coronal_curvature, kl = p_.lambdoid_curvature;
  d = std::min(d, std::abs(y - kc * x * x) / std::sqrt(1 + 4 * kc * kc * x * x));
  d = std::min(d, std::abs(y - (l + kl * x * x)) / std::sqrt(1 + 4 * kl * kl * x * x));
  return d;
}

uint8_t SkullModel::Label(double x, double y) const {
  const double w = p_.suture_half_width_mm, l = p_.lambda_y_mm;
  const double coronal = p_.coronal_curvature * x * x, lambdoid = l + p_.lambdoid_curvature * x * x;
  const double kc = p_.coronal_curvature, kl = p_.lambdoid_curvature;
  if (std::abs(y - coronal) / std::sqrt(1 + 4 * kc * kc * x * x) < w) return 3;
  if (std::abs(y - lambdoid) / std::sqrt(1 + 4 * kl * kl * x * x) < w) return 4;
  const double mx = SagittalX(y);
  if (std::abs(x - mx) < w) {
    if (y > coronal) return 1;
    if (y > lambdoid) return 2;
    return 0;
  }
  if (y < coronal && y > lambdoid) return x < mx ? 5 : 6;
  return 0;
}

double SkullModel::OuterHeight(double x, double y) const {
  // q 4^2 + r 4^4 = the lateral drop at 4 mm.
  const double q = (1 - p_.lateral_quartic) * p_.lateral_drop_mm / 16,
               r = p_.lateral_quartic * p_.lateral_drop_mm / 256;
  const double x2 = x * x;
  const double sigma = p_.suture_half_width_mm;
  const double d = SutureDistance(x, y);
  return Midline(y) - q * x2 - r * x2 * x2 -
         p_.groove_depth_mm * std::exp(-(d * d) / (sigma * sigma));
}

double SkullModel::Thickness(double x, double y) const {
  const double local =
      p_.thickness_base_mm + 0.12 * (SpeckleNoise(x, y, 1.5, p_.texture_seed) - 0.5);
  const double d = SutureDistance(x, y), s = 3 * p_.suture_half_width_mm;
  return std::clamp(local + (p_.thickness_suture_mm - local) * std::exp(-(d * d) / (s * s)), 0.27,
                    0.70);
}

Eigen::Vector3d SkullModel::OuterNormal(double x, double y) const {
  constexpr double h = 1e-4;
  const double dx = (OuterHeight(x + h, y) - OuterHeight(x - h, y)) / (2 * h);
  const double dy = (OuterHeight(x, y + h) - OuterHeight(x, y - h)) / (2 * h);
  return Eigen::Vector3d(-dx, -dy, 1).normalized();
}

Eigen::Vector3f BoneColor(const SkullParams& p) {
  // Fresh bone: pale red where the blood in it and the vessels beneath show through the thin,
  // wet bone.
  const Eigen::Vector3f fresh(0.80f, 0.42f, 0.38f);
  Eigen::Vector3f c = p.bone_color;
  if (p.pinkness > 0) c += static_cast<float>(p.pinkness) * (fresh - c);
  return c;
}

Eigen::Vector3f SkullModel::BoneAlbedo(double x, double y) const {
  Eigen::Vector3f c = BoneColor(p_);
  // Unevenly: a redder or paler patch every millimetre or two.
  if (p_.mottle > 0) {
    const double n = SpeckleNoise(x, y, 1.5, p_.texture_seed ^ 0x5151ull);
    const auto red = static_cast<float>(std::clamp(p_.mottle * (2 * n - 1) * 2.2, -0.6, 0.6));
    if (red > 0) {  // redder: less green and blue
      c.y() *= 1 - red;
      c.z() *= 1 - red;
    } else {  // paler: back towards the dry bone's colour
      c += -red * (p_.bone_color - c);
    }
  }
  return c * (0.72f + 0.28f * SpeckleNoise(x, y, 0.1, p_.texture_seed ^ 0x77ull));
}

void SkullAppearance::ApplyTo(SkullParams* p) const {
  if (pinkness) p->pinkness = *pinkness;
  if (mottle) p->mottle = *mottle;
  if (suture_contrast) p->suture_contrast = *suture_contrast;
  if (suture_half_width_mm) p->suture_half_width_mm = *suture_half_width_mm;
  if (vessels) p->vessels = *vessels;
  if (blood_spots) p->blood_spots = *blood_spots;
  if (texture_seed) p->texture_seed = *texture_seed;
  if (translucency) p->translucency = *translucency;
  if (parietal_pallor) p->parietal_pallor = *parietal_pallor;
  if (brain_vessels) p->brain_vessels = *brain_vessels;
  if (suture_blood) p->suture_blood = *suture_blood;
  if (dry_patches) p->dry_patches = *dry_patches;
  if (blood_pools) p->blood_pools = *blood_pools;
}

Eigen::Vector3f SkullModel::Albedo(double x, double y) const {
  Eigen::Vector3f c = BoneAlbedo(x, y);
  const double d = SutureDistance(x, y), s = p_.suture_half_width_mm;
  c *= static_cast<float>(1 - p_.suture_contrast * std::exp(-(d * d) / (s * s)));
  double dv = 1e9;
  for (const auto& line : vessels_) {
    for (size_t i = 0; i + 1 < line.size(); ++i)
      dv = std::min(dv, SegmentDistance({x, y}, line[i], line[i + 1]));
  }
  const auto vessel = static_cast<float>(std::exp(-(dv * dv) / (0.035 * 0.035)));
  c += vessel * (Eigen::Vector3f(0.68f, 0.30f, 0.27f) - c);
  for (const Eigen::Vector3d& s : spots_) {
    const double d2 = (Eigen::Vector2d(x, y) - s.head<2>()).squaredNorm() / (s.z() * s.z());
    if (d2 < 9)
      c += static_cast<float>(std::exp(-d2 * d2)) * (Eigen::Vector3f(0.45f, 0.08f, 0.07f) - c);
  }
  return c;
}

Eigen::Vector3d SkullModel::Bregma() const { return {0, 0, OuterHeight(0, 0)}; }

Eigen::Vector3d SkullModel::Lambda() const {
  const double x = SagittalX(p_.lambda_y_mm);
  return {x, p_.lambda_y_mm, OuterHeight(x, p_.lambda_y_mm)};
}

Skull GenerateSkull(uint64_t seed, int grid, int texture_rows) {
  return GenerateSkull(SkullParams::FromSeed(seed), grid, texture_rows);
}

Skull GenerateSkull(const SkullParams& params, int grid, int texture_rows) {
  Skull skull;
  skull.params = params;
  const SkullModel model(skull.params);
  const SkullParams& p = skull.params;
  const int g = std::max(grid, 8);
  skull.grid_cols = skull.grid_rows = g + 1;
  skull.uv_min_mm = {-p.half_width_mm, p.y_min_mm};
  skull.uv_max_mm = {p.half_width_mm, p.y_max_mm};
  const Eigen::Vector2d span = skull.uv_max_mm - skull.uv_min_mm;
  TriangleMesh& m = skull.mesh;
  const int n = (g + 1) * (g + 1);
  m.vertices_mm.resize(2 * n);
  m.normals.resize(2 * n);
  m.uvs.resize(2 * n);
  auto idx = [&](int i, int j) { return j * (g + 1) + i; };
  for (int j = 0; j <= g; ++j) {
    const double y = p.y_min_mm + span.y() * j / g;
    for (int i = 0; i <= g; ++i) {
      const double x = model.HalfWidth(y) * (2.0 * i / g - 1);
      const Eigen::Vector3d outer(x, y, model.OuterHeight(x, y));
      const Eigen::Vector3d normal = model.OuterNormal(x, y);
      const Eigen::Vector2f uv(static_cast<float>((x - skull.uv_min_mm.x()) / span.x()),
                               static_cast<float>((y - skull.uv_min_mm.y()) / span.y()));
      m.vertices_mm[idx(i, j)] = outer.cast<float>();
      m.normals[idx(i, j)] = normal.cast<float>();
      m.uvs[idx(i, j)] = uv;
      m.vertices_mm[n + idx(i, j)] = (outer - model.Thickness(x, y) * normal).cast<float>();
      m.normals[n + idx(i, j)] = (-normal).cast<float>();
      m.uvs[n + idx(i, j)] = uv;
    }
  }
  for (int j = 0; j < g; ++j) {
    for (int i = 0; i < g; ++i) {
      const int a = idx(i, j), b = idx(i + 1, j), c = idx(i + 1, j + 1), d = idx(i, j + 1);
      m.faces.emplace_back(a, b, c);  // outer: counter-clockwise seen from +z
      m.faces.emplace_back(a, c, d);
      m.faces.emplace_back(n + a, n + c, n + b);  // inner: facing down, into the skull
      m.faces.emplace_back(n + a, n + d, n + c);
    }
  }
  // The rim joins the boundary loops (counter-clockwise seen from +z) of both surfaces.
  std::vector<int> loop;
  for (int i = 0; i < g; ++i) loop.push_back(idx(i, 0));
  for (int j = 0; j < g; ++j) loop.push_back(idx(g, j));
  for (int i = g; i > 0; --i) loop.push_back(idx(i, g));
  for (int j = g; j > 0; --j) loop.push_back(idx(0, j));
  for (size_t k = 0; k < loop.size(); ++k) {
    const int oa = loop[k], ob = loop[(k + 1) % loop.size()];
    m.faces.emplace_back(oa, n + oa, n + ob);
    m.faces.emplace_back(oa, n + ob, ob);
  }
  // Textures over the (x, y) extent; v = 0 is the bottom row (caudal end).
  cv::Mat color, labels;
  BakeTextures(model, skull.uv_min_mm, skull.uv_max_mm, std::max(texture_rows, 16), &color, &labels,
               &skull.thickness_mm);
  m.material.texture = TextureKind::kImage;
  m.material.image = color;
  m.material.label_image = labels;
  m.material.specular = 0.35;
  m.material.shininess = 60;
  skull.landmarks["bregma"] = model.Bregma();
  skull.landmarks["lambda"] = model.Lambda();
  return skull;
}

namespace {

float Smoothstep01(float t) {
  t = std::clamp(t, 0.0f, 1.0f);
  return t * t * (3 - 2 * t);
}

// Living bone over a baked colour image (linear RGB as CV_32FC3, rows from hi.y down), where
// `vault` is set: the brain and its vessels through the bone, blood in the sutures, dry patches,
// pools and smears of blood. Vessel and pool shapes are drawn at the texture's resolution.
void ApplyLivingBone(const SkullModel& model, const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                     const cv::Mat& vault, cv::Mat* rgb) {
  const SkullParams& p = model.params();
  const int rows = rgb->rows, cols = rgb->cols;
  const Eigen::Vector2d span = hi - lo;
  const double px_mm = span.y() / rows;
  auto to_px = [&](const Eigen::Vector2d& q) {
    return cv::Point2d((q.x() - lo.x()) / span.x() * cols - 0.5,
                       (1 - (q.y() - lo.y()) / span.y()) * rows - 0.5);
  };
  auto r = [&](uint64_t stream, uint64_t i, uint64_t k) {
    return ToUnit(HashKey(p.texture_seed, 100 + stream, Stream::kTexture, i, k));
  };
  // Surface veins of the brain, drawn as a tree from the sagittal sinus outwards: each vein
  // wanders laterally and branches once or twice, thinner at every level.
  cv::Mat veins(rows, cols, CV_32F, cv::Scalar(0));
  auto thick = [&](double mm) { return std::max(1, static_cast<int>(std::lround(mm / px_mm))); };
  std::function<void(Eigen::Vector2d, double, double, double, int, uint64_t)> grow =
      [&](Eigen::Vector2d q, double heading, double width, double length, int level, uint64_t id) {
        const int segs = std::max(3, static_cast<int>(length / 0.25));
        for (int i = 0; i < segs; ++i) {
          heading += (r(1, id, i) - 0.5) * 0.7;
          const Eigen::Vector2d next =
              q + (length / segs) * Eigen::Vector2d(std::cos(heading), std::sin(heading));
          cv::line(veins, to_px(q), to_px(next), cv::Scalar(1.0), thick(width), cv::LINE_AA);
          if (level < 2 && r(2, id, i) < 0.12) {
            const double side = r(3, id, i) < 0.5 ? -1 : 1;
            grow(next, heading + side * (0.5 + 0.6 * r(4, id, i)), width * 0.6, length * 0.55,
                 level + 1, id * 31 + i + 1);
          }
          q = next;
        }
      };
  const double yl = p.lambda_y_mm;
  for (int v = 0; v < p.brain_vessels; ++v) {
    const double side = v % 2 == 0 ? -1 : 1;
    const double y0 = yl + 0.3 + (p.y_max_mm * 0.45 - yl) * r(0, v, 0);
    const double heading = side > 0 ? (-0.5 + 1.3 * r(0, v, 1)) : (kPi + 0.5 - 1.3 * r(0, v, 1));
    grow({model.SagittalX(y0), y0}, heading, 0.035 + 0.045 * r(0, v, 2), 2.0 + 3 * r(0, v, 3), 0,
         static_cast<uint64_t>(v + 1) * 1000003);
  }
  cv::GaussianBlur(veins, veins, cv::Size(), std::max(0.5, 0.045 / px_mm));
  // Dry patches: value noise over 1.2 mm above a threshold that gives the share asked for.
  const double dry_cut = 1 - p.dry_patches;
  // Pools and smears: elongated blobs with a ragged edge.
  struct Pool {
    Eigen::Vector2d c, axis;
    double len, wid;
  };
  std::vector<Pool> pools;
  for (int b = 0; b < p.blood_pools; ++b) {
    const double y = Lerp(p.y_min_mm * 0.8, p.y_max_mm * 0.6, r(5, b, 0));
    const double a = 2 * kPi * r(5, b, 1);
    pools.push_back({{Lerp(-0.85, 0.85, r(5, b, 2)) * model.HalfWidth(y), y},
                     {std::cos(a), std::sin(a)},
                     0.15 + 1.2 * r(5, b, 3) * r(5, b, 3),
                     0.08 + 0.25 * r(5, b, 4)});
  }
  const Eigen::Vector3f pale(0.90f, 0.80f, 0.84f), brain_dark(0.50f, 0.26f, 0.34f);
  const Eigen::Vector3f brain(0.60f, 0.38f, 0.44f), vein(0.45f, 0.10f, 0.16f),
      suture_red(0.40f, 0.10f, 0.14f), dry(0.86f, 0.80f, 0.80f), blood(0.30f, 0.03f, 0.05f);
  const double sw = p.suture_half_width_mm;
  for (int row = 0; row < rows; ++row) {
    const double y = lo.y() + span.y() * (1 - (row + 0.5) / rows);
    cv::Vec3f* out = rgb->ptr<cv::Vec3f>(row);
    const uint8_t* on = vault.ptr<uint8_t>(row);
    const float* vn = veins.ptr<float>(row);
    for (int col = 0; col < cols; ++col) {
      if (!on[col]) continue;
      const double x = lo.x() + span.x() * (col + 0.5) / cols;
      Eigen::Vector3f c(out[col][0], out[col][1], out[col][2]);
      if (p.translucency > 0) {
        // Thinner bone shows more of the brain; the sinuses under the sagittal and lambdoid
        // sutures and the veins show as darker, blurred red-purple.
        const double th = model.Thickness(x, y);
        const auto w =
            static_cast<float>(p.translucency * std::clamp(1.25 - (th - 0.27) / 0.35, 0.2, 1.0));
        c += 0.8f * w * (brain - c);
        const double dm = std::abs(x - model.SagittalX(y));
        const double dl = std::abs(y - (yl + p.lambdoid_curvature * x * x));
        float sinus = 0;
        if (y > yl - 0.2) sinus = std::max(sinus, static_cast<float>(std::exp(-dm * dm / 0.08)));
        if (std::abs(x) < 4.5)
          sinus = std::max(sinus, static_cast<float>(std::exp(-dl * dl / 0.08)));
        if (p.parietal_pallor > 0) {
          // The parietal plates pale, darkening over the last half millimetre to their sutures;
          // unevenly, in blotches a millimetre or two across.
          const uint8_t l = model.Label(x, y);
          if (l == 5 || l == 6) {
            const double d = model.SutureDistance(x, y);
            const float n = 0.7f * SpeckleNoise(x, y, 1.1, p.texture_seed ^ 0x9a1eull) +
                            0.3f * SpeckleNoise(x, y, 0.35, p.texture_seed ^ 0x9a1full);
            const float rim = Smoothstep01(static_cast<float>((d - 0.1) / 0.8));
            const float w = static_cast<float>(p.parietal_pallor) * rim *
                            std::clamp(0.6f + 3.0f * (n - 0.5f), 0.0f, 1.0f);
            c += w * (pale - c);
          } else if (l == 0) {
            // The frontal and interparietal bone: the brain darker through it.
            c += 0.35f * static_cast<float>(p.parietal_pallor) * (brain_dark - c);
          }
        }
        // The sinuses: wide and soft under the midline and lambdoid sutures.
        const float vw = std::min(1.0f, 0.35f * sinus + 0.8f * vn[col]);
        c += static_cast<float>(p.translucency) * 0.8f * vw * (vein - c);
      }
      if (p.suture_blood > 0) {
        const double d = model.SutureDistance(x, y);
        const auto w = static_cast<float>(p.suture_blood * std::exp(-(d * d) / (2.2 * sw * sw)));
        c += 0.85f * w * (suture_red - c);
      }
      if (p.dry_patches > 0) {
        const float n = SpeckleNoise(x, y, 1.2, p.texture_seed ^ 0xd171ull);
        const float w = std::clamp((n - static_cast<float>(dry_cut)) * 8.0f, 0.0f, 1.0f);
        c += 0.8f * w * (dry - c);
      }
      for (const Pool& pl : pools) {
        const Eigen::Vector2d d(x - pl.c.x(), y - pl.c.y());
        const double u = d.dot(pl.axis) / pl.len,
                     v = (d.x() * -pl.axis.y() + d.y() * pl.axis.x()) / pl.wid;
        const double q2 = u * u + v * v;
        if (q2 > 4) continue;
        const double ragged = 0.75 + 0.5 * SpeckleNoise(x, y, 0.08, p.texture_seed ^ 0xb100ull);
        const float w = std::clamp(static_cast<float>((ragged - q2) * 3), 0.0f, 1.0f);
        c += 0.9f * w * (blood * (0.8f + 0.4f * static_cast<float>(std::min(1.0, q2))) - c);
      }
      out[col] = {c.x(), c.y(), c.z()};
    }
  }
}

bool LivingBone(const SkullParams& p) {
  return p.translucency > 0 || p.parietal_pallor > 0 || p.brain_vessels > 0 || p.suture_blood > 0 ||
         p.dry_patches > 0 || p.blood_pools > 0;
}

}  // namespace

void BakeTextures(const SkullModel& model, const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                  int rows, cv::Mat* color, cv::Mat* labels, cv::Mat* thickness,
                  const SkullSurface* vault) {
  const Eigen::Vector2d span = hi - lo;
  const int cols = std::max(16, static_cast<int>(std::lround(rows * span.x() / span.y())));
  color->create(rows, cols, CV_8UC3);
  labels->create(rows, cols, CV_8U);
  if (thickness != nullptr) thickness->create(rows, cols, CV_32F);
  const bool living = LivingBone(model.params());
  cv::Mat rgb, vault_mask;
  if (living) {
    rgb.create(rows, cols, CV_32FC3);
    vault_mask.create(rows, cols, CV_8U);
  }
  for (int r = 0; r < rows; ++r) {
    const double y = lo.y() + span.y() * (1 - (r + 0.5) / rows);
    for (int c = 0; c < cols; ++c) {
      const double x = lo.x() + span.x() * (c + 0.5) / cols;
      const bool on_vault = vault == nullptr || vault->Contains(x, y);
      const Eigen::Vector3f a = (on_vault ? model.Albedo(x, y) : model.BoneAlbedo(x, y)) * 255.0f;
      if (living) {
        rgb.at<cv::Vec3f>(r, c) = {a.x() / 255.0f, a.y() / 255.0f, a.z() / 255.0f};
        vault_mask.at<uint8_t>(r, c) = on_vault ? 255 : 0;
      }
      color->at<cv::Vec3b>(r, c) =
          cv::Vec3b(cv::saturate_cast<uint8_t>(a.z()), cv::saturate_cast<uint8_t>(a.y()),
                    cv::saturate_cast<uint8_t>(a.x()));
      labels->at<uint8_t>(r, c) =
          vault == nullptr ? model.Label(x, y) : (on_vault ? vault->Label(x, y) : 0);
      if (thickness != nullptr)
        thickness->at<float>(r, c) = static_cast<float>(model.Thickness(x, y));
    }
  }
  if (living) {
    ApplyLivingBone(model, lo, hi, vault_mask, &rgb);
    for (int r = 0; r < rows; ++r) {
      for (int c = 0; c < cols; ++c) {
        const cv::Vec3f& a = rgb.at<cv::Vec3f>(r, c);
        color->at<cv::Vec3b>(r, c) = cv::Vec3b(cv::saturate_cast<uint8_t>(a[2] * 255.0f),
                                               cv::saturate_cast<uint8_t>(a[1] * 255.0f),
                                               cv::saturate_cast<uint8_t>(a[0] * 255.0f));
      }
    }
  }
}

void TextureFromLandmarks(TriangleMesh* mesh, double bregma_lambda_mm, int texture_rows) {
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
  for (const Eigen::Vector3f& v : mesh->vertices_mm) {
    lo = lo.cwiseMin(v.head<2>().cast<double>());
    hi = hi.cwiseMax(v.head<2>().cast<double>());
  }
  SkullParams p;  // the template, fitted to the landmarks and the mesh's extent
  p.scale = bregma_lambda_mm / 4.2;
  p.lambda_y_mm = -bregma_lambda_mm;
  p.y_min_mm = lo.y();
  p.y_max_mm = hi.y();
  p.half_width_mm = std::max(std::abs(lo.x()), std::abs(hi.x()));
  const SkullModel model(p);
  Material& m = mesh->material;
  BakeTextures(model, lo, hi, texture_rows, &m.image, &m.label_image, nullptr);
  m.texture = TextureKind::kImage;
  m.planar = true;
  m.planar_min_mm = lo;
  m.planar_max_mm = hi;
}

LabeledCloud SampleCloudA(const SkullSurface& s, double spacing_mm) {
  LabeledCloud cloud;
  const Eigen::Vector2d lo = s.ExtentMin(), hi = s.ExtentMax();
  const auto cols = static_cast<int>(std::floor((hi.x() - lo.x()) / spacing_mm + 1e-9)),
             rows = static_cast<int>(std::floor((hi.y() - lo.y()) / spacing_mm + 1e-9));
  for (int j = 0; j <= rows; ++j) {
    const double y = lo.y() + j * spacing_mm;
    for (int i = 0; i <= cols; ++i) {
      const double x = lo.x() + i * spacing_mm;
      if (!s.Contains(x, y)) continue;
      cloud.points_mm.emplace_back(static_cast<float>(x), static_cast<float>(y),
                                   static_cast<float>(s.OuterHeight(x, y)));
      cloud.labels.push_back(s.Label(x, y));
    }
  }
  return cloud;
}

}  // namespace twin::sim
