// One Embree ray from double-precision origin and direction (the renderer and the mesh ray
// caster share it). Internal to sim/.
#pragma once

#include <embree3/rtcore.h>

#include <Eigen/Core>
#include <limits>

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

}  // namespace twin::sim
