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
#include <memory>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/embree_ray.hpp"
#include "sim/objects.hpp"
#include "sim/renderer.hpp"
#include "sim/shading.hpp"

namespace twin::sim {
namespace {

void DeviceError(void* user, RTCError code, const char* message) {
  auto* last = static_cast<std::string*>(user);
  *last = fmt::format("Embree error {}: {}", static_cast<int>(code), message ? message : "");
}

class EmbreeRenderer final : public Renderer {
 public:
  explicit EmbreeRenderer(const Scene& scene)
      : scene_(scene),
        rig_(scene.rig),
        lights_(scene_.lights),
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
    handles_.resize(scene_.objects.size());
    for (size_t i = 0; i < scene_.objects.size(); ++i) {
      PlacedMesh& g = geometries_[i];
      g.object = &scene_.objects[i];
      const TriangleMesh& m = g.object->mesh;
      RTCGeometry& handle = handles_[i];
      handle = rtcNewGeometry(device_, RTC_GEOMETRY_TYPE_TRIANGLE);
      if (handle == nullptr) throw std::runtime_error("cannot create an Embree geometry");
      geometry_owners_.emplace_back(handle);
      rtcSetNewGeometryBuffer(handle, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                              3 * sizeof(float), m.vertices_mm.size());
      auto* idx = static_cast<unsigned*>(
          rtcSetNewGeometryBuffer(handle, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                  3 * sizeof(unsigned), m.faces.size()));
      for (size_t f = 0; f < m.faces.size(); ++f) {
        for (int k = 0; k < 3; ++k) idx[3 * f + k] = static_cast<unsigned>(m.faces[f][k]);
      }
      g.vertices_in_rig.resize(m.vertices_mm.size());
      rtcAttachGeometryByID(rtc_scene_, handle, static_cast<unsigned>(i));
    }
    for (int c = 0; c < 2; ++c) chief_dirs_[c] = ChiefRays(rig_.intrinsics(static_cast<Side>(c)));
    CheckDevice();
  }

  ~EmbreeRenderer() override = default;  // the owners release geometries, scene, device

  const StereoRig& rig() const override { return rig_; }

  using Renderer::Render;
  void Render(int index, Frame* out) override {
    Prepare(index);
    Frame& frame = *out;
    PrepareFrame(rig_, geometries_, index, &frame);
    ForEachRow<RowScratch>(arena_, scratch_, rig_, [&](Side side, int y, RowScratch* scratch) {
      RenderRow(side, index, y, &frame, scratch);
    });
    CheckDevice();
  }

  size_t TraceRawPrimaryRays(int index) override {
    return TraceRawRows(index, [&](int c, int y, RTCIntersectContext* ctx, RawScratch* raw) {
      const size_t w = rig_.intrinsics(static_cast<Side>(c)).width_px;
      const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(static_cast<Side>(c));
      const Eigen::Vector3f* dirs = &chief_dirs_[c][y * w];
      std::vector<RTCRayHit>& rays = raw->rays;
      rays.resize(w);
      for (size_t x = 0; x < w; ++x) {
        rays[x] =
            MakeRay(rig_from_cam.translation(), rig_from_cam.linear() * dirs[x].cast<double>());
      }
      rtcIntersect1M(rtc_scene_, ctx, rays.data(), static_cast<unsigned>(w), sizeof(RTCRayHit));
      // Counted with a branch: GCC vectorised the branch-free sum over the 80-byte structs, and
      // the floor was 4% slower.
      size_t hits = 0;
      for (size_t x = 0; x < w; ++x) {
        if (rays[x].hit.geomID != RTC_INVALID_GEOMETRY_ID) ++hits;
      }
      return hits;
    });
  }

  std::optional<size_t> TraceRawPrimaryRaysSoa(int index) override {
    return TraceRawRows(index, [&](int c, int y, RTCIntersectContext* ctx, RawScratch* raw) {
      const size_t w = rig_.intrinsics(static_cast<Side>(c)).width_px;
      const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(static_cast<Side>(c));
      const Eigen::Vector3f o = rig_from_cam.translation().cast<float>();
      const Eigen::Vector3f* dirs = &chief_dirs_[c][y * w];
      EmbreeRayStream& s = raw->stream;
      s.Resize(w);
      for (size_t x = 0; x < w; ++x) {
        const Eigen::Vector3d d = rig_from_cam.linear() * dirs[x].cast<double>();
        for (int k = 0; k < 3; ++k) {
          s.org[k][x] = o[k];
          s.dir[k][x] = static_cast<float>(d[k]);
        }
        s.tfar[x] = std::numeric_limits<float>::infinity();
        s.geom[x] = RTC_INVALID_GEOMETRY_ID;
      }
      rtcIntersectNp(rtc_scene_, ctx, s.rayhits(), static_cast<unsigned>(w));
      size_t hits = 0;
      for (size_t x = 0; x < w; ++x) hits += s.geom[x] != RTC_INVALID_GEOMETRY_ID;
      return hits;
    });
  }

 private:
  void CheckDevice() {
    if (!device_error_.empty()) throw std::runtime_error(device_error_);
  }

  // Moves the geometry to frame `index` (only objects on a z-stage move).
  void Prepare(int index) {
    bool changed = false;
    for (size_t gi = 0; gi < geometries_.size(); ++gi) {
      PlacedMesh& g = geometries_[gi];
      const Eigen::Isometry3d pose = scene_.RigFromObject(*g.object, index);
      if (committed_ && (pose.matrix() - g.rig_from_object.matrix()).cwiseAbs().maxCoeff() == 0)
        continue;
      g.Place(pose);
      auto* v =
          static_cast<float*>(rtcGetGeometryBufferData(handles_[gi], RTC_BUFFER_TYPE_VERTEX, 0));
      for (size_t i = 0; i < g.vertices_in_rig.size(); ++i) {
        for (int k = 0; k < 3; ++k) v[3 * i + k] = static_cast<float>(g.vertices_in_rig[i][k]);
      }
      rtcUpdateGeometryBuffer(handles_[gi], RTC_BUFFER_TYPE_VERTEX, 0);
      rtcCommitGeometry(handles_[gi]);
      changed = true;
    }
    if (changed || !committed_) rtcCommitScene(rtc_scene_);
    committed_ = true;
    CheckDevice();
  }

  // The raw floors' rays, per worker and kept, as the render's are: the floors time Embree and
  // the rays' construction, not allocation.
  struct RawScratch {
    std::vector<RTCRayHit> rays;
    EmbreeRayStream stream;
  };

  // The floors' harness: trace_row(camera, y, context, scratch) casts row y's chief rays and
  // returns its hits; every row of both cameras, in parallel blocks of two rows.
  template <class TraceRow>
  size_t TraceRawRows(int index, const TraceRow& trace_row) {
    Prepare(index);
    std::atomic<size_t> hits{0};
    for (int c = 0; c < 2; ++c) {
      const int h = rig_.intrinsics(static_cast<Side>(c)).height_px;
      arena_.execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(0, h, 2), [&](const tbb::blocked_range<int>& r) {
          RTCIntersectContext ctx;
          rtcInitIntersectContext(&ctx);
          ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
          RawScratch& raw = raw_scratch_.local();
          size_t local = 0;
          for (int y = r.begin(); y < r.end(); ++y) local += trace_row(c, y, &ctx, &raw);
          hits += local;
        });
      });
    }
    return hits.load();
  }

  static RTCRayHit MakeRay(const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
    return MakeEmbreeRay(o, d);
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

  // Per-task scratch for one row's ray streams (Embree packetises coherent streams itself).
  struct RowScratch {
    EmbreeRayStream stream, occlusion;
    RayRow rays, sample_rays;
    std::vector<double> t_fallback;
    HitRow hits, sample_hits;
    std::vector<double> disparity, vparallax;
    std::vector<uint8_t> projected;
    std::vector<Eigen::Vector3f> radiance;
    ShadeScratch shade;
  };

  static FloatRayStream Floats(EmbreeRayStream* s) {
    return {s->org[0].data(), s->org[1].data(), s->org[2].data(),
            s->dir[0].data(), s->dir[1].data(), s->dir[2].data(),
            s->tfar.data(),   s->geom.data(),   RTC_INVALID_GEOMETRY_ID};
  }

  // The surface points of the traced stream (of `rays`, whose directions need not be
  // normalised), refined on their triangles' planes in double precision. Embree writes geomID
  // only on a hit, and RTC_INVALID_GEOMETRY_ID read as an int is -1: no surface.
  void ResolveStream(const EmbreeRayStream& s, const RayRow& rays, RowScratch* sc,
                     HitRow* hits) const {
    const size_t n = rays.size();
    sc->t_fallback.resize(n);
    std::copy(s.tfar.begin(), s.tfar.begin() + n, sc->t_fallback.begin());
    static_assert(static_cast<int>(RTC_INVALID_GEOMETRY_ID) == -1);
    const QueryView q{reinterpret_cast<const int*>(s.geom.data()),
                      reinterpret_cast<const int*>(s.prim.data()), s.u.data(), s.v.data(),
                      sc->t_fallback.data()};
    ResolveRow(geometries_, q, rays, hits);
  }

  // radiance[x] = (or +=, when `accumulate`) the shading of hits[x] seen along rays.d[x].
  void ShadeRow(RTCIntersectContext* ctx, const HitRow& hits, const RayRow& rays, float light_gain,
                bool accumulate, RowScratch* sc) const {
    sim::ShadeRow(
        scene_, lights_, hits, rays, light_gain, accumulate,
        [&](const Eigen::Vector3d& from, const Eigen::Vector3d& to) {
          return Occluded(ctx, from, to);
        },
        &sc->shade, sc->radiance.data());
  }

  void RenderRow(Side side, int frame_index, int y, Frame* frame, RowScratch* sc) const {
    const int c = static_cast<int>(side);
    const Intrinsics& in = rig_.intrinsics(side);
    const int w = in.width_px;
    const Eigen::Isometry3d& rig_from_cam = rig_.rig_from_cam(side);
    const Eigen::Matrix3d cam_from_rig_r = rig_from_cam.linear().transpose();
    const Eigen::Vector3d origin = rig_from_cam.translation();
    const int spp = scene_.render.samples_per_pixel;
    const bool single = spp == 1 && !rig_.options().defocus.enabled;
    const auto light_gain = static_cast<float>(scene_.LightGain(frame_index));
    sc->stream.Resize(w);
    sc->hits.Resize(w);
    sc->radiance.assign(w, Eigen::Vector3f::Zero());
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;

    // Chief rays: the ground truth.
    const size_t row = static_cast<size_t>(y) * w;
    const FloatRayStream chief = Floats(&sc->stream);
    ChiefRayRow(rig_from_cam.linear(), origin, &chief_dirs_[c][row], w, &sc->rays, &chief);
    rtcIntersectNp(rtc_scene_, &ctx, sc->stream.rayhits(), w);
    CameraImages& img = frame->camera[c];
    auto* depth = img.depth_mm.ptr<float>(y);
    auto* labels = img.labels.ptr<uint8_t>(y);
    auto* normals = img.normals.empty() ? nullptr : img.normals.ptr<cv::Vec3f>(y);
    ResolveStream(sc->stream, sc->rays, sc, &sc->hits);
    WriteTruthRow(scene_, sc->hits, cam_from_rig_r, origin, depth, normals, labels);

    if (side == Side::kLeft) DisparityRow(y, &ctx, sc, frame);

    if (single) {
      ShadeRow(&ctx, sc->hits, sc->rays, light_gain, false, sc);
    } else {
      RayRow& rays = sc->sample_rays;
      HitRow& hs = sc->sample_hits;
      rays.Resize(w, false);
      hs.Resize(w);
      EmbreeRayStream& st = sc->stream;
      for (int s = 0; s < spp; ++s) {
        for (int x = 0; x < w; ++x) {
          Eigen::Vector3d o_cam = Eigen::Vector3d::Zero(), d_cam = Eigen::Vector3d::UnitZ();
          bool ok = false;
          SampleRay(scene_, rig_, side, frame_index, row + x, s, x, y, &o_cam, &d_cam, &ok);
          const Eigen::Vector3d o = rig_from_cam * o_cam;
          const Eigen::Vector3d d = rig_from_cam.linear() * d_cam;
          for (int k = 0; k < 3; ++k) {
            rays.o[k][x] = o[k];
            rays.d[k][x] = d[k];
            // Inactive where the distortion is not invertible: origin 0, direction +z.
            st.org[k][x] = ok ? static_cast<float>(o[k]) : 0.0f;
            st.dir[k][x] = ok ? static_cast<float>(d[k]) : (k == 2 ? 1.0f : 0.0f);
          }
          st.tfar[x] = ok ? std::numeric_limits<float>::infinity() : -1.0f;
          st.geom[x] = RTC_INVALID_GEOMETRY_ID;
        }
        rtcIntersectNp(rtc_scene_, &ctx, st.rayhits(), w);
        ResolveStream(st, rays, sc, &hs);
        ShadeRow(&ctx, hs, rays, light_gain, true, sc);
      }
      for (int x = 0; x < w; ++x) sc->radiance[x] /= static_cast<float>(spp);
    }

    DigitiseRow(scene_, rig_, frame_index, c, y, sc->radiance, img.rgb.ptr<cv::Vec3b>(y));
  }

  // For each left pixel of row y with a surface point: its exact projections into both cameras,
  // kept where the right camera sees the point (an occlusion ray from the right centre).
  void DisparityRow(int y, RTCIntersectContext* ctx, RowScratch* sc, Frame* frame) const {
    const Intrinsics& in = rig_.intrinsics(Side::kLeft);
    const StereoProjector projector(rig_);
    const Eigen::Vector3d right_centre = rig_.rig_from_cam(Side::kRight).translation();
    float* disp = frame->disparity_left.ptr<float>(y);
    float* vpar = frame->vparallax_left.ptr<float>(y);
    projector.ProjectRow(sc->hits, &sc->disparity, &sc->vparallax, &sc->projected);
    EmbreeRayStream& occ = sc->occlusion;
    occ.Resize(in.width_px);
    OcclusionRayRow(sc->hits, sc->projected.data(), right_centre, Floats(&occ));
    rtcOccludedNp(rtc_scene_, ctx, occ.rays(), static_cast<unsigned>(in.width_px));
    for (int x = 0; x < in.width_px; ++x) {
      // Embree sets tfar to -inf when something is in the way.
      const bool seen = sc->projected[x] && !(occ.tfar[x] < 0);
      disp[x] = seen ? static_cast<float>(sc->disparity[x]) : kNaN;
      vpar[x] = seen ? static_cast<float>(sc->vparallax[x]) : kNaN;
    }
  }

  Scene scene_;
  StereoRig rig_;
  LightArrays lights_;
  mutable tbb::task_arena arena_;
  tbb::enumerable_thread_specific<RowScratch> scratch_;      // per worker, reused across frames
  tbb::enumerable_thread_specific<RawScratch> raw_scratch_;  // the floors' rays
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
  std::vector<PlacedMesh> geometries_;
  std::vector<RTCGeometry> handles_;            // views of the owned geometries, scene order
  std::vector<Eigen::Vector3f> chief_dirs_[2];  // unit, in the camera frame; NaN: not invertible
};

}  // namespace

std::unique_ptr<Renderer> MakeEmbreeRenderer(const Scene& scene) {
  return std::make_unique<EmbreeRenderer>(scene);
}

}  // namespace twin::sim
