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
#include <mutex>
#include <numbers>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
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
  Eigen::Vector3d p_in_rig;
  Eigen::Vector3d n_in_rig;  // shading normal, facing the ray
  Eigen::Vector3d p_in_object;
  Eigen::Vector2f uv{0, 0};
};

void DeviceError(void* user, RTCError code, const char* message) {
  auto* last = static_cast<std::string*>(user);
  *last = fmt::format("Embree error {}: {}", static_cast<int>(code), message ? message : "");
}

class EmbreeRenderer final : public Renderer {
 public:
  explicit EmbreeRenderer(const Scene& scene)
      : scene_(scene), rig_(scene.rig), arena_(scene.render.threads > 0 ? scene.render.threads
                                                                        : tbb::task_arena::automatic) {
    device_ = rtcNewDevice(nullptr);
    if (device_ == nullptr) throw std::runtime_error("cannot create an Embree device");
    rtcSetDeviceErrorFunction(device_, DeviceError, &device_error_);
    rtc_scene_ = rtcNewScene(device_);
    rtcSetSceneBuildQuality(rtc_scene_, RTC_BUILD_QUALITY_HIGH);
    geometries_.resize(scene_.objects.size());
    for (size_t i = 0; i < scene_.objects.size(); ++i) {
      Geometry& g = geometries_[i];
      g.object = &scene_.objects[i];
      const TriangleMesh& m = g.object->mesh;
      g.handle = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
      rtcSetNewGeometryBuffer(g.handle, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                              m.vertices_mm.size());
      auto* idx = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
          g.handle, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), m.faces.size()));
      for (size_t f = 0; f < m.faces.size(); ++f) {
        for (int k = 0; k < 3; ++k) idx[3 * f + k] = static_cast<unsigned>(m.faces[f][k]);
      }
      g.vertices_in_rig.resize(m.vertices_mm.size());
      rtcAttachGeometryByID(rtc_scene_, g.handle, static_cast<unsigned>(i));
    }
    PrecomputeChiefRays();
    CheckDevice();
  }

  ~EmbreeRenderer() override {
    for (Geometry& g : geometries_) rtcReleaseGeometry(g.handle);
    rtcReleaseScene(rtc_scene_);
    rtcReleaseDevice(device_);
  }

  const StereoRig& rig() const override { return rig_; }

  Frame Render(int index) override {
    Prepare(index);
    Frame frame;
    frame.index = index;
    const Eigen::Isometry3d left_from_rig = rig_.rig_from_cam(Side::kLeft).inverse();
    for (const Geometry& g : geometries_) frame.cam_left_from_object.push_back(left_from_rig * g.rig_from_object);
    for (int c = 0; c < 2; ++c) {
      const Intrinsics& in = rig_.intrinsics(static_cast<Side>(c));
      CameraImages& img = frame.camera[c];
      img.rgb.create(in.height_px, in.width_px, CV_8UC3);
      img.depth_mm.create(in.height_px, in.width_px, CV_32F);
      img.labels.create(in.height_px, in.width_px, CV_8U);
      img.normals.create(in.height_px, in.width_px, CV_32FC3);
    }
    const Intrinsics& left = rig_.intrinsics(Side::kLeft);
    frame.disparity_left.create(left.height_px, left.width_px, CV_32F);
    frame.vparallax_left.create(left.height_px, left.width_px, CV_32F);
    for (int c = 0; c < 2; ++c) {
      const int h = rig_.intrinsics(static_cast<Side>(c)).height_px;
      arena_.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(0, h, 2), [&](const tbb::blocked_range<int>& r) {
          for (int y = r.begin(); y < r.end(); ++y) RenderRow(static_cast<Side>(c), index, y, &frame);
        });
      });
    }
    CheckDevice();
    return frame;
  }

  size_t TraceRawPrimaryRays(int index) override {
    Prepare(index);
    std::atomic<size_t> hits{0};
    for (int c = 0; c < 2; ++c) {
      const Intrinsics& in = rig_.intrinsics(static_cast<Side>(c));
      const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(static_cast<Side>(c));
      arena_.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(0, in.height_px, 2), [&](const tbb::blocked_range<int>& r) {
          size_t local = 0;
          RTCIntersectContext ctx;
          rtcInitIntersectContext(&ctx);
          ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
          for (int y = r.begin(); y < r.end(); ++y) {
            for (int x = 0; x < in.width_px; ++x) {
              const Eigen::Vector3f& d = chief_dirs_[c][static_cast<size_t>(y) * in.width_px + x];
              RTCRayHit rh = MakeRay(rig_from_cam.translation(), rig_from_cam.linear() * d.cast<double>());
              rtcIntersect1(rtc_scene_, &ctx, &rh);
              local += rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
            }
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
      if (committed_ && (pose.matrix() - g.rig_from_object.matrix()).cwiseAbs().maxCoeff() == 0) continue;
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
    RTCRayHit rh;
    rh.ray.org_x = static_cast<float>(o.x());
    rh.ray.org_y = static_cast<float>(o.y());
    rh.ray.org_z = static_cast<float>(o.z());
    rh.ray.dir_x = static_cast<float>(d.x());
    rh.ray.dir_y = static_cast<float>(d.y());
    rh.ray.dir_z = static_cast<float>(d.z());
    rh.ray.tnear = 0;
    rh.ray.tfar = std::numeric_limits<float>::infinity();
    rh.ray.time = 0;
    rh.ray.mask = 0xFFFFFFFFu;
    rh.ray.id = 0;
    rh.ray.flags = 0;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    return rh;
  }

  // `d` need not be normalised. Refines the hit on the triangle's plane in double precision.
  Hit Trace(RTCIntersectContext* ctx, const Eigen::Vector3d& o, const Eigen::Vector3d& d) const {
    RTCRayHit rh = MakeRay(o, d);
    rtcIntersect1(rtc_scene_, ctx, &rh);
    Hit h;
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return h;
    const Geometry& g = geometries_[rh.hit.geomID];
    const TriangleMesh& m = g.object->mesh;
    const Eigen::Vector3i& f = m.faces[rh.hit.primID];
    const Eigen::Vector3d& v0 = g.vertices_in_rig[f[0]];
    const Eigen::Vector3d ng = (g.vertices_in_rig[f[1]] - v0).cross(g.vertices_in_rig[f[2]] - v0);
    const double denom = d.dot(ng);
    double t = rh.ray.tfar;
    if (std::abs(denom) > 1e-12 * ng.norm() * d.norm()) t = (v0 - o).dot(ng) / denom;
    h.valid = true;
    h.object = static_cast<int>(rh.hit.geomID);
    h.face = static_cast<int>(rh.hit.primID);
    h.p_in_rig = o + t * d;
    h.p_in_object = g.object_from_rig * h.p_in_rig;
    const float u = rh.hit.u, v = rh.hit.v, w = 1 - u - v;
    Eigen::Vector3d n = ng;
    if (!m.normals.empty()) {
      const Eigen::Vector3f ns = w * m.normals[f[0]] + u * m.normals[f[1]] + v * m.normals[f[2]];
      if (ns.allFinite() && ns.squaredNorm() > 0) n = g.rig_from_object.linear() * ns.cast<double>();
    }
    n.normalize();
    // Two-sided: face the ray. The geometric normal decides the side.
    if (denom > 0) n = -n;
    if (n.dot(d) > 0) n = ng.normalized() * (denom > 0 ? -1.0 : 1.0);
    h.n_in_rig = n;
    if (!m.uvs.empty()) h.uv = w * m.uvs[f[0]] + u * m.uvs[f[1]] + v * m.uvs[f[2]];
    return h;
  }

  bool Occluded(RTCIntersectContext* ctx, const Eigen::Vector3d& from, const Eigen::Vector3d& to) const {
    const Eigen::Vector3d d = to - from;
    const double dist = d.norm();
    RTCRay ray = MakeRay(from, d / dist).ray;
    ray.tfar = static_cast<float>(dist - kOcclusionMarginMm);
    if (!(ray.tfar > 0)) return false;
    rtcOccluded1(rtc_scene_, ctx, &ray);
    return ray.tfar < 0;  // Embree sets tfar to -inf on a hit
  }

  // Linear radiance (1 = full scale before exposure) leaving the hit towards -d.
  Eigen::Vector3f Shade(RTCIntersectContext* ctx, const Hit& h, const Eigen::Vector3d& d) const {
    const Material& mat = geometries_[h.object].object->mesh.material;
    const Eigen::Vector3f albedo = EvalAlbedo(mat, h.p_in_object, h.uv);
    Eigen::Vector3f out = static_cast<float>(scene_.render.ambient) * albedo;
    const Eigen::Vector3d view = -d.normalized();
    for (const PointLight& light : scene_.lights) {
      Eigen::Vector3d l = light.position_in_rig_mm - h.p_in_rig;
      const double r2 = l.squaredNorm();
      l /= std::sqrt(r2);
      const double ndl = h.n_in_rig.dot(l);
      if (ndl <= 0) continue;
      if (scene_.render.shadows && Occluded(ctx, light.position_in_rig_mm, h.p_in_rig)) continue;
      const double e = light.intensity * light.reference_distance_mm * light.reference_distance_mm / r2;
      double spec = 0;
      if (mat.specular > 0) {
        const double ndh = std::max(0.0, h.n_in_rig.dot((l + view).normalized()));
        spec = mat.specular * std::pow(ndh, mat.shininess);
      }
      out += static_cast<float>(e) * light.color.cwiseProduct(static_cast<float>(ndl) * albedo +
                                                               Eigen::Vector3f::Constant(static_cast<float>(spec)));
    }
    return out;
  }

  uint8_t ToDigital(double value, uint64_t key) const {
    const NoiseOptions& n = rig_.options().noise;
    double dn = value * 255.0;
    if (n.enabled) {
      // Shot (Poisson, Gaussian limit) and read noise are independent: one Gaussian of the summed
      // variance has the same distribution.
      const double e = std::max(0.0, value * n.full_well_e);
      const double sigma = std::sqrt(e + n.read_noise_e * n.read_noise_e);
      dn = (e + sigma * Gaussian(key)) / n.full_well_e * 255.0;
    }
    return static_cast<uint8_t>(std::clamp(std::lround(dn), 0L, 255L));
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
      const uint64_t lk = HashKey(scene_.seed, static_cast<uint64_t>(frame), Stream::kLensSample,
                                  pixel * 2 + static_cast<uint64_t>(side), static_cast<uint64_t>(s));
      // Uniform point on the aperture disk (polar map), aimed at the focus plane.
      const double rad = rig_.aperture_radius_mm() * std::sqrt(ToUnit(Mix64(lk)));
      const double phi = 2 * std::numbers::pi * ToUnit(Mix64(lk ^ 0x1234567ULL));
      const Eigen::Vector3d focus_point = *d_cam * rig_.focus_distance_mm();  // d_cam.z == 1
      *o_cam = Eigen::Vector3d(rad * std::cos(phi), rad * std::sin(phi), 0);
      *d_cam = focus_point - *o_cam;
    }
  }

  void RenderRow(Side side, int frame_index, int y, Frame* frame) const {
    const int c = static_cast<int>(side);
    const Intrinsics& in = rig_.intrinsics(side);
    const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(side);
    const Eigen::Matrix3d cam_from_rig_r = rig_from_cam.linear().transpose();
    const Eigen::Isometry3d right_from_rig = rig_.rig_from_cam(Side::kRight).inverse();
    const Eigen::Vector3d right_centre = rig_.rig_from_cam(Side::kRight).translation();
    const Intrinsics& rin = rig_.intrinsics(Side::kRight);
    const Eigen::Vector3d origin = rig_from_cam.translation();
    const int spp = scene_.render.samples_per_pixel;
    const bool single = spp == 1 && !rig_.options().defocus.enabled;
    const double exposure = scene_.render.exposure;
    CameraImages& img = frame->camera[c];
    auto* rgb = img.rgb.ptr<cv::Vec3b>(y);
    auto* depth = img.depth_mm.ptr<float>(y);
    auto* labels = img.labels.ptr<uint8_t>(y);
    auto* normals = img.normals.ptr<cv::Vec3f>(y);
    float* disp = side == Side::kLeft ? frame->disparity_left.ptr<float>(y) : nullptr;
    float* vpar = side == Side::kLeft ? frame->vparallax_left.ptr<float>(y) : nullptr;
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    for (int x = 0; x < in.width_px; ++x) {
      const size_t pixel = static_cast<size_t>(y) * in.width_px + x;
      const Eigen::Vector3f& dc = chief_dirs_[c][pixel];
      Hit h;
      Eigen::Vector3d d = Eigen::Vector3d::Zero();
      if (dc.allFinite()) {
        d = rig_from_cam.linear() * dc.cast<double>();
        h = Trace(&ctx, origin, d);
      }
      if (h.valid) {
        const Eigen::Vector3d p_cam = cam_from_rig_r * (h.p_in_rig - origin);
        depth[x] = static_cast<float>(p_cam.z());
        const Eigen::Vector3d n_cam = cam_from_rig_r * h.n_in_rig;
        normals[x] = cv::Vec3f(static_cast<float>(n_cam.x()), static_cast<float>(n_cam.y()),
                               static_cast<float>(n_cam.z()));
        const TriangleMesh& m = geometries_[h.object].object->mesh;
        labels[x] = EvalLabel(m.material, h.p_in_object, h.uv, m.face_labels.empty() ? -1 : m.face_labels[h.face]);
      } else {
        depth[x] = kNaN;
        normals[x] = cv::Vec3f(kNaN, kNaN, kNaN);
        labels[x] = 0;
      }
      if (disp != nullptr) {
        disp[x] = vpar[x] = kNaN;
        Eigen::Vector2d pl, pr;
        if (h.valid && ProjectToPixel(in, cam_from_rig_r * (h.p_in_rig - origin), &pl) &&
            ProjectToPixel(rin, right_from_rig * h.p_in_rig, &pr) && pr.x() >= -0.5 &&
            pr.x() < rin.width_px - 0.5 && pr.y() >= -0.5 && pr.y() < rin.height_px - 0.5 &&
            !Occluded(&ctx, right_centre, h.p_in_rig)) {
          disp[x] = static_cast<float>(pl.x() - pr.x());
          vpar[x] = static_cast<float>(pr.y() - pl.y());
        }
      }
      Eigen::Vector3f radiance = Eigen::Vector3f::Zero();
      if (single) {
        if (h.valid) radiance = Shade(&ctx, h, d);
      } else {
        for (int s = 0; s < spp; ++s) {
          Eigen::Vector3d o_cam, d_cam;
          bool ok = false;
          SampleRay(side, frame_index, pixel, s, x, y, &o_cam, &d_cam, &ok);
          if (!ok) continue;
          const Eigen::Vector3d ds = rig_from_cam.linear() * d_cam;
          const Hit hs = Trace(&ctx, rig_from_cam * o_cam, ds);
          if (hs.valid) radiance += Shade(&ctx, hs, ds);
        }
        radiance /= static_cast<float>(spp);
      }
      const uint64_t key = HashKey(scene_.seed, static_cast<uint64_t>(frame_index), Stream::kShotNoise,
                                   pixel * 2 + static_cast<uint64_t>(c), 0);
      cv::Vec3b& out = rgb[x];
      for (int ch = 0; ch < 3; ++ch) {  // BGR in memory
        out[2 - ch] = ToDigital(radiance[ch] * exposure, Mix64(key + static_cast<uint64_t>(ch)));
      }
    }
  }

  Scene scene_;
  StereoRig rig_;
  mutable tbb::task_arena arena_;
  RTCDevice device_ = nullptr;
  RTCScene rtc_scene_ = nullptr;
  std::string device_error_;
  bool committed_ = false;
  std::vector<Geometry> geometries_;
  std::vector<Eigen::Vector3f> chief_dirs_[2];  // unit, in the camera frame; NaN: not invertible
};

}  // namespace

std::unique_ptr<Renderer> MakeEmbreeRenderer(const Scene& scene) { return std::make_unique<EmbreeRenderer>(scene); }

}  // namespace twin::sim
