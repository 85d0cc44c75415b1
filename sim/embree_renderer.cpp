// Embree ray casting through the exact distorted camera model. Each pixel's chief ray (through
// the pixel centre and the perspective centre) gives the ground truth; the RGB image averages
// `samples_per_pixel` jittered rays, through a thin lens when defocus is on.
#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <memory>
#include <mutex>
#include <numbers>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/embree_ray.hpp"
#include "sim/objects.hpp"
#include "sim/random.hpp"
#include "sim/renderer.hpp"

namespace twin::sim {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
// Occlusion rays stop this short of their target, so that the target's own surface (float
// precision, about 3e-5 mm at 500 mm) is not taken for an occluder.
constexpr double kOcclusionMarginMm = 1e-3;

struct Geometry {
  const SceneObject* object = nullptr;
  RTCGeometry handle = nullptr;
  std::vector<Eigen::Vector3d> vertices_in_rig;  // double copy for exact hit refinement
  Eigen::Isometry3d rig_from_object = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d object_from_rig = Eigen::Isometry3d::Identity();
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

void DeviceError(void* user, RTCError code, const char* message) {
  auto* last = static_cast<std::string*>(user);
  *last = fmt::format("Embree error {}: {}", static_cast<int>(code), message ? message : "");
}

class EmbreeRenderer final : public Renderer {
 public:
  explicit EmbreeRenderer(const Scene& scene)
      : scene_(scene),
        rig_(scene.rig),
        arena_(scene.render.threads > 0 ? scene.render.threads : tbb::task_arena::automatic) {
    // Each handle is owned as soon as it exists, so a throw below releases what was made.
    device_ = rtcNewDevice(nullptr);
    if (device_ == nullptr) throw std::runtime_error("cannot create an Embree device");
    device_owner_.reset(device_);
    rtcSetDeviceErrorFunction(device_, DeviceError, &device_error_);
    rtc_scene_ = rtcNewScene(device_);
    if (rtc_scene_ == nullptr) throw std::runtime_error("cannot create an Embree scene");
    scene_owner_.reset(rtc_scene_);
    rtcSetSceneBuildQuality(rtc_scene_, RTC_BUILD_QUALITY_HIGH);
    geometries_.resize(scene_.objects.size());
    for (size_t i = 0; i < scene_.objects.size(); ++i) {
      Geometry& g = geometries_[i];
      g.object = &scene_.objects[i];
      const TriangleMesh& m = g.object->mesh;
      g.handle = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
      if (g.handle == nullptr) throw std::runtime_error("cannot create an Embree geometry");
      geometry_owners_.emplace_back(g.handle);
      rtcSetNewGeometryBuffer(g.handle, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                              3 * sizeof(float), m.vertices_mm.size());
      auto* idx = static_cast<unsigned*>(
          rtcSetNewGeometryBuffer(g.handle, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                  3 * sizeof(unsigned), m.faces.size()));
      for (size_t f = 0; f < m.faces.size(); ++f) {
        for (int k = 0; k < 3; ++k) idx[3 * f + k] = static_cast<unsigned>(m.faces[f][k]);
      }
      g.vertices_in_rig.resize(m.vertices_mm.size());
      rtcAttachGeometryByID(rtc_scene_, g.handle, static_cast<unsigned>(i));
    }
    PrecomputeChiefRays();
    for (const PointLight& l : scene_.lights) {
      lights_.x.push_back(static_cast<float>(l.position_in_rig_mm.x()));
      lights_.y.push_back(static_cast<float>(l.position_in_rig_mm.y()));
      lights_.z.push_back(static_cast<float>(l.position_in_rig_mm.z()));
      lights_.e0.push_back(
          static_cast<float>(l.intensity * l.reference_distance_mm * l.reference_distance_mm));
      lights_.r.push_back(l.color.x());
      lights_.g.push_back(l.color.y());
      lights_.b.push_back(l.color.z());
    }
    CheckDevice();
  }

  ~EmbreeRenderer() override = default;  // the owners release geometries, scene, device

  const StereoRig& rig() const override { return rig_; }

  using Renderer::Render;
  void Render(int index, Frame* out) override {
    Prepare(index);
    Frame& frame = *out;
    frame.index = index;
    const Eigen::Isometry3d left_from_rig = rig_.rig_from_cam(Side::kLeft).inverse();
    frame.cam_left_from_object.clear();
    for (const Geometry& g : geometries_)
      frame.cam_left_from_object.push_back(left_from_rig * g.rig_from_object);
    for (int c = 0; c < 2; ++c) {
      const Intrinsics& in = rig_.intrinsics(static_cast<Side>(c));
      CameraImages& img = frame.camera[c];
      img.rgb.create(in.height_px, in.width_px, CV_8UC3);
      img.depth_mm.create(in.height_px, in.width_px, CV_32F);
      img.labels.create(in.height_px, in.width_px, CV_8U);
      // Normals are ground truth of the left view only (the right one is not written).
      if (c == 0) img.normals.create(in.height_px, in.width_px, CV_32FC3);
    }
    const Intrinsics& left = rig_.intrinsics(Side::kLeft);
    frame.disparity_left.create(left.height_px, left.width_px, CV_32F);
    frame.vparallax_left.create(left.height_px, left.width_px, CV_32F);
    for (int c = 0; c < 2; ++c) {
      const int h = rig_.intrinsics(static_cast<Side>(c)).height_px;
      arena_.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(0, h, 2), [&](const tbb::blocked_range<int>& r) {
          RowScratch scratch;
          for (int y = r.begin(); y < r.end(); ++y)
            RenderRow(static_cast<Side>(c), index, y, &frame, &scratch);
        });
      });
    }
    CheckDevice();
  }

  size_t TraceRawPrimaryRays(int index) override {
    Prepare(index);
    std::atomic<size_t> hits{0};
    for (int c = 0; c < 2; ++c) {
      const Intrinsics& in = rig_.intrinsics(static_cast<Side>(c));
      const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(static_cast<Side>(c));
      arena_.execute([&] {
        tbb::parallel_for(
            tbb::blocked_range<int>(0, in.height_px, 2), [&](const tbb::blocked_range<int>& r) {
              size_t local = 0;
              RTCIntersectContext ctx;
              rtcInitIntersectContext(&ctx);
              ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
              std::vector<RTCRayHit> rays(in.width_px);
              for (int y = r.begin(); y < r.end(); ++y) {
                for (int x = 0; x < in.width_px; ++x) {
                  const Eigen::Vector3f& d =
                      chief_dirs_[c][static_cast<size_t>(y) * in.width_px + x];
                  rays[x] =
                      MakeRay(rig_from_cam.translation(), rig_from_cam.linear() * d.cast<double>());
                }
                rtcIntersect1M(rtc_scene_, &ctx, rays.data(), in.width_px, sizeof(RTCRayHit));
                for (int x = 0; x < in.width_px; ++x)
                  local += rays[x].hit.geomID != RTC_INVALID_GEOMETRY_ID;
              }
              hits += local;
            });
      });
    }
    return hits;
  }

 private:
  void CheckDevice() {
    if (!device_error_.empty()) throw std::runtime_error(device_error_);
  }

  void PrecomputeChiefRays() {
    for (int c = 0; c < 2; ++c) {
      const Intrinsics& in = rig_.intrinsics(static_cast<Side>(c));
      std::vector<Eigen::Vector3f>& dirs = chief_dirs_[c];
      dirs.resize(static_cast<size_t>(in.width_px) * in.height_px);
      for (int y = 0; y < in.height_px; ++y) {
        for (int x = 0; x < in.width_px; ++x) {
          Eigen::Vector3d d;
          dirs[static_cast<size_t>(y) * in.width_px + x] =
              PixelToRay(in, {x, y}, &d) ? Eigen::Vector3f(d.normalized().cast<float>())
                                         : Eigen::Vector3f::Constant(kNaN);
        }
      }
    }
  }

  // Moves the geometry to frame `index` (only objects on a z-stage move).
  void Prepare(int index) {
    bool changed = false;
    for (Geometry& g : geometries_) {
      const Eigen::Isometry3d pose = scene_.RigFromObject(*g.object, index);
      if (committed_ && (pose.matrix() - g.rig_from_object.matrix()).cwiseAbs().maxCoeff() == 0)
        continue;
      g.rig_from_object = pose;
      g.object_from_rig = pose.inverse();
      auto* v = static_cast<float*>(rtcGetGeometryBufferData(g.handle, RTC_BUFFER_TYPE_VERTEX, 0));
      const std::vector<Eigen::Vector3f>& src = g.object->mesh.vertices_mm;
      for (size_t i = 0; i < src.size(); ++i) {
        g.vertices_in_rig[i] = pose * src[i].cast<double>();
        for (int k = 0; k < 3; ++k) v[3 * i + k] = static_cast<float>(g.vertices_in_rig[i][k]);
      }
      rtcUpdateGeometryBuffer(g.handle, RTC_BUFFER_TYPE_VERTEX, 0);
      rtcCommitGeometry(g.handle);
      changed = true;
    }
    if (changed || !committed_) rtcCommitScene(rtc_scene_);
    committed_ = true;
    CheckDevice();
  }

  static RTCRayHit MakeRay(const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    return MakeEmbreeRay(o, d);
  }

  // Embree skips rays whose tfar < tnear; the stream keeps its shape.
  static RTCRayHit InactiveRay() {
    RTCRayHit rh = MakeRay(Eigen::Vector3d::Zero(), Eigen::Vector3d::UnitZ());
    rh.ray.tfar = -1;
    return rh;
  }

  // The surface point of a traced ray (o, d as given to MakeRay; d need not be normalised),
  // refined on the triangle's plane in double precision.
  void Resolve(const RTCRayHit& rh, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
               Hit* out) const {
    Hit& h = *out;
    h.valid = false;
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return;
    const Geometry& g = geometries_[rh.hit.geomID];
    const TriangleMesh& m = g.object->mesh;
    const Eigen::Vector3i& f = m.faces[rh.hit.primID];
    const Eigen::Vector3d& v0 = g.vertices_in_rig[f[0]];
    const Eigen::Vector3d ng = (g.vertices_in_rig[f[1]] - v0).cross(g.vertices_in_rig[f[2]] - v0);
    const double denom = d.dot(ng);
    double t = rh.ray.tfar;
    if (denom * denom > 1e-24 * ng.squaredNorm() * d.squaredNorm()) t = (v0 - o).dot(ng) / denom;
    h.valid = true;
    h.object = static_cast<int>(rh.hit.geomID);
    h.face = static_cast<int>(rh.hit.primID);
    h.p_in_rig = o + t * d;
    h.p_in_object = g.object_from_rig * h.p_in_rig;
    const float u = rh.hit.u, v = rh.hit.v, w = 1 - u - v;
    Eigen::Vector3d n = ng;
    if (!m.normals.empty()) {
      const Eigen::Vector3f ns = w * m.normals[f[0]] + u * m.normals[f[1]] + v * m.normals[f[2]];
      if (ns.allFinite() && ns.squaredNorm() > 0)
        n = g.rig_from_object.linear() * ns.cast<double>();
    }
    n.normalize();
    // Two-sided: face the ray. The geometric normal decides the side.
    if (denom > 0) n = -n;
    if (n.dot(d) > 0) n = ng.normalized() * (denom > 0 ? -1.0 : 1.0);
    h.n_in_rig = n;
    if (!m.uvs.empty()) h.uv = w * m.uvs[f[0]] + u * m.uvs[f[1]] + v * m.uvs[f[2]];
  }

  bool Occluded(RTCIntersectContext* ctx, const Eigen::Vector3d& from,
                const Eigen::Vector3d& to) const {
    const Eigen::Vector3d d = to - from;
    const double dist = d.norm();
    RTCRay ray = MakeRay(from, d / dist).ray;
    ray.tfar = static_cast<float>(dist - kOcclusionMarginMm);
    if (!(ray.tfar > 0)) return false;
    rtcOccluded1(rtc_scene_, ctx, &ray);
    return ray.tfar < 0;  // Embree sets tfar to -inf on a hit
  }

  // Linear radiance (1 = full scale before exposure) leaving the hit towards -d. Float and the
  // lights as arrays: the shading needs no more precision, and it is the hot loop.
  Eigen::Vector3f Shade(RTCIntersectContext* ctx, const Hit& h, const Eigen::Vector3d& d,
                        float light_gain) const {
    const Material& mat = geometries_[h.object].object->mesh.material;
    const Eigen::Vector3f albedo = EvalAlbedo(mat, h.p_in_object, h.uv);
    const Eigen::Vector3f n = h.n_in_rig.cast<float>();
    const Eigen::Vector3f view = -d.normalized().cast<float>();
    const Eigen::Vector3f p = h.p_in_rig.cast<float>();
    const auto specular = static_cast<float>(mat.specular),
               shininess = static_cast<float>(mat.shininess);
    const size_t count = lights_.x.size();
    Eigen::Vector3f diffuse = Eigen::Vector3f::Zero(), spec_sum = Eigen::Vector3f::Zero();
    if (!scene_.render.shadows) {
      // Branch-free over the light arrays so that the compiler vectorises it.
      float dr = 0, dg = 0, db = 0;
      for (size_t i = 0; i < count; ++i) {
        const float lx = lights_.x[i] - p.x(), ly = lights_.y[i] - p.y(), lz = lights_.z[i] - p.z();
        const float r2 = lx * lx + ly * ly + lz * lz;
        const float ndl = std::max(0.0f, (n.x() * lx + n.y() * ly + n.z() * lz) / std::sqrt(r2));
        const float e = lights_.e0[i] / r2 * ndl;
        dr += e * lights_.r[i];
        dg += e * lights_.g[i];
        db += e * lights_.b[i];
      }
      diffuse = {dr, dg, db};
    }
    for (size_t i = 0; i < count && (specular > 0 || scene_.render.shadows); ++i) {
      const float lx = lights_.x[i] - p.x(), ly = lights_.y[i] - p.y(), lz = lights_.z[i] - p.z();
      const float r2 = lx * lx + ly * ly + lz * lz;
      const float inv_r = 1.0f / std::sqrt(r2);
      const float ndl = (n.x() * lx + n.y() * ly + n.z() * lz) * inv_r;
      if (ndl <= 0) continue;
      if (scene_.render.shadows && Occluded(ctx, scene_.lights[i].position_in_rig_mm, h.p_in_rig))
        continue;
      const float e = lights_.e0[i] / r2;
      const Eigen::Vector3f& color = scene_.lights[i].color;
      if (scene_.render.shadows) diffuse += (e * ndl) * color;
      if (specular > 0) {
        const Eigen::Vector3f half = Eigen::Vector3f(lx * inv_r, ly * inv_r, lz * inv_r) + view;
        const float ndh = n.dot(half) / half.norm();
        if (ndh > 0) spec_sum += (e * specular * std::pow(ndh, shininess)) * color;
      }
    }
    return static_cast<float>(scene_.render.ambient) * albedo +
           light_gain * (albedo.cwiseProduct(diffuse) + spec_sum);
  }

  // Sensor model: photo-electrons with shot and read noise, quantised to 8 bits. Shot (Poisson,
  // Gaussian limit) and read noise are independent, so one Gaussian of the summed variance has
  // the same distribution.
  void ToDigital(const Eigen::Vector3f& value, uint64_t key, cv::Vec3b* bgr) const {
    const NoiseOptions& n = rig_.options().noise;
    float g[3] = {0, 0, 0};
    if (n.enabled) normals_.Three(key, g);
    const auto full_well = static_cast<float>(n.full_well_e);
    const auto read2 = static_cast<float>(n.read_noise_e * n.read_noise_e);
    for (int ch = 0; ch < 3; ++ch) {
      float dn = value[ch] * 255.0f;
      if (n.enabled) {
        const float e = std::max(0.0f, value[ch] * full_well);
        dn = (e + std::sqrt(e + read2) * g[ch]) * (255.0f / full_well);
      }
      (*bgr)[2 - ch] = static_cast<uint8_t>(std::clamp(dn, 0.0f, 255.0f) + 0.5f);
    }
  }

  // Jittered sample position inside pixel (x, y) and, with defocus, a point on the lens.
  void SampleRay(Side side, int frame, size_t pixel, int s, int x, int y, Eigen::Vector3d* o_cam,
                 Eigen::Vector3d* d_cam, bool* ok) const {
    const int spp = scene_.render.samples_per_pixel;
    const uint64_t key = HashKey(scene_.seed, static_cast<uint64_t>(frame), Stream::kPixelJitter,
                                 pixel * 2 + static_cast<uint64_t>(side), static_cast<uint64_t>(s));
    const double r1 = ToUnit(Mix64(key)), r2 = ToUnit(Mix64(key ^ 0xabcdefULL));
    const int m = static_cast<int>(std::lround(std::sqrt(spp)));
    double jx, jy;
    if (m * m == spp) {  // stratified
      jx = ((s % m) + r1) / m - 0.5;
      jy = ((s / m) + r2) / m - 0.5;
    } else {
      jx = r1 - 0.5;
      jy = r2 - 0.5;
    }
    *ok = PixelToRay(rig_.intrinsics(side), {x + jx, y + jy}, d_cam);
    *o_cam = Eigen::Vector3d::Zero();
    if (*ok && rig_.options().defocus.enabled) {
      const uint64_t lk =
          HashKey(scene_.seed, static_cast<uint64_t>(frame), Stream::kLensSample,
                  pixel * 2 + static_cast<uint64_t>(side), static_cast<uint64_t>(s));
      // Uniform point on the aperture disk (polar map), aimed at the focus plane.
      const double rad = rig_.aperture_radius_mm() * std::sqrt(ToUnit(Mix64(lk)));
      const double phi = 2 * std::numbers::pi * ToUnit(Mix64(lk ^ 0x1234567ULL));
      const Eigen::Vector3d focus_point = *d_cam * rig_.focus_distance_mm();  // d_cam.z == 1
      *o_cam = Eigen::Vector3d(rad * std::cos(phi), rad * std::sin(phi), 0);
      *d_cam = focus_point - *o_cam;
    }
  }

  // Per-task scratch for one row's ray streams (Embree packetises coherent streams itself).
  struct RowScratch {
    std::vector<RTCRayHit> rays;
    std::vector<Eigen::Vector3d> dirs;
    std::vector<Hit> hits;
    std::vector<RTCRay> occlusion;
    std::vector<int> occlusion_x;
    std::vector<Eigen::Vector2d> disparity;
    std::vector<Eigen::Vector3f> radiance;
    std::vector<Eigen::Vector3d> sample_origins, sample_dirs;
  };

  void RenderRow(Side side, int frame_index, int y, Frame* frame, RowScratch* sc) const {
    const int c = static_cast<int>(side);
    const Intrinsics& in = rig_.intrinsics(side);
    const int w = in.width_px;
    const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(side);
    const Eigen::Matrix3d cam_from_rig_r = rig_from_cam.linear().transpose();
    const Eigen::Vector3d origin = rig_from_cam.translation();
    const int spp = scene_.render.samples_per_pixel;
    const bool single = spp == 1 && !rig_.options().defocus.enabled;
    const auto exposure = static_cast<float>(scene_.render.exposure);
    const auto light_gain = static_cast<float>(scene_.LightGain(frame_index));
    sc->rays.resize(w);
    sc->dirs.resize(w);
    sc->hits.resize(w);
    sc->radiance.assign(w, Eigen::Vector3f::Zero());
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;

    // Chief rays: the ground truth.
    const size_t row = static_cast<size_t>(y) * w;
    for (int x = 0; x < w; ++x) {
      const Eigen::Vector3f& dc = chief_dirs_[c][row + x];
      sc->dirs[x] = rig_from_cam.linear() * dc.cast<double>();  // NaN where not invertible
      sc->rays[x] = dc.allFinite() ? MakeRay(origin, sc->dirs[x]) : InactiveRay();
    }
    rtcIntersect1M(rtc_scene_, &ctx, sc->rays.data(), w, sizeof(RTCRayHit));
    CameraImages& img = frame->camera[c];
    auto* depth = img.depth_mm.ptr<float>(y);
    auto* labels = img.labels.ptr<uint8_t>(y);
    auto* normals = img.normals.empty() ? nullptr : img.normals.ptr<cv::Vec3f>(y);
    for (int x = 0; x < w; ++x) {
      Hit& h = sc->hits[x];
      h.valid = false;
      if (sc->rays[x].ray.tfar >= 0) Resolve(sc->rays[x], origin, sc->dirs[x], &h);
      if (h.valid) {
        depth[x] = static_cast<float>((cam_from_rig_r * (h.p_in_rig - origin)).z());
        if (normals != nullptr) {
          const Eigen::Vector3f n_cam = (cam_from_rig_r * h.n_in_rig).cast<float>();
          normals[x] = cv::Vec3f(n_cam.x(), n_cam.y(), n_cam.z());
        }
        const TriangleMesh& m = geometries_[h.object].object->mesh;
        labels[x] = EvalLabel(m.material, h.p_in_object, h.uv,
                              m.face_labels.empty() ? -1 : m.face_labels[h.face]);
      } else {
        depth[x] = kNaN;
        if (normals != nullptr) normals[x] = cv::Vec3f(kNaN, kNaN, kNaN);
        labels[x] = 0;
      }
    }

    if (side == Side::kLeft) DisparityRow(y, &ctx, sc, frame);

    if (single) {
      for (int x = 0; x < w; ++x) {
        if (sc->hits[x].valid) sc->radiance[x] = Shade(&ctx, sc->hits[x], sc->dirs[x], light_gain);
      }
    } else {
      std::vector<Eigen::Vector3d>& o_rig = sc->sample_origins;
      std::vector<Eigen::Vector3d>& d_rig = sc->sample_dirs;
      o_rig.resize(w);
      d_rig.resize(w);
      for (int s = 0; s < spp; ++s) {
        for (int x = 0; x < w; ++x) {
          Eigen::Vector3d o_cam, d_cam;
          bool ok = false;
          SampleRay(side, frame_index, row + x, s, x, y, &o_cam, &d_cam, &ok);
          o_rig[x] = rig_from_cam * o_cam;
          d_rig[x] = rig_from_cam.linear() * d_cam;
          sc->rays[x] = ok ? MakeRay(o_rig[x], d_rig[x]) : InactiveRay();
        }
        rtcIntersect1M(rtc_scene_, &ctx, sc->rays.data(), w, sizeof(RTCRayHit));
        for (int x = 0; x < w; ++x) {
          if (sc->rays[x].ray.tfar < 0) continue;
          Hit hs;
          Resolve(sc->rays[x], o_rig[x], d_rig[x], &hs);
          if (hs.valid) sc->radiance[x] += Shade(&ctx, hs, d_rig[x], light_gain);
        }
      }
      for (int x = 0; x < w; ++x) sc->radiance[x] /= static_cast<float>(spp);
    }

    // Keyed by (seed, frame, camera) here and by the pixel below: one mix per pixel.
    const uint64_t noise_base = HashKey(scene_.seed, static_cast<uint64_t>(frame_index),
                                        Stream::kShotNoise, static_cast<uint64_t>(c), 0);
    auto* rgb = img.rgb.ptr<cv::Vec3b>(y);
    const Eigen::Vector3f gain = scene_.render.white_balance * exposure;
    for (int x = 0; x < w; ++x)
      ToDigital(sc->radiance[x].cwiseProduct(gain), Mix64(noise_base ^ (row + x)), &rgb[x]);
  }

  // For each left pixel of row y with a surface point: its exact projections into both cameras,
  // kept where the right camera sees the point (an occlusion ray from the right centre).
  void DisparityRow(int y, RTCIntersectContext* ctx, RowScratch* sc, Frame* frame) const {
    const Intrinsics& in = rig_.intrinsics(Side::kLeft);
    const Intrinsics& rin = rig_.intrinsics(Side::kRight);
    const Eigen::Isometry3d left_from_rig = rig_.rig_from_cam(Side::kLeft).inverse();
    const Eigen::Isometry3d right_from_rig = rig_.rig_from_cam(Side::kRight).inverse();
    const Eigen::Vector3d right_centre = rig_.rig_from_cam(Side::kRight).translation();
    float* disp = frame->disparity_left.ptr<float>(y);
    float* vpar = frame->vparallax_left.ptr<float>(y);
    sc->occlusion.clear();
    sc->occlusion_x.clear();
    sc->disparity.clear();
    for (int x = 0; x < in.width_px; ++x) {
      disp[x] = vpar[x] = kNaN;
      const Hit& h = sc->hits[x];
      Eigen::Vector2d pl, pr;
      if (!h.valid || !ProjectToPixel(in, left_from_rig * h.p_in_rig, &pl) ||
          !ProjectToPixel(rin, right_from_rig * h.p_in_rig, &pr) || pr.x() < -0.5 ||
          pr.x() >= rin.width_px - 0.5 || pr.y() < -0.5 || pr.y() >= rin.height_px - 0.5) {
        continue;
      }
      const Eigen::Vector3d d = h.p_in_rig - right_centre;
      const double dist = d.norm();
      RTCRay ray = MakeRay(right_centre, d / dist).ray;
      ray.tfar = static_cast<float>(dist - kOcclusionMarginMm);
      sc->occlusion.push_back(ray);
      sc->occlusion_x.push_back(x);
      sc->disparity.emplace_back(pl.x() - pr.x(), pr.y() - pl.y());
    }
    rtcOccluded1M(rtc_scene_, ctx, sc->occlusion.data(),
                  static_cast<unsigned>(sc->occlusion.size()), sizeof(RTCRay));
    for (size_t i = 0; i < sc->occlusion.size(); ++i) {
      if (sc->occlusion[i].tfar < 0)
        continue;  // Embree sets tfar to -inf when something is in the way
      const int x = sc->occlusion_x[i];
      disp[x] = static_cast<float>(sc->disparity[i].x());
      vpar[x] = static_cast<float>(sc->disparity[i].y());
    }
  }

  Scene scene_;
  StereoRig rig_;
  mutable tbb::task_arena arena_;
  std::string device_error_;  // before the device: its error callback writes here
  // Owners of the Embree handles, destroyed in reverse: geometries, scene, device.
  struct EmbreeRelease {
    void operator()(RTCDeviceTy* d) const { rtcReleaseDevice(d); }
    void operator()(RTCSceneTy* s) const { rtcReleaseScene(s); }
    void operator()(RTCGeometryTy* g) const { rtcReleaseGeometry(g); }
  };
  std::unique_ptr<RTCDeviceTy, EmbreeRelease> device_owner_;
  std::unique_ptr<RTCSceneTy, EmbreeRelease> scene_owner_;
  std::vector<std::unique_ptr<RTCGeometryTy, EmbreeRelease>> geometry_owners_;
  RTCDevice device_ = nullptr;  // views of the owned handles
  RTCScene rtc_scene_ = nullptr;
  bool committed_ = false;
  std::vector<Geometry> geometries_;
  std::vector<Eigen::Vector3f> chief_dirs_[2];  // unit, in the camera frame; NaN: not invertible
  const NormalTable& normals_ = NormalTable::Get();
  struct {
    std::vector<float> x, y, z, e0;  // rig frame, mm; e0 = intensity * reference distance^2
    std::vector<float> r, g, b;
  } lights_;
};

}  // namespace

std::unique_ptr<Renderer> MakeEmbreeRenderer(const Scene& scene) {
  return std::make_unique<EmbreeRenderer>(scene);
}

}  // namespace twin::sim
