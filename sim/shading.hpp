// What the renderers share so that their images agree to the bit wherever they find the same
// surface: the surface point of a ray on a chosen triangle, the jittered sample rays, Blinn-Phong
// shading, the sensor model and the ground truth written per pixel. Internal to sim/.
// Frames: rig (poses, lights, hits), cam_left / cam_right (ray directions, outputs), object
// (textures); millimetres and pixels.
#pragma once

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <opencv2/core.hpp>
#include <utility>
#include <vector>

#include "sim/objects.hpp"
#include "sim/random.hpp"
#include "sim/renderer.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"

namespace twin::sim {

inline constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
// Occlusion tests stop this short of their target, so that the target's own surface (float
// precision, about 3e-5 mm at 500 mm) is not taken for an occluder.
inline constexpr double kOcclusionMarginMm = 1e-3;

// A scene object with its vertices moved to the pose of the frame being rendered.
struct PlacedMesh {
  const SceneObject* object = nullptr;
  std::vector<Eigen::Vector3d> vertices_in_rig;  // double, for exact hit refinement
  Eigen::Isometry3d rig_from_object = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d object_from_rig = Eigen::Isometry3d::Identity();

  // Moves the vertices to `pose` (rig_from_object).
  void Place(const Eigen::Isometry3d& pose);
};

struct Hit {
  bool valid = false;
  int object = -1;
  int face = -1;
  Eigen::Vector3d p_in_rig = Eigen::Vector3d::Zero();
  Eigen::Vector3d n_in_rig = Eigen::Vector3d::Zero();  // shading normal, facing the ray
  Eigen::Vector3d p_in_object = Eigen::Vector3d::Zero();
  Eigen::Vector2f uv{0, 0};
};

// A row of surface points, one entry per pixel, as a structure of arrays: what the row stages
// below read and vectorise over. Rig frame unless named; object -1: no surface.
struct HitRow {
  std::vector<int> object, face;
  std::vector<double> p[3], n[3], p_object[3];  // n: the shading normal, facing the ray
  std::vector<float> uv[2];

  void Resize(size_t size);
  size_t size() const { return object.size(); }
  bool valid(size_t i) const { return object[i] >= 0; }
  Hit Get(size_t i) const;
};

// A row of rays as a structure of arrays (rig frame, mm; d need not be normalised): one origin
// shared by every ray (o[k] holds one value) or one per ray.
struct RayRow {
  std::vector<double> o[3], d[3];
  bool shared_origin = true;

  // n rays; with a shared origin o[k] has one entry.
  void Resize(size_t n, bool shared);
  size_t size() const { return d[0].size(); }
  Eigen::Vector3d Origin(size_t i) const;
  Eigen::Vector3d Dir(size_t i) const { return {d[0][i], d[1][i], d[2][i]}; }
};

// What ResolveRow refines, one entry per ray, as views of arrays (Embree's hit stream or
// RowQueries): face `face` of meshes[object] (object < 0: no surface), (u, v) the barycentric
// weights of the face's second and third vertices, `t_fallback` the ray parameter used where the
// ray grazes the face's plane.
struct QueryView {
  const int* object = nullptr;
  const int* face = nullptr;
  const float* u = nullptr;
  const float* v = nullptr;
  const double* t_fallback = nullptr;
};

// Owned query arrays (for renderers whose hits do not come as arrays).
struct RowQueries {
  std::vector<int> object, face;
  std::vector<float> u, v;
  std::vector<double> t_fallback;

  void Resize(size_t n);
  QueryView View() const {
    return {object.data(), face.data(), u.data(), v.data(), t_fallback.data()};
  }
};

// The surface points of the rays' queries into out[0, rays.size()) (no surface where
// q.object[i] < 0), refined on the triangles' planes in double precision. Consecutive rays on
// one face are resolved together with the face's data loaded once, others in blocks gathered
// across faces; the compiler vectorises both. A mesh without uvs gives uv (0, 0).
void ResolveRow(const std::vector<PlacedMesh>& meshes, const QueryView& q, const RayRow& rays,
                HitRow* out);

// Where a row kernel writes rays for Embree: its stream arrays (rtcIntersectNp's layout; the
// renderer owns them). Rig frame, mm, float.
struct FloatRayStream {
  float *ox = nullptr, *oy = nullptr, *oz = nullptr, *dx = nullptr, *dy = nullptr, *dz = nullptr,
        *tfar = nullptr;
  unsigned* geom =
      nullptr;  // ChiefRayRow sets it to `invalid` (Embree writes hits only); occlusion: unused
  unsigned invalid = 0;
};

// Chief rays of a row from `origin`: d = rig_from_cam_r * dirs_cam[i] (Eigen's Matrix3d product
// order) in double for the resolve and, unless `stream` is null, the same rays in float for
// Embree. A ray whose direction is not finite is inactive there: origin 0, direction +z, tfar -1.
void ChiefRayRow(const Eigen::Matrix3d& rig_from_cam_r, const Eigen::Vector3d& origin,
                 const Eigen::Vector3f* dirs_cam, size_t n, RayRow* rays,
                 const FloatRayStream* stream);

// Occlusion rays (as a float stream) from `from` (rig) towards each surface point of a row,
// stopping kOcclusionMarginMm short: direction (p - from) / |p - from|, tfar |p - from| - margin
// (the Eigen expressions' bits); inactive (tfar -1) where !active[i].
void OcclusionRayRow(const HitRow& hits, const uint8_t* active, const Eigen::Vector3d& from,
                     const FloatRayStream& stream);

// The lights as float arrays (rig frame, mm; e0 = intensity * reference distance^2): the
// row kernels read them light by light.
struct LightArrays {
  std::vector<float> x, y, z, e0;
  std::vector<float> r, g, b;
  explicit LightArrays(const std::vector<PointLight>& lights);
};

// Linear radiance (1 = full scale before exposure) leaving the hit towards -d: ambient plus
// Blinn-Phong over the point lights. `occluded(light, point)` (rig frame) is asked only when
// render.shadows is on. Float: the shading needs no more precision, and it is the hot loop.
template <class Occluded>
Eigen::Vector3f Shade(const Scene& scene, const LightArrays& lights, const Hit& h,
                      const Eigen::Vector3d& d, float light_gain, const Occluded& occluded) {
  const Material& mat = scene.objects[h.object].mesh.material;
  const Eigen::Vector3f albedo = EvalAlbedo(mat, h.p_in_object, h.uv);
  const Eigen::Vector3f n = h.n_in_rig.cast<float>();
  const Eigen::Vector3f view = -d.normalized().cast<float>();
  const Eigen::Vector3f p = h.p_in_rig.cast<float>();
  const auto specular = static_cast<float>(mat.specular),
             shininess = static_cast<float>(mat.shininess);
  const bool shadows = scene.render.shadows;
  const size_t count = lights.x.size();
  Eigen::Vector3f diffuse = Eigen::Vector3f::Zero(), spec_sum = Eigen::Vector3f::Zero();
  if (!shadows) {
    // Branch-free over the light arrays so that the compiler vectorises it.
    float dr = 0, dg = 0, db = 0;
    for (size_t i = 0; i < count; ++i) {
      const float lx = lights.x[i] - p.x(), ly = lights.y[i] - p.y(), lz = lights.z[i] - p.z();
      const float r2 = lx * lx + ly * ly + lz * lz;
      const float ndl = std::max(0.0f, (n.x() * lx + n.y() * ly + n.z() * lz) / std::sqrt(r2));
      const float e = lights.e0[i] / r2 * ndl;
      dr += e * lights.r[i];
      dg += e * lights.g[i];
      db += e * lights.b[i];
    }
    diffuse = {dr, dg, db};
  }
  for (size_t i = 0; i < count && (specular > 0 || shadows); ++i) {
    const float lx = lights.x[i] - p.x(), ly = lights.y[i] - p.y(), lz = lights.z[i] - p.z();
    const float r2 = lx * lx + ly * ly + lz * lz;
    const float inv_r = 1.0f / std::sqrt(r2);
    const float ndl = (n.x() * lx + n.y() * ly + n.z() * lz) * inv_r;
    if (ndl <= 0) continue;
    if (shadows && occluded(scene.lights[i].position_in_rig_mm, h.p_in_rig)) continue;
    const float e = lights.e0[i] / r2;
    const Eigen::Vector3f& color = scene.lights[i].color;
    if (shadows) diffuse += (e * ndl) * color;
    if (specular > 0) {
      const Eigen::Vector3f half = Eigen::Vector3f(lx * inv_r, ly * inv_r, lz * inv_r) + view;
      const float ndh = n.dot(half) / half.norm();
      if (ndh > 0) spec_sum += (e * specular * std::pow(ndh, shininess)) * color;
    }
  }
  return static_cast<float>(scene.render.ambient) * albedo +
         light_gain * (albedo.cwiseProduct(diffuse) + spec_sum);
}

// Scratch of ShadeRow: the row's shading inputs and sums as a structure of arrays.
struct ShadeScratch {
  struct ShinyRun {  // pixels [first, last) on one object with a specular term
    size_t first, last;
    float specular, shininess;
  };
  std::vector<ShinyRun> shiny;
  std::vector<float> px, py, pz, nx, ny, nz, vx, vy, vz, ar, ag, ab;
  std::vector<float> dr, dg, db, sr, sg, sb;  // diffuse and specular sums
  // One light over a run of specular pixels: n.h, e0 / r^2 and pow(n.h, shininess).
  std::vector<float> ndh, e, pw;
  std::vector<int> lit;  // ... and whether it adds a highlight there
};

// Without shadows: out[i] = Shade(hits[i], rays.d[i]) (or out[i] += it when `accumulate`) for every
// surface point of a row, with the lights looped across the pixels; the same bits as Shade, each
// pixel's sums taken over the lights in the same order. Pixels without a surface keep out[i].
void ShadeRowUnshadowed(const Scene& scene, const LightArrays& lights, const HitRow& hits,
                        const RayRow& rays, float light_gain, bool accumulate,
                        ShadeScratch* scratch, Eigen::Vector3f* out);

// Shade over a row of hits seen along rays.d (see ShadeRowUnshadowed); with shadows, pixel by
// pixel.
template <class Occluded>
void ShadeRow(const Scene& scene, const LightArrays& lights, const HitRow& hits, const RayRow& rays,
              float light_gain, bool accumulate, const Occluded& occluded, ShadeScratch* scratch,
              Eigen::Vector3f* out) {
  if (!scene.render.shadows) {
    ShadeRowUnshadowed(scene, lights, hits, rays, light_gain, accumulate, scratch, out);
    return;
  }
  for (size_t i = 0; i < hits.size(); ++i) {
    if (!hits.valid(i)) continue;
    const Eigen::Vector3f v = Shade(scene, lights, hits.Get(i), rays.Dir(i), light_gain, occluded);
    out[i] = accumulate ? Eigen::Vector3f(out[i] + v) : v;
  }
}

// Jittered sample `s` inside pixel (x, y) (`pixel` = y * width + x) and, with defocus, a point
// on the lens: origin and direction in the camera frame (without defocus the origin is the
// centre and d_cam.z = 1). `ok` is false where the distortion is not invertible.
void SampleRay(const Scene& scene, const StereoRig& rig, Side side, int frame, size_t pixel, int s,
               int x, int y, Eigen::Vector3d* o_cam, Eigen::Vector3d* d_cam, bool* ok);

// Sets the frame's index and poses (cam_left_from_object, one per placed mesh) and gives every
// image its size for `rig` (reusing buffers that fit): RGB, depth and labels of both cameras,
// normals of the left, disparity and vertical parallax.
void PrepareFrame(const StereoRig& rig, const std::vector<PlacedMesh>& meshes, int index,
                  Frame* frame);

// Runs row(side, y, scratch) for every row of both cameras, left first, in parallel blocks of
// two rows inside `arena`. Each worker thread reuses its own Scratch from `scratch` (kept by the
// renderer across frames, so that rows do not allocate once it has grown): what an earlier row
// left there (say, the hit arrays of pixels without a surface) may be computed on but must never
// reach an output. Rows write disjoint pixels, so the images do not depend on the thread count.
template <typename Scratch, typename Row>
void ForEachRow(tbb::task_arena& arena, tbb::enumerable_thread_specific<Scratch>& scratch,
                const StereoRig& rig, const Row& row) {
  for (int c = 0; c < 2; ++c) {
    const int h = rig.intrinsics(static_cast<Side>(c)).height_px;
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<int>(0, h, 2), [&](const tbb::blocked_range<int>& r) {
        Scratch& mine = scratch.local();
        for (int y = r.begin(); y < r.end(); ++y) row(static_cast<Side>(c), y, &mine);
      });
    });
  }
}

// The unit chief-ray direction of every pixel (row-major) in the camera frame, NaN where the
// distortion is not invertible.
std::vector<Eigen::Vector3f> ChiefRays(const Intrinsics& in);

// Depth (mm, along the camera's z), normal (camera frame; when `normals` is not null) and label of
// each pixel's chief-ray hit in a row, or their no-hit values (NaN, NaN, 0). `cam_from_rig_r`
// and `origin` (rig) describe the camera.
void WriteTruthRow(const Scene& scene, const HitRow& hits, const Eigen::Matrix3d& cam_from_rig_r,
                   const Eigen::Vector3d& origin, float* depth, cv::Vec3f* normals,
                   uint8_t* labels);

// Left surface points' exact projections into both cameras (ProjectToPixel's arithmetic).
class StereoProjector {
 public:
  explicit StereoProjector(const StereoRig& rig);
  // For every surface point of a row: disparity x_left - x_right and vertical parallax
  // y_right - y_left (px); ok[i] = 0 where there is no point, either projection fails or the
  // right one falls outside the right image.
  void ProjectRow(const HitRow& hits, std::vector<double>* disparity,
                  std::vector<double>* vparallax, std::vector<uint8_t>* ok) const;

 private:
  const Intrinsics& left_;
  const Intrinsics& right_;
  Eigen::Isometry3d left_from_rig_, right_from_rig_;
};

// Sensor model on one row of camera `camera`: radiance times white balance and exposure, then
// photo-electrons with shot and read noise (keyed by seed, frame, camera and pixel), quantised
// to 8 bits BGR.
void DigitiseRow(const Scene& scene, const StereoRig& rig, int frame, int camera, int y,
                 const std::vector<Eigen::Vector3f>& radiance, cv::Vec3b* bgr);

}  // namespace twin::sim
