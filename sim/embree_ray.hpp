// One Embree ray from double-precision origin and direction (the renderer and the mesh ray
// caster share it), and a reusable stream of rays in Embree's pointer-SoA layout. Internal to
// sim/.
#pragma once

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <limits>
#include <vector>

namespace twin::sim {

inline RTCRayHit MakeEmbreeRay(const Eigen::Vector3d& o, const Eigen::Vector3d& d, float tnear = 0,
                               float tfar = std::numeric_limits<float>::infinity()) {
  RTCRayHit rh;
  rh.ray.org_x = static_cast<float>(o.x());
  rh.ray.org_y = static_cast<float>(o.y());
  rh.ray.org_z = static_cast<float>(o.z());
  rh.ray.dir_x = static_cast<float>(d.x());
  rh.ray.dir_y = static_cast<float>(d.y());
  rh.ray.dir_z = static_cast<float>(d.z());
  rh.ray.tnear = tnear;
  rh.ray.tfar = tfar;
  rh.ray.time = 0;
  rh.ray.mask = 0xFFFFFFFFu;
  rh.ray.id = 0;
  rh.ray.flags = 0;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  return rh;
}

// Rays and their hits as separate arrays (rtcIntersectNp, rtcOccludedNp): the renderer fills
// origins, directions, tfar and geomID with vectorised loops, and reads the hits the same way.
// Resize fills the fields it does not vary: tnear 0, time 0, mask all, id 0, flags 0.
class EmbreeRayStream {
 public:
  EmbreeRayStream() = default;
  EmbreeRayStream(const EmbreeRayStream&) = delete;  // the pointers below are into this one
  EmbreeRayStream& operator=(const EmbreeRayStream&) = delete;

  std::vector<float> org[3], dir[3], tfar, u, v;
  std::vector<unsigned> prim, geom;

  void Resize(size_t n) {
    if (n == tfar.size()) return;
    for (int k = 0; k < 3; ++k) {
      org[k].resize(n);
      dir[k].resize(n);
      ng_[k].resize(n);
    }
    tfar.resize(n);
    u.resize(n);
    v.resize(n);
    prim.resize(n);
    geom.resize(n);
    inst_.resize(n);
    tnear_.assign(n, 0.0f);
    time_.assign(n, 0.0f);
    mask_.assign(n, 0xFFFFFFFFu);
    id_.assign(n, 0u);
    flags_.assign(n, 0u);
    np_.ray = {org[0].data(), org[1].data(), org[2].data(), tnear_.data(),
               dir[0].data(), dir[1].data(), dir[2].data(), time_.data(),
               tfar.data(),   mask_.data(),  id_.data(),    flags_.data()};
    np_.hit.Ng_x = ng_[0].data();
    np_.hit.Ng_y = ng_[1].data();
    np_.hit.Ng_z = ng_[2].data();
    np_.hit.u = u.data();
    np_.hit.v = v.data();
    np_.hit.primID = prim.data();
    np_.hit.geomID = geom.data();
    for (unsigned*& p : np_.hit.instID) p = inst_.data();
  }
  size_t size() const { return tfar.size(); }
  const RTCRayHitNp* rayhits() const { return &np_; }
  const RTCRayNp* rays() const { return &np_.ray; }

 private:
  std::vector<float> ng_[3], tnear_, time_;
  std::vector<unsigned> mask_, id_, flags_, inst_;
  RTCRayHitNp np_{};
};

}  // namespace twin::sim
