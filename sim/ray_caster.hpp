// Rays against one triangle mesh (Embree), for measuring meshes rather than rendering them: the
// dorsal height map of a skull and its bone thickness. Frame: the mesh's own, millimetres.
#pragma once

#include <Eigen/Core>
#include <memory>

#include "sim/mesh.hpp"

namespace twin::sim {

class MeshRayCaster {
 public:
  // Keeps a reference to `mesh`, which must outlive the caster. Throws std::runtime_error when
  // Embree fails.
  explicit MeshRayCaster(const TriangleMesh& mesh);
  ~MeshRayCaster();
  MeshRayCaster(const MeshRayCaster&) = delete;
  MeshRayCaster& operator=(const MeshRayCaster&) = delete;

  struct Hit {
    bool hit = false;
    double t_mm = 0;  // along the unit direction
    int face = -1;
    Eigen::Vector3d point_mm = Eigen::Vector3d::Zero();
    Eigen::Vector3d face_normal = Eigen::Vector3d::Zero();  // unit, the outward (CCW) side
  };
  // The first hit along origin + t dir for t in (t_min, t_max); `dir` need not be unit. Thread
  // safe.
  Hit Cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_min = 0,
           double t_max = 1e30) const;

  // Distance (mm) from `p` to the nearest point of the mesh (exact, over every triangle; for a
  // few points, e.g. landmarks). *nearest, when given, receives that point.
  static double Distance(const TriangleMesh& mesh, const Eigen::Vector3d& p,
                         Eigen::Vector3d* nearest = nullptr);

 private:
  struct Impl;
  const TriangleMesh& mesh_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace twin::sim
