#include "sim/ray_caster.hpp"

#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_reduce.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "fmt/format.h"
#include "sim/embree_ray.hpp"

namespace twin::sim {

struct MeshRayCaster::Impl {
  struct Release {
    void operator()(RTCDeviceTy* d) const { rtcReleaseDevice(d); }
    void operator()(RTCSceneTy* s) const { rtcReleaseScene(s); }
  };
  std::unique_ptr<RTCDeviceTy, Release> device;
  std::unique_ptr<RTCSceneTy, Release> scene;
};

MeshRayCaster::MeshRayCaster(const TriangleMesh& mesh) : mesh_(mesh), impl_(new Impl) {
  impl_->device.reset(rtcNewDevice(nullptr));
  if (!impl_->device) throw std::runtime_error("cannot create an Embree device");
  impl_->scene.reset(rtcNewScene(impl_->device.get()));
  if (!impl_->scene) throw std::runtime_error("cannot create an Embree scene");
  RTCGeometry g = rtcNewGeometry(impl_->device.get(), RTC_GEOMETRY_TYPE_TRIANGLE);
  if (g == nullptr) throw std::runtime_error("cannot create an Embree geometry");
  auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), mesh.vertices_mm.size()));
  auto* idx = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.faces.size()));
  if (v == nullptr || idx == nullptr) {
    rtcReleaseGeometry(g);
    throw std::runtime_error("cannot allocate Embree buffers");
  }
  for (size_t i = 0; i < mesh.vertices_mm.size(); ++i) {
    for (int k = 0; k < 3; ++k) v[3 * i + k] = mesh.vertices_mm[i][k];
  }
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) idx[3 * f + k] = static_cast<unsigned>(mesh.faces[f][k]);
  }
  rtcCommitGeometry(g);
  rtcAttachGeometry(impl_->scene.get(), g);
  rtcReleaseGeometry(g);  // the scene holds it now
  rtcCommitScene(impl_->scene.get());
  if (rtcGetDeviceError(impl_->device.get()) != RTC_ERROR_NONE)
    throw std::runtime_error("Embree failed to build the mesh's ray-casting scene");
}

MeshRayCaster::~MeshRayCaster() = default;

MeshRayCaster::Hit MeshRayCaster::Cast(const Eigen::Vector3d& o, const Eigen::Vector3d& dir,
                                       double t_min, double t_max) const {
  const double len = dir.norm();
  Hit out;
  if (!(len > 0)) return out;
  const Eigen::Vector3d d = dir / len;
  RTCRayHit rh =
      MakeEmbreeRay(o, d, static_cast<float>(t_min), static_cast<float>(std::min(t_max, 1e30)));
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  rtcIntersect1(impl_->scene.get(), &ctx, &rh);
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return out;
  out.hit = true;
  out.face = static_cast<int>(rh.hit.primID);
  const Eigen::Vector3i& f = mesh_.faces[out.face];
  const Eigen::Vector3d a = mesh_.vertices_mm[f[0]].cast<double>(),
                        b = mesh_.vertices_mm[f[1]].cast<double>(),
                        c = mesh_.vertices_mm[f[2]].cast<double>();
  out.face_normal = (b - a).cross(c - a).normalized();
  // The exact distance to the face's plane, in double (Embree's t is float).
  const double denom = out.face_normal.dot(d);
  out.t_mm = std::abs(denom) > 1e-12 ? out.face_normal.dot(a - o) / denom : rh.ray.tfar;
  out.point_mm = o + out.t_mm * d;
  return out;
}

namespace {

// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection, 5.1.5).
Eigen::Vector3d ClosestOnTriangle(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                                  const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + d1 / (d1 - d3) * ab;
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + d2 / (d2 - d6) * ac;
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0)
    return b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b);
  const double denom = 1 / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

}  // namespace

double MeshRayCaster::Distance(const TriangleMesh& mesh, const Eigen::Vector3d& p,
                               Eigen::Vector3d* nearest) {
  struct Best {
    double d2 = std::numeric_limits<double>::infinity();
    Eigen::Vector3d q = Eigen::Vector3d::Zero();
  };
  const Best best = tbb::parallel_reduce(
      tbb::blocked_range<size_t>(0, mesh.faces.size(), 4096), Best{},
      [&](const tbb::blocked_range<size_t>& r, Best b) {
        for (size_t f = r.begin(); f < r.end(); ++f) {
          const Eigen::Vector3i& t = mesh.faces[f];
          const Eigen::Vector3d q = ClosestOnTriangle(p, mesh.vertices_mm[t[0]].cast<double>(),
                                                      mesh.vertices_mm[t[1]].cast<double>(),
                                                      mesh.vertices_mm[t[2]].cast<double>());
          const double d2 = (q - p).squaredNorm();
          // Ties go to the lower face index, so that the answer does not depend on the split.
          if (d2 < b.d2) b = {d2, q};
        }
        return b;
      },
      [](const Best& a, const Best& b) { return b.d2 < a.d2 ? b : a; });
  if (nearest != nullptr) *nearest = best.q;
  return std::sqrt(best.d2);
}

}  // namespace twin::sim
