// The render's row kernels (sim/shading.hpp) against the plain per-pixel arithmetic they replace:
// bit for bit, on rays and points that take every branch (grazing rays, back faces, normals
// that face away, vertex normals that are zero or NaN, meshes without normals or uvs, points
// off the texture grid, behind the cameras or outside the right image). Whichever clone the
// machine runs (AVX-512, AVX2 or the baseline; sim/simd.hpp), the bits must be the same.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "sim/camera.hpp"
#include "sim/objects.hpp"
#include "sim/random.hpp"
#include "sim/scene.hpp"
#include "sim/shading.hpp"

namespace twin::sim {
namespace {

constexpr int kRays = 20000;  // per test: enough to take each branch many times

bool SameBits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }
bool SameBits(float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0; }

// The resolve as written per ray before the row kernels, in plain Eigen: the reference.
Hit ReferenceResolve(const std::vector<PlacedMesh>& meshes, int object, int face, float u, float v,
                     double t_fallback, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  Hit h;
  const PlacedMesh& g = meshes[object];
  const TriangleMesh& m = g.object->mesh;
  const Eigen::Vector3i& f = m.faces[face];
  const Eigen::Vector3d& v0 = g.vertices_in_rig[f[0]];
  const Eigen::Vector3d ng = (g.vertices_in_rig[f[1]] - v0).cross(g.vertices_in_rig[f[2]] - v0);
  const double denom = d.dot(ng);
  double t = t_fallback;
  if (denom * denom > 1e-24 * ng.squaredNorm() * d.squaredNorm()) t = (v0 - o).dot(ng) / denom;
  h.valid = true;
  h.object = object;
  h.face = face;
  h.p_in_rig = o + t * d;
  h.p_in_object = g.object_from_rig * h.p_in_rig;
  const float w = 1 - u - v;
  Eigen::Vector3d n = ng;
  if (!m.normals.empty()) {
    const Eigen::Vector3f ns = w * m.normals[f[0]] + u * m.normals[f[1]] + v * m.normals[f[2]];
    if (ns.allFinite() && ns.squaredNorm() > 0) n = g.rig_from_object.linear() * ns.cast<double>();
  }
  n.normalize();
  if (denom > 0) n = -n;
  if (n.dot(d) > 0) n = ng.normalized() * (denom > 0 ? -1.0 : 1.0);
  h.n_in_rig = n;
  if (!m.uvs.empty()) h.uv = w * m.uvs[f[0]] + u * m.uvs[f[1]] + v * m.uvs[f[2]];
  return h;
}

// StereoProjector's test as written per point before the row kernels: the reference.
bool ReferenceProject(const StereoRig& rig, const Eigen::Vector3d& p_in_rig, Eigen::Vector2d* dv) {
  const Intrinsics& left = rig.intrinsics(Side::kLeft);
  const Intrinsics& right = rig.intrinsics(Side::kRight);
  Eigen::Vector2d pl, pr;
  if (!ProjectToPixel(left, rig.rig_from_cam(Side::kLeft).inverse() * p_in_rig, &pl) ||
      !ProjectToPixel(right, rig.rig_from_cam(Side::kRight).inverse() * p_in_rig, &pr) ||
      pr.x() < -0.5 || pr.x() >= right.width_px - 0.5 || pr.y() < -0.5 ||
      pr.y() >= right.height_px - 0.5) {
    return false;
  }
  *dv = Eigen::Vector2d(pl.x() - pr.x(), pr.y() - pl.y());
  return true;
}

// The default scene's dome and plate, and a bumpy patch whose vertex normals are partly zero,
// NaN or tilted away, once with and once without normals and uvs; placed for frame 0.
struct Fixture {
  Scene scene = LoadDefaultScene();
  std::vector<PlacedMesh> meshes;

  Fixture() {
    SceneObject patch;
    patch.name = "patch";
    patch.rig_from_object.translation() = Eigen::Vector3d(3, -2, 499);
    patch.rig_from_object.linear() =
        Eigen::AngleAxisd(2.6, Eigen::Vector3d(0.3, 1, 0.2).normalized()).toRotationMatrix();
    TriangleMesh& m = patch.mesh;
    const int k = 12;
    for (int j = 0; j <= k; ++j) {
      for (int i = 0; i <= k; ++i) {
        const float x = i - k / 2.0f, y = j - k / 2.0f;
        m.vertices_mm.emplace_back(x, y, 0.3f * std::sin(x) * std::cos(y));
        Eigen::Vector3f n(std::sin(1.7f * x), std::cos(1.3f * y), 0.4f);
        if ((i + j) % 7 == 0) n.setZero();
        if ((i * j) % 11 == 5) n = Eigen::Vector3f::Constant(std::nanf(""));
        m.normals.push_back(n);
        m.uvs.emplace_back(i / float(k), j / float(k));
      }
    }
    for (int j = 0; j < k; ++j) {
      for (int i = 0; i < k; ++i) {
        const int a = j * (k + 1) + i;
        m.faces.emplace_back(a, a + 1, a + k + 2);
        m.faces.emplace_back(a, a + k + 2, a + k + 1);
      }
    }
    m.material.specular = 0.8;
    m.material.shininess = 90;
    scene.objects.push_back(patch);
    patch.name = "bare patch";
    patch.mesh.normals.clear();
    patch.mesh.uvs.clear();
    patch.rig_from_object.translation() += Eigen::Vector3d(-4, 3, 0.5);
    scene.objects.push_back(patch);
    meshes.resize(scene.objects.size());
    for (size_t i = 0; i < meshes.size(); ++i) {
      meshes[i].object = &scene.objects[i];
      meshes[i].Place(scene.RigFromObject(scene.objects[i], 0));
    }
  }

  // Rays at random points of random faces (and some at none), in runs of up to 40 rays on one
  // face as a row of pixels gives them: from near the rig's origin, from behind the surface, and
  // grazing it (along an edge); directions not normalised. With `shared_origin` every ray starts
  // at one point, as the chief rays do.
  void Rays(uint64_t seed, bool shared_origin, RowQueries* q, RayRow* rays) const {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> unit(0, 1);
    q->Resize(kRays);
    rays->Resize(kRays, shared_origin);
    const Eigen::Vector3d shared(7, -3, 2);
    for (int k = 0; k < 3; ++k) rays->o[k][0] = shared[k];
    int object = -1, face = 0, left = 0;  // the current run and how many rays it has left
    for (int r = 0; r < kRays; ++r) {
      if (left-- <= 0) {
        object = static_cast<int>(rng() % (meshes.size() + 1)) - 1;  // -1: no surface
        face = static_cast<int>(rng() % meshes[std::max(object, 0)].object->mesh.faces.size());
        left = rng() % 2 == 0 ? 0 : static_cast<int>(rng() % 40);
      }
      q->object[r] = object;
      q->face[r] = face;
      const std::vector<Eigen::Vector3d>& vr = meshes[std::max(object, 0)].vertices_in_rig;
      const Eigen::Vector3i& f = meshes[std::max(object, 0)].object->mesh.faces[face];
      double a = unit(rng), b = unit(rng);
      if (a + b > 1) a = 1 - a, b = 1 - b;
      q->u[r] = static_cast<float>(a);
      q->v[r] = static_cast<float>(b);
      const Eigen::Vector3d x = (1 - a - b) * vr[f[0]] + a * vr[f[1]] + b * vr[f[2]];
      const int kind = static_cast<int>(rng() % 4);
      Eigen::Vector3d from(60 * (unit(rng) - 0.5), 10 * (unit(rng) - 0.5), 0);
      if (kind == 1) from.z() = 1000;  // from behind
      if (shared_origin) from = shared;
      Eigen::Vector3d d = (x - from) * (0.5 + 1.5 * unit(rng));
      if (kind == 2) {  // grazing: along the face's edge (from a point on it, where free)
        from = shared_origin ? shared : Eigen::Vector3d(x - (vr[f[1]] - vr[f[0]]));
        d = vr[f[1]] - vr[f[0]];
      }
      for (int k = 0; k < 3; ++k) {
        if (!shared_origin) rays->o[k][r] = from[k];
        rays->d[k][r] = d[k];
      }
      q->t_fallback[r] = 1 / (0.5 + unit(rng));
    }
  }
};

// Fixture::Rays(seed, shared_origin) resolved by ResolveRow.
struct Traced {
  RowQueries q;
  RayRow rays;
  HitRow row;

  Traced(const Fixture& fx, uint64_t seed, bool shared_origin = false) {
    // Into a row that holds another set's hits first: the renderers reuse their rows.
    fx.Rays(seed + 1000, !shared_origin, &q, &rays);
    row.Resize(kRays);
    ResolveRow(fx.meshes, q.View(), rays, &row);
    fx.Rays(seed, shared_origin, &q, &rays);
    ResolveRow(fx.meshes, q.View(), rays, &row);
  }
  Traced(const Traced&) = delete;
};

void ExpectSameHit(const Hit& want, const HitRow& got, size_t i) {
  ASSERT_TRUE(got.valid(i));
  EXPECT_EQ(got.object[i], want.object);
  EXPECT_EQ(got.face[i], want.face);
  for (int k = 0; k < 3; ++k) {
    ASSERT_TRUE(SameBits(got.p[k][i], want.p_in_rig[k])) << "ray " << i << " p" << k;
    ASSERT_TRUE(SameBits(got.n[k][i], want.n_in_rig[k])) << "ray " << i << " n" << k;
    ASSERT_TRUE(SameBits(got.p_object[k][i], want.p_in_object[k])) << "ray " << i << " q" << k;
  }
  for (int k = 0; k < 2; ++k) ASSERT_TRUE(SameBits(got.uv[k][i], want.uv[k])) << "ray " << i;
}

TEST(RowKernels, ResolveRowGivesThePlainEigenBits) {
  const Fixture fx;
  for (const bool shared_origin : {false, true}) {
    SCOPED_TRACE(shared_origin ? "one origin" : "an origin per ray");
    const Traced traced(fx, 1, shared_origin);
    const auto& [q, rays, row] = traced;
    int grazing = 0, geometric = 0, in_runs = 0;
    for (int i = 0; i < kRays; ++i) {
      if (q.object[i] < 0) {
        EXPECT_FALSE(row.valid(i));
        continue;
      }
      const Eigen::Vector3d o = rays.Origin(i), d = rays.Dir(i);
      const Hit want = ReferenceResolve(fx.meshes, q.object[i], q.face[i], q.u[i], q.v[i],
                                        q.t_fallback[i], o, d);
      ASSERT_NO_FATAL_FAILURE(ExpectSameHit(want, row, i));
      const Eigen::Vector3i& f = fx.meshes[q.object[i]].object->mesh.faces[q.face[i]];
      const std::vector<Eigen::Vector3d>& vr = fx.meshes[q.object[i]].vertices_in_rig;
      const Eigen::Vector3d ng = (vr[f[1]] - vr[f[0]]).cross(vr[f[2]] - vr[f[0]]);
      grazing += std::abs(d.normalized().dot(ng.normalized())) < 1e-9;
      // The geometric normal: no usable vertex normals, or they face away from the ray.
      geometric += !fx.meshes[q.object[i]].object->mesh.normals.empty() &&
                   std::abs(want.n_in_rig.dot(ng.normalized())) > 1 - 1e-12;
      // Rays with at least 4 neighbours on the same face take the one-face path.
      int same = 0;
      for (int j = std::max(0, i - 4); j < std::min(kRays, i + 5); ++j)
        same += q.object[j] == q.object[i] && q.face[j] == q.face[i];
      in_runs += same >= 5;
    }
    // The branches were taken (the precondition of the comparison above).
    EXPECT_GT(grazing, 100);
    EXPECT_GT(geometric, 100);
    EXPECT_GT(in_runs, kRays / 4);
  }
}

TEST(RowKernels, ChiefAndOcclusionRaysGiveTheEigenBits) {
  const Scene scene = LoadDefaultScene({"rig.distortion.k1=0.8"});
  const StereoRig rig(scene.rig);
  const Intrinsics& in = rig.intrinsics(Side::kRight);
  const std::vector<Eigen::Vector3f> all = ChiefRays(in);
  std::vector<Eigen::Vector3f> dirs(all.begin(), all.begin() + in.width_px);
  for (size_t i = 0; i < dirs.size(); i += 7) dirs[i] = Eigen::Vector3f::Constant(kNaN);
  const size_t n = dirs.size();
  const Eigen::Isometry3d& rig_from_cam = rig.rig_from_cam(Side::kRight);
  RayRow rays;
  std::vector<float> f[7];
  for (std::vector<float>& a : f) a.assign(n, 5.0f);
  std::vector<unsigned> geom(n, 3u);
  const FloatRayStream stream{f[0].data(), f[1].data(), f[2].data(), f[3].data(), f[4].data(),
                              f[5].data(), f[6].data(), geom.data(), 99u};
  ChiefRayRow(rig_from_cam.linear(), rig_from_cam.translation(), dirs.data(), n, &rays, &stream);
  ASSERT_TRUE(rays.shared_origin);
  int inactive = 0;
  for (size_t i = 0; i < n; ++i) {
    // As the renderer wrote it per pixel before.
    const Eigen::Vector3d want = rig_from_cam.linear() * dirs[i].cast<double>();
    const bool active = dirs[i].allFinite();
    inactive += !active;
    const Eigen::Vector3f o = active ? Eigen::Vector3f(rig_from_cam.translation().cast<float>())
                                     : Eigen::Vector3f::Zero();
    const Eigen::Vector3f d =
        active ? Eigen::Vector3f(want.cast<float>()) : Eigen::Vector3f::UnitZ();
    for (int k = 0; k < 3; ++k) {
      ASSERT_TRUE(SameBits(rays.d[k][i], want[k])) << "ray " << i;
      ASSERT_TRUE(SameBits(f[k][i], o[k]) && SameBits(f[3 + k][i], d[k])) << "ray " << i;
    }
    EXPECT_EQ(f[6][i], active ? std::numeric_limits<float>::infinity() : -1.0f);
    EXPECT_EQ(geom[i], 99u);
  }
  EXPECT_GT(inactive, 10);
  // Without a stream (the GL backend): the same double rays.
  RayRow bare;
  ChiefRayRow(rig_from_cam.linear(), rig_from_cam.translation(), dirs.data(), n, &bare, nullptr);
  for (size_t i = 0; i < n; ++i) {
    for (int k = 0; k < 3; ++k) ASSERT_TRUE(SameBits(bare.d[k][i], rays.d[k][i])) << "ray " << i;
  }
  EXPECT_EQ(bare.Origin(0), rays.Origin(0));

  // Occlusion rays from the right centre towards the left surface points.
  const Fixture fx;
  const Traced traced(fx, 8);
  const HitRow& row = traced.row;
  std::vector<uint8_t> active(kRays);
  for (int i = 0; i < kRays; ++i) active[i] = row.valid(i) && i % 5 != 0;
  for (std::vector<float>& a : f) a.assign(kRays, 5.0f);
  const FloatRayStream occ{f[0].data(), f[1].data(), f[2].data(), f[3].data(), f[4].data(),
                           f[5].data(), f[6].data(), nullptr,     0u};
  const Eigen::Vector3d from = rig_from_cam.translation();
  OcclusionRayRow(row, active.data(), from, occ);
  for (int i = 0; i < kRays; ++i) {
    for (int k = 0; k < 3; ++k) ASSERT_TRUE(SameBits(f[k][i], static_cast<float>(from[k])));
    if (!active[i]) {
      EXPECT_EQ(f[6][i], -1.0f) << "ray " << i;
      continue;
    }
    // As DisparityRow wrote it per point before.
    const Eigen::Vector3d d = row.Get(i).p_in_rig - from;
    const double dist = d.norm();
    const Eigen::Vector3f dir = (d / dist).cast<float>();
    for (int k = 0; k < 3; ++k) ASSERT_TRUE(SameBits(f[3 + k][i], dir[k])) << "ray " << i;
    ASSERT_TRUE(SameBits(f[6][i], static_cast<float>(dist - kOcclusionMarginMm))) << "ray " << i;
  }
}

TEST(RowKernels, ShadeRowGivesShadesBits) {
  const Fixture fx;
  ASSERT_FALSE(fx.scene.render.shadows);
  const Traced traced(fx, 2);
  const auto& [q, rays, row] = traced;
  const LightArrays lights(fx.scene.lights);
  const auto none = [](const Eigen::Vector3d&, const Eigen::Vector3d&) { return false; };
  const float gain = 1.07f;
  ShadeScratch scratch;
  std::vector<Eigen::Vector3f> out(kRays, Eigen::Vector3f::Constant(-1));
  ShadeRow(fx.scene, lights, row, rays, gain, false, none, &scratch, out.data());
  std::vector<Eigen::Vector3f> sum = out;
  ShadeRow(fx.scene, lights, row, rays, gain, true, none, &scratch, sum.data());
  int specular = 0;
  for (int i = 0; i < kRays; ++i) {
    if (!row.valid(i)) {
      EXPECT_EQ(out[i], Eigen::Vector3f::Constant(-1));  // left alone
      continue;
    }
    const Hit h = row.Get(i);
    const Eigen::Vector3f want = Shade(fx.scene, lights, h, rays.Dir(i), gain, none);
    for (int k = 0; k < 3; ++k) {
      ASSERT_TRUE(SameBits(out[i][k], want[k])) << "pixel " << i << " channel " << k;
      ASSERT_TRUE(SameBits(sum[i][k], want[k] + want[k])) << "pixel " << i;
    }
    specular += fx.scene.objects[h.object].mesh.material.specular > 0;
  }
  EXPECT_GT(specular, 1000);
}

TEST(RowKernels, ProjectRowGivesThePlainProjectionBits) {
  const Scene scene = LoadDefaultScene({"rig.distortion.k1=-0.2", "rig.distortion.k2=0.05",
                                        "rig.distortion.p1=0.001", "rig.distortion.p2=-0.002"});
  const StereoRig rig(scene.rig);
  const StereoProjector projector(rig);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> unit(0, 1);
  HitRow row;
  row.Resize(kRays);
  for (int i = 0; i < kRays; ++i) {
    // The working volume and beyond: off the right image, behind the cameras, NaN.
    row.object[i] = i % 9 == 0 ? -1 : 0;
    row.p[0][i] = 120 * (unit(rng) - 0.5);
    row.p[1][i] = 80 * (unit(rng) - 0.5);
    row.p[2][i] = i % 13 == 0 ? -50 * unit(rng) : 495 + 10 * unit(rng);
    if (i % 101 == 0) row.p[1][i] = std::nan("");
  }
  std::vector<double> disparity, vparallax;
  std::vector<uint8_t> ok;
  projector.ProjectRow(row, &disparity, &vparallax, &ok);
  int projected = 0, refused = 0;
  for (int i = 0; i < kRays; ++i) {
    Eigen::Vector2d want;
    const bool want_ok =
        row.valid(i) && ReferenceProject(rig, {row.p[0][i], row.p[1][i], row.p[2][i]}, &want);
    ASSERT_EQ(ok[i] != 0, want_ok) << "point " << i;
    if (!want_ok) {
      ++refused;
      continue;
    }
    ++projected;
    ASSERT_TRUE(SameBits(disparity[i], want.x()) && SameBits(vparallax[i], want.y())) << i;
  }
  EXPECT_GT(projected, kRays / 4);
  EXPECT_GT(refused, kRays / 10);
}

TEST(RowKernels, AlbedoRowGivesEvalAlbedosBits) {
  const Fixture fx;
  std::mt19937_64 rng(4);
  std::uniform_real_distribution<double> unit(0, 1);
  int grids = 0;
  for (const SceneObject& object : fx.scene.objects) {
    const Material& m = object.mesh.material;
    grids += !m.speckle_grid.empty();
    std::vector<double> x(kRays), y(kRays), z(kRays);
    std::vector<float> u(kRays), v(kRays), r(kRays), g(kRays), b(kRays);
    for (int i = 0; i < kRays; ++i) {
      // Beyond the mesh's extent too (the grid clamps); the stand-in's sutures lie within.
      x[i] = 60 * (unit(rng) - 0.5);
      y[i] = 40 * (unit(rng) - 0.5);
      if (i % 2 == 0) x[i] *= 0.2, y[i] *= 0.4;
      z[i] = unit(rng);
      u[i] = static_cast<float>(unit(rng));
      v[i] = static_cast<float>(unit(rng));
    }
    EvalAlbedoRow(m, x.data(), y.data(), z.data(), u.data(), v.data(), kRays, r.data(), g.data(),
                  b.data());
    for (int i = 0; i < kRays; ++i) {
      const Eigen::Vector3f want = EvalAlbedo(m, {x[i], y[i], z[i]}, {u[i], v[i]});
      ASSERT_TRUE(SameBits(r[i], want.x()) && SameBits(g[i], want.y()) && SameBits(b[i], want.z()))
          << object.name << " point " << i;
    }
  }
  EXPECT_EQ(grids, 2);  // the dome and the plate take the vectorised path
}

TEST(RowKernels, LabelRowGivesEvalLabels) {
  const Fixture fx;
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> unit(0, 1);
  std::vector<double> x(kRays), y(kRays), z(kRays, 0.5);
  std::vector<float> u(kRays), v(kRays);
  std::vector<int> face(kRays);
  for (int i = 0; i < kRays; ++i) {
    // The stand-in's field, denser near the midline and the sutures.
    x[i] = 12 * (unit(rng) - 0.5) * (i % 3 == 0 ? 0.03 : 1);
    y[i] = 16 * (unit(rng) - 0.7);
    u[i] = static_cast<float>(unit(rng));
    v[i] = static_cast<float>(unit(rng));
    face[i] = i % 5;
  }
  const std::vector<uint8_t> per_face = {3, 1, 4, 1, 5};
  int labels_seen[256] = {};
  for (const SceneObject& object : fx.scene.objects) {
    for (const std::vector<uint8_t>* faces : {&object.mesh.face_labels, &per_face}) {
      std::vector<uint8_t> got(kRays);
      EvalLabelRow(object.mesh.material, *faces, face.data(), x.data(), y.data(), z.data(),
                   u.data(), v.data(), kRays, got.data());
      for (int i = 0; i < kRays; ++i) {
        const uint8_t want = EvalLabel(object.mesh.material, {x[i], y[i], z[i]}, {u[i], v[i]},
                                       faces->empty() ? -1 : (*faces)[face[i]]);
        ASSERT_EQ(got[i], want) << object.name << " point " << i;
        ++labels_seen[want];
      }
    }
  }
  for (int label = 0; label <= 6; ++label) EXPECT_GT(labels_seen[label], 10) << label;
}

TEST(RowKernels, TruthRowGivesThePlainEigenBits) {
  const Fixture fx;
  const Traced traced(fx, 5);
  const HitRow& row = traced.row;
  const StereoRig rig(fx.scene.rig);
  const Eigen::Isometry3d& rig_from_cam = rig.rig_from_cam(Side::kRight);
  const Eigen::Matrix3d cam_from_rig_r = rig_from_cam.linear().transpose();
  const Eigen::Vector3d origin = rig_from_cam.translation();
  std::vector<float> depth(kRays);
  std::vector<cv::Vec3f> normals(kRays);
  std::vector<uint8_t> labels(kRays);
  WriteTruthRow(fx.scene, row, cam_from_rig_r, origin, depth.data(), normals.data(), labels.data());
  for (int i = 0; i < kRays; ++i) {
    if (!row.valid(i)) {
      EXPECT_TRUE(std::isnan(depth[i]) && std::isnan(normals[i][0]) && labels[i] == 0);
      continue;
    }
    const Hit h = row.Get(i);
    const auto want_depth = static_cast<float>((cam_from_rig_r * (h.p_in_rig - origin)).z());
    const Eigen::Vector3f want_n = (cam_from_rig_r * h.n_in_rig).cast<float>();
    ASSERT_TRUE(SameBits(depth[i], want_depth)) << i;
    for (int k = 0; k < 3; ++k) ASSERT_TRUE(SameBits(normals[i][k], want_n[k])) << i;
    const TriangleMesh& m = fx.scene.objects[h.object].mesh;
    EXPECT_EQ(labels[i], EvalLabel(m.material, h.p_in_object, h.uv,
                                   m.face_labels.empty() ? -1 : m.face_labels[h.face]));
  }
}

TEST(RowKernels, DigitiseRowGivesThePlainSensorBits) {
  for (const bool noise : {true, false}) {
    const Scene scene = LoadDefaultScene(
        {noise ? "rig.noise.enabled=true" : "rig.noise.enabled=false", "render.exposure=1.3"});
    std::mt19937_64 rng(6);
    std::uniform_real_distribution<float> unit(-0.1f, 1.2f);  // below black and above white
    const StereoRig rig(scene.rig);
    const int w = rig.intrinsics(Side::kLeft).width_px, y = 17, frame = 3, camera = 1;
    std::vector<Eigen::Vector3f> radiance(w);
    for (Eigen::Vector3f& r : radiance) r = {unit(rng), unit(rng), unit(rng)};
    std::vector<cv::Vec3b> bgr(w);
    DigitiseRow(scene, rig, frame, camera, y, radiance, bgr.data());
    // The sensor model as written per pixel before the row kernels.
    const NoiseOptions& n = rig.options().noise;
    const uint64_t base = HashKey(scene.seed, frame, Stream::kShotNoise, camera, 0);
    const Eigen::Vector3f gain =
        scene.render.white_balance * static_cast<float>(scene.render.exposure);
    const auto full_well = static_cast<float>(n.full_well_e);
    const auto read2 = static_cast<float>(n.read_noise_e * n.read_noise_e);
    for (int x = 0; x < w; ++x) {
      const Eigen::Vector3f value = radiance[x].cwiseProduct(gain);
      float g[3] = {0, 0, 0};
      if (n.enabled) NormalTable::Get().Three(Mix64(base ^ (static_cast<size_t>(y) * w + x)), g);
      for (int ch = 0; ch < 3; ++ch) {
        float dn = value[ch] * 255.0f;
        if (n.enabled) {
          const float e = std::max(0.0f, value[ch] * full_well);
          dn = (e + std::sqrt(e + read2) * g[ch]) * (255.0f / full_well);
        }
        ASSERT_EQ(bgr[x][2 - ch], static_cast<uint8_t>(std::clamp(dn, 0.0f, 255.0f) + 0.5f))
            << "pixel " << x << " channel " << ch << (noise ? " with noise" : "");
      }
    }
  }
}

}  // namespace
}  // namespace twin::sim
