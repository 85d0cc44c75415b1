#include "sim/shading.hpp"

#include <bit>
#include <numbers>

#include "sim/simd.hpp"

namespace twin::sim {

void PlacedMesh::Place(const Eigen::Isometry3d& pose) {
  rig_from_object = pose;
  object_from_rig = pose.inverse();
  const std::vector<Eigen::Vector3f>& src = object->mesh.vertices_mm;
  vertices_in_rig.resize(src.size());
  for (size_t i = 0; i < src.size(); ++i) vertices_in_rig[i] = pose * src[i].cast<double>();
}

namespace {

// Faces of one object gathered lane by lane as a structure of arrays (rig frame, mm): each
// lane's face's first vertex and two edges, vertex normals and uvs (when the mesh has them).
// A block of rays on one face reads lane 0 only.
constexpr int kResolveLanes = 32;  // rays per gathered block (a few more: runs are not split)
constexpr int kUniformRun = 4;     // this many consecutive rays on one face: resolved as a run
constexpr int kLaneCapacity = kResolveLanes + kUniformRun;
struct FaceLanes {
  double v0[3][kLaneCapacity], e1[3][kLaneCapacity], e2[3][kLaneCapacity];
  float n0[3][kLaneCapacity], n1[3][kLaneCapacity], n2[3][kLaneCapacity];
  float uv0[2][kLaneCapacity], uv1[2][kLaneCapacity], uv2[2][kLaneCapacity];
};

// The rays and answers of a block, offset to its first ray: the rays' origins (index 0 only
// when shared), directions and queries; the hits' points (rig and object frame), normals, uvs.
struct ResolveIo {
  const double *ox, *oy, *oz, *dx, *dy, *dz, *t_fallback;
  const float *u, *v;
  double *px, *py, *pz, *qx, *qy, *qz, *nx, *ny, *nz;
  float *uvx, *uvy;
};

// The pose of the block's object: object_from_rig (rotation, translation), rig_from_object's
// rotation; row-major.
struct ResolvePose {
  double r_or[3][3], t_or[3], r_ro[3][3];
};

// The resolve's arithmetic lane by lane (as written in plain Eigen before the row kernels; the
// tests keep that version), every branch a select. Eigen's orders are kept:
// double dot products and Isometry3d products sum left to right ((a0 + a1) + a2), the third
// row of a Matrix3d product and float sums of three right first (a0 + (a1 + a2)); normalize
// divides each component by the root, and only a nonzero vector. kOneFace: every ray on the
// face of lane 0 (the same operations on the same values, so the same bits, with the face's
// part computed once).
template <bool kNormals, bool kUvs, bool kSharedOrigin, bool kOneFace>
[[gnu::always_inline]] inline void ResolveLoop(const ResolvePose& f, int count,
                                               const FaceLanes* __restrict b, const ResolveIo& io) {
  const double *const ox = io.ox, *const oy = io.oy, *const oz = io.oz;
  const double *const dxs = io.dx, *const dys = io.dy, *const dzs = io.dz;
  const double* const tf = io.t_fallback;
  const float *const us = io.u, *const vs = io.v;
  double *const px_out = io.px, *const py_out = io.py, *const pz_out = io.pz;
  double *const qx_out = io.qx, *const qy_out = io.qy, *const qz_out = io.qz;
  double *const nx_out = io.nx, *const ny_out = io.ny, *const nz_out = io.nz;
  float *const uvx_out = io.uvx, *const uvy_out = io.uvy;
  // The pose in locals: read through `f` inside the loop, GCC sinks the normal's loads into a
  // branch that it then cannot turn into a select.
  const double a00 = f.r_or[0][0], a01 = f.r_or[0][1], a02 = f.r_or[0][2], at0 = f.t_or[0];
  const double a10 = f.r_or[1][0], a11 = f.r_or[1][1], a12 = f.r_or[1][2], at1 = f.t_or[1];
  const double a20 = f.r_or[2][0], a21 = f.r_or[2][1], a22 = f.r_or[2][2], at2 = f.t_or[2];
  const double b00 = f.r_ro[0][0], b01 = f.r_ro[0][1], b02 = f.r_ro[0][2];
  const double b10 = f.r_ro[1][0], b11 = f.r_ro[1][1], b12 = f.r_ro[1][2];
  const double b20 = f.r_ro[2][0], b21 = f.r_ro[2][1], b22 = f.r_ro[2][2];
  TWIN_IVDEP
  for (int i = 0; i < count; ++i) {
    const int l = kOneFace ? 0 : i;       // the lane of the ray's face
    const int o = kSharedOrigin ? 0 : i;  // the ray's origin
    const double e1x = b->e1[0][l], e1y = b->e1[1][l], e1z = b->e1[2][l];
    const double e2x = b->e2[0][l], e2y = b->e2[1][l], e2z = b->e2[2][l];
    const double ngx = e1y * e2z - e1z * e2y, ngy = e1z * e2x - e1x * e2z,
                 ngz = e1x * e2y - e1y * e2x;
    const double dx = dxs[i], dy = dys[i], dz = dzs[i];
    const double rx = ox[o], ry = oy[o], rz = oz[o];
    const double denom = (dx * ngx + dy * ngy) + dz * ngz;
    const double ng2 = (ngx * ngx + ngy * ngy) + ngz * ngz;
    const double d2 = (dx * dx + dy * dy) + dz * dz;
    const double wx = b->v0[0][l] - rx, wy = b->v0[1][l] - ry, wz = b->v0[2][l] - rz;
    const double t_plane = ((wx * ngx + wy * ngy) + wz * ngz) / denom;
    const double t_fallback = tf[i];  // loaded either way: a select, not a branch
    const double t = denom * denom > 1e-24 * ng2 * d2 ? t_plane : t_fallback;
    const double px = rx + t * dx, py = ry + t * dy, pz = rz + t * dz;
    px_out[i] = px, py_out[i] = py, pz_out[i] = pz;
    qx_out[i] = ((a00 * px + a01 * py) + a02 * pz) + at0;
    qy_out[i] = ((a10 * px + a11 * py) + a12 * pz) + at1;
    qz_out[i] = ((a20 * px + a21 * py) + a22 * pz) + at2;
    const float u = us[i], v = vs[i];
    const float w = 1 - u - v;
    double nx = ngx, ny = ngy, nz = ngz;
    if constexpr (kNormals) {
      const float sx = (w * b->n0[0][l] + u * b->n1[0][l]) + v * b->n2[0][l];
      const float sy = (w * b->n0[1][l] + u * b->n1[1][l]) + v * b->n2[1][l];
      const float sz = (w * b->n0[2][l] + u * b->n1[2][l]) + v * b->n2[2][l];
      // Eigen's allFinite: x - x is 0 for every finite x (NaN otherwise). Bitwise &: no branches.
      const bool finite = (sx - sx == 0) & (sy - sy == 0) & (sz - sz == 0);
      const bool use = finite & (sx * sx + (sy * sy + sz * sz) > 0);
      const double dsx = sx, dsy = sy, dsz = sz;
      const double mx = (b00 * dsx + b01 * dsy) + b02 * dsz;
      const double my = (b10 * dsx + b11 * dsy) + b12 * dsz;
      const double mz = b20 * dsx + (b21 * dsy + b22 * dsz);
      nx = use ? mx : nx;
      ny = use ? my : ny;
      nz = use ? mz : nz;
    }
    const double n2 = (nx * nx + ny * ny) + nz * nz;
    const double len = std::sqrt(n2);
    nx = n2 > 0 ? nx / len : nx;
    ny = n2 > 0 ? ny / len : ny;
    nz = n2 > 0 ? nz / len : nz;
    // Two-sided: face the ray. The geometric normal decides the side.
    const bool back = denom > 0;
    nx = back ? -nx : nx;
    ny = back ? -ny : ny;
    nz = back ? -nz : nz;
    const bool away = (nx * dx + ny * dy) + nz * dz > 0;
    const double glen = std::sqrt(ng2);
    const double sign = back ? -1.0 : 1.0;
    const double gx = (ng2 > 0 ? ngx / glen : ngx) * sign, gy = (ng2 > 0 ? ngy / glen : ngy) * sign,
                 gz = (ng2 > 0 ? ngz / glen : ngz) * sign;
    nx_out[i] = away ? gx : nx;
    ny_out[i] = away ? gy : ny;
    nz_out[i] = away ? gz : nz;
    if constexpr (kUvs) {
      uvx_out[i] = (w * b->uv0[0][l] + u * b->uv1[0][l]) + v * b->uv2[0][l];
      uvy_out[i] = (w * b->uv0[1][l] + u * b->uv1[1][l]) + v * b->uv2[1][l];
    } else {
      uvx_out[i] = 0;
      uvy_out[i] = 0;
    }
  }
}

template <bool kSharedOrigin, bool kOneFace>
[[gnu::always_inline]] inline void ResolveBy(const ResolvePose& f, bool normals, bool uvs,
                                             int count, const FaceLanes* __restrict b,
                                             const ResolveIo& io) {
  if (normals && uvs) {
    ResolveLoop<true, true, kSharedOrigin, kOneFace>(f, count, b, io);
  } else if (normals) {
    ResolveLoop<true, false, kSharedOrigin, kOneFace>(f, count, b, io);
  } else if (uvs) {
    ResolveLoop<false, true, kSharedOrigin, kOneFace>(f, count, b, io);
  } else {
    ResolveLoop<false, false, kSharedOrigin, kOneFace>(f, count, b, io);
  }
}

TWIN_SIMD_CLONES void ResolveKernel(const ResolvePose& f, bool normals, bool uvs,
                                    bool shared_origin, bool one_face, int count,
                                    const FaceLanes* __restrict b, const ResolveIo& io) {
  if (shared_origin) {
    if (one_face) {
      ResolveBy<true, true>(f, normals, uvs, count, b, io);
    } else {
      ResolveBy<true, false>(f, normals, uvs, count, b, io);
    }
  } else if (one_face) {
    ResolveBy<false, true>(f, normals, uvs, count, b, io);
  } else {
    ResolveBy<false, false>(f, normals, uvs, count, b, io);
  }
}

// Face `face` of mesh (g, m) into lane l.
void GatherFace(const PlacedMesh& g, const TriangleMesh& m, bool normals, bool uvs, int face, int l,
                FaceLanes* b) {
  const Eigen::Vector3i& f = m.faces[face];
  const Eigen::Vector3d& v0 = g.vertices_in_rig[f[0]];
  const Eigen::Vector3d& v1 = g.vertices_in_rig[f[1]];
  const Eigen::Vector3d& v2 = g.vertices_in_rig[f[2]];
  for (int k = 0; k < 3; ++k) {
    b->v0[k][l] = v0[k];
    b->e1[k][l] = v1[k] - v0[k];
    b->e2[k][l] = v2[k] - v0[k];
  }
  if (normals) {
    for (int k = 0; k < 3; ++k) {
      b->n0[k][l] = m.normals[f[0]][k];
      b->n1[k][l] = m.normals[f[1]][k];
      b->n2[k][l] = m.normals[f[2]][k];
    }
  }
  if (uvs) {
    for (int k = 0; k < 2; ++k) {
      b->uv0[k][l] = m.uvs[f[0]][k];
      b->uv1[k][l] = m.uvs[f[1]][k];
      b->uv2[k][l] = m.uvs[f[2]][k];
    }
  }
}

}  // namespace

void HitRow::Resize(size_t size) {
  object.resize(size);
  face.resize(size);
  for (int k = 0; k < 3; ++k) {
    p[k].resize(size);
    n[k].resize(size);
    p_object[k].resize(size);
  }
  for (int k = 0; k < 2; ++k) uv[k].resize(size);
}

Hit HitRow::Get(size_t i) const {
  Hit h;
  h.valid = valid(i);
  h.object = object[i];
  h.face = face[i];
  h.p_in_rig = {p[0][i], p[1][i], p[2][i]};
  h.n_in_rig = {n[0][i], n[1][i], n[2][i]};
  h.p_in_object = {p_object[0][i], p_object[1][i], p_object[2][i]};
  h.uv = {uv[0][i], uv[1][i]};
  return h;
}

void RayRow::Resize(size_t n, bool shared) {
  shared_origin = shared;
  for (int k = 0; k < 3; ++k) {
    o[k].resize(shared ? 1 : n);
    d[k].resize(n);
  }
}

Eigen::Vector3d RayRow::Origin(size_t i) const {
  const size_t j = shared_origin ? 0 : i;
  return {o[0][j], o[1][j], o[2][j]};
}

void RowQueries::Resize(size_t n) {
  object.resize(n);
  face.resize(n);
  u.resize(n);
  v.resize(n);
  t_fallback.resize(n);
}

void ResolveRow(const std::vector<PlacedMesh>& meshes, const QueryView& q, const RayRow& rays,
                HitRow* out) {
  const size_t n = rays.size();
  // Every query with a surface gets one (object and face as asked).
  std::copy(q.object, q.object + n, out->object.begin());
  std::copy(q.face, q.face + n, out->face.begin());
  // The length of the run of rays on the face of ray j, counted up to `cap`.
  const auto run_at = [&](size_t j, size_t cap) {
    size_t e = j + 1;
    while (e < n && e - j < cap && q.object[e] == q.object[j] && q.face[e] == q.face[j]) ++e;
    return e - j;
  };
  FaceLanes b;
  ResolvePose pose;
  int posed = -1;  // the object `pose` holds
  size_t i = 0;
  while (i < n) {
    const int object = q.object[i];
    if (object < 0) {
      ++i;
      continue;
    }
    const PlacedMesh& g = meshes[object];
    const TriangleMesh& m = g.object->mesh;
    const bool normals = !m.normals.empty(), uvs = !m.uvs.empty();
    if (posed != object) {
      for (int r = 0; r < 3; ++r) {
        pose.t_or[r] = g.object_from_rig.translation()[r];
        for (int c = 0; c < 3; ++c) {
          pose.r_or[r][c] = g.object_from_rig.linear()(r, c);
          pose.r_ro[r][c] = g.rig_from_object.linear()(r, c);
        }
      }
      posed = object;
    }
    const size_t first = i;
    size_t count = run_at(i, n);
    const bool one_face = count >= kUniformRun;
    if (one_face) {
      GatherFace(g, m, normals, uvs, q.face[i], 0, &b);
      i += count;
    } else {
      // Short runs on this object, gathered lane by lane up to a block.
      count = 0;
      while (i < n && count < kResolveLanes && q.object[i] == object) {
        const size_t r = run_at(i, kUniformRun);
        if (r >= kUniformRun) break;
        for (size_t k = 0; k < r; ++k) GatherFace(g, m, normals, uvs, q.face[i], count++, &b);
        i += r;
      }
    }
    const size_t o = rays.shared_origin ? 0 : first;
    const ResolveIo io{&rays.o[0][o],
                       &rays.o[1][o],
                       &rays.o[2][o],
                       &rays.d[0][first],
                       &rays.d[1][first],
                       &rays.d[2][first],
                       &q.t_fallback[first],
                       &q.u[first],
                       &q.v[first],
                       &out->p[0][first],
                       &out->p[1][first],
                       &out->p[2][first],
                       &out->p_object[0][first],
                       &out->p_object[1][first],
                       &out->p_object[2][first],
                       &out->n[0][first],
                       &out->n[1][first],
                       &out->n[2][first],
                       &out->uv[0][first],
                       &out->uv[1][first]};
    ResolveKernel(pose, normals, uvs, rays.shared_origin, one_face, static_cast<int>(count), &b,
                  io);
  }
}

namespace {

// Rows 0 and 1 of Eigen's Matrix3d * Vector3d sum left to right, row 2 the last two first.
template <bool kStream>
[[gnu::always_inline]] inline void ChiefRayLoop(const double (&r)[3][3], const float (&o)[3],
                                                const float* __restrict dirs_cam, size_t n,
                                                double* __restrict dx, double* __restrict dy,
                                                double* __restrict dz, const FloatRayStream& s) {
  float *const ox = s.ox, *const oy = s.oy, *const oz = s.oz;
  float *const fx = s.dx, *const fy = s.dy, *const fz = s.dz, *const tfar = s.tfar;
  unsigned* const geom = s.geom;
  const unsigned invalid = s.invalid;
  const float o0 = o[0], o1 = o[1], o2 = o[2];  // in locals, so that the selects stay selects
  TWIN_IVDEP
  for (size_t i = 0; i < n; ++i) {
    const float cx = dirs_cam[3 * i], cy = dirs_cam[3 * i + 1], cz = dirs_cam[3 * i + 2];
    const double a = cx, b = cy, c = cz;
    const double x = (r[0][0] * a + r[0][1] * b) + r[0][2] * c;
    const double y = (r[1][0] * a + r[1][1] * b) + r[1][2] * c;
    const double z = r[2][0] * a + (r[2][1] * b + r[2][2] * c);
    dx[i] = x, dy[i] = y, dz[i] = z;
    if constexpr (kStream) {
      const bool finite = (cx - cx == 0) & (cy - cy == 0) & (cz - cz == 0);
      ox[i] = finite ? o0 : 0.0f;
      oy[i] = finite ? o1 : 0.0f;
      oz[i] = finite ? o2 : 0.0f;
      fx[i] = finite ? static_cast<float>(x) : 0.0f;
      fy[i] = finite ? static_cast<float>(y) : 0.0f;
      fz[i] = finite ? static_cast<float>(z) : 1.0f;
      tfar[i] = finite ? std::numeric_limits<float>::infinity() : -1.0f;
      geom[i] = invalid;
    }
  }
}

TWIN_SIMD_CLONES void ChiefRayKernel(const double (&r)[3][3], const float (&o)[3],
                                     const float* __restrict dirs_cam, size_t n,
                                     double* __restrict dx, double* __restrict dy,
                                     double* __restrict dz, const FloatRayStream* s) {
  if (s != nullptr) {
    ChiefRayLoop<true>(r, o, dirs_cam, n, dx, dy, dz, *s);
  } else {
    ChiefRayLoop<false>(r, o, dirs_cam, n, dx, dy, dz, FloatRayStream{});
  }
}

}  // namespace

void ChiefRayRow(const Eigen::Matrix3d& rig_from_cam_r, const Eigen::Vector3d& origin,
                 const Eigen::Vector3f* dirs_cam, size_t n, RayRow* rays,
                 const FloatRayStream* stream) {
  rays->Resize(n, true);
  double r[3][3];
  float o[3];
  for (int i = 0; i < 3; ++i) {
    rays->o[i][0] = origin[i];
    o[i] = static_cast<float>(origin[i]);
    for (int k = 0; k < 3; ++k) r[i][k] = rig_from_cam_r(i, k);
  }
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float));
  ChiefRayKernel(r, o, dirs_cam[0].data(), n, rays->d[0].data(), rays->d[1].data(),
                 rays->d[2].data(), stream);
}

LightArrays::LightArrays(const std::vector<PointLight>& lights) {
  for (const PointLight& l : lights) {
    x.push_back(static_cast<float>(l.position_in_rig_mm.x()));
    y.push_back(static_cast<float>(l.position_in_rig_mm.y()));
    z.push_back(static_cast<float>(l.position_in_rig_mm.z()));
    e0.push_back(
        static_cast<float>(l.intensity * l.reference_distance_mm * l.reference_distance_mm));
    r.push_back(l.color.x());
    g.push_back(l.color.y());
    b.push_back(l.color.z());
  }
}

namespace {

// Eigen's Vector3d norm sums the squares left to right.
TWIN_SIMD_CLONES void OcclusionKernel(const double (&from)[3], const double* __restrict px,
                                      const double* __restrict py, const double* __restrict pz,
                                      const uint8_t* __restrict active, size_t n,
                                      const FloatRayStream& s) {
  float *const ox = s.ox, *const oy = s.oy, *const oz = s.oz;
  float *const fx = s.dx, *const fy = s.dy, *const fz = s.dz, *const tfar = s.tfar;
  const auto fox = static_cast<float>(from[0]), foy = static_cast<float>(from[1]),
             foz = static_cast<float>(from[2]);
  TWIN_IVDEP
  for (size_t i = 0; i < n; ++i) {
    const double dx = px[i] - from[0], dy = py[i] - from[1], dz = pz[i] - from[2];
    const double dist = std::sqrt((dx * dx + dy * dy) + dz * dz);
    const bool on = active[i] != 0;
    ox[i] = fox, oy[i] = foy, oz[i] = foz;
    fx[i] = on ? static_cast<float>(dx / dist) : 0.0f;
    fy[i] = on ? static_cast<float>(dy / dist) : 0.0f;
    fz[i] = on ? static_cast<float>(dz / dist) : 1.0f;
    tfar[i] = on ? static_cast<float>(dist - kOcclusionMarginMm) : -1.0f;
  }
}

// Shade's inputs as floats: the point, the normal and the view -d.normalized() (Eigen's
// normalized: the squared norm summed left to right, unchanged when zero).
TWIN_SIMD_CLONES void ShadeInputs(const double* __restrict px, const double* __restrict py,
                                  const double* __restrict pz, const double* __restrict nx,
                                  const double* __restrict ny, const double* __restrict nz,
                                  const double* __restrict ddx, const double* __restrict ddy,
                                  const double* __restrict ddz, size_t n, float* __restrict fpx,
                                  float* __restrict fpy, float* __restrict fpz,
                                  float* __restrict fnx, float* __restrict fny,
                                  float* __restrict fnz, float* __restrict vx, float* __restrict vy,
                                  float* __restrict vz) {
  for (size_t i = 0; i < n; ++i) {
    fpx[i] = static_cast<float>(px[i]), fpy[i] = static_cast<float>(py[i]);
    fpz[i] = static_cast<float>(pz[i]);
    fnx[i] = static_cast<float>(nx[i]), fny[i] = static_cast<float>(ny[i]);
    fnz[i] = static_cast<float>(nz[i]);
    const double dx = ddx[i], dy = ddy[i], dz = ddz[i];
    const double z = (dx * dx + dy * dy) + dz * dz;
    const double len = std::sqrt(z);
    vx[i] = -static_cast<float>(z > 0 ? dx / len : dx);
    vy[i] = -static_cast<float>(z > 0 ? dy / len : dy);
    vz[i] = -static_cast<float>(z > 0 ? dz / len : dz);
  }
}

// b where the bits of `keep` are set, else a.
[[gnu::always_inline]] inline float Blend(float a, float b, uint32_t keep) {
  const uint32_t r = (std::bit_cast<uint32_t>(a) & ~keep) | (std::bit_cast<uint32_t>(b) & keep);
  return std::bit_cast<float>(r);
}

// Shade's last line across the row: ambient plus the light's diffuse and specular sums, into
// (or onto, when kAccumulate) out (interleaved by pixel); pixels without a surface keep theirs.
template <bool kAccumulate>
[[gnu::always_inline]] inline void CombineLoop(
    float ambient, float light_gain, const int* __restrict object, const float* __restrict ar,
    const float* __restrict ag, const float* __restrict ab, const float* __restrict dr,
    const float* __restrict dg, const float* __restrict db, const float* __restrict sr,
    const float* __restrict sg, const float* __restrict sb, size_t n, float* __restrict out) {
  for (size_t i = 0; i < n; ++i) {
    const bool valid = object[i] >= 0;
    const float v0 = ambient * ar[i] + light_gain * (ar[i] * dr[i] + sr[i]);
    const float v1 = ambient * ag[i] + light_gain * (ag[i] * dg[i] + sg[i]);
    const float v2 = ambient * ab[i] + light_gain * (ab[i] * db[i] + sb[i]);
    const float o0 = out[3 * i], o1 = out[3 * i + 1], o2 = out[3 * i + 2];
    const float n0 = kAccumulate ? o0 + v0 : v0, n1 = kAccumulate ? o1 + v1 : v1,
                n2 = kAccumulate ? o2 + v2 : v2;
    // A bitwise blend: written as a select, GCC makes it a conditional store (no vectors).
    const uint32_t keep = 0u - static_cast<uint32_t>(!valid);
    out[3 * i] = Blend(n0, o0, keep);
    out[3 * i + 1] = Blend(n1, o1, keep);
    out[3 * i + 2] = Blend(n2, o2, keep);
  }
}

TWIN_SIMD_CLONES void ShadeCombine(float ambient, float light_gain, bool accumulate,
                                   const int* __restrict object, const float* __restrict ar,
                                   const float* __restrict ag, const float* __restrict ab,
                                   const float* __restrict dr, const float* __restrict dg,
                                   const float* __restrict db, const float* __restrict sr,
                                   const float* __restrict sg, const float* __restrict sb, size_t n,
                                   float* __restrict out) {
  if (accumulate) {
    CombineLoop<true>(ambient, light_gain, object, ar, ag, ab, dr, dg, db, sr, sg, sb, n, out);
  } else {
    CombineLoop<false>(ambient, light_gain, object, ar, ag, ab, dr, dg, db, sr, sg, sb, n, out);
  }
}

// Shade's specular test for light (lx, ly, lz, e0) over m consecutive pixels: lit[j] where Shade
// adds the light's highlight, with its n.h and e0 / r^2.
TWIN_SIMD_CLONES void SpecularLight(float lxi, float lyi, float lzi, float e0, size_t m,
                                    const float* __restrict px, const float* __restrict py,
                                    const float* __restrict pz, const float* __restrict nx,
                                    const float* __restrict ny, const float* __restrict nz,
                                    const float* __restrict vx, const float* __restrict vy,
                                    const float* __restrict vz, float* __restrict ndh_out,
                                    float* __restrict e_out, int* __restrict lit) {
  for (size_t j = 0; j < m; ++j) {
    const float lx = lxi - px[j], ly = lyi - py[j], lz = lzi - pz[j];
    const float r2 = lx * lx + ly * ly + lz * lz;
    const float inv_r = 1.0f / std::sqrt(r2);
    const float ndl = (nx[j] * lx + ny[j] * ly + nz[j] * lz) * inv_r;
    const float hx = lx * inv_r + vx[j], hy = ly * inv_r + vy[j], hz = lz * inv_r + vz[j];
    // Eigen's fixed-size sums of three (n.dot(half), half.norm()) pair the last two first.
    const float ndh =
        (nx[j] * hx + (ny[j] * hy + nz[j] * hz)) / std::sqrt(hx * hx + (hy * hy + hz * hz));
    // Shade skips a light where ndl <= 0 (not where it is NaN) and adds where ndh > 0.
    lit[j] = static_cast<int>(!(ndl <= 0)) & static_cast<int>(ndh > 0);
    ndh_out[j] = ndh;
    e_out[j] = e0 / r2;
  }
}

// Shade's highlight of one light (colour cr, cg, cb) onto the sums of m consecutive pixels of one
// material, where lit[j]: s = e * specular * pow, then s times the colour. Where a pixel is not
// lit the sum gets +0, which leaves its bits: the sums start at +0, and a round-to-nearest sum is
// -0 only when both terms are, so they never hold -0 (and x + 0 is x for every other x).
TWIN_SIMD_CLONES void SpecularAdd(float specular, float cr, float cg, float cb, size_t m,
                                  const float* __restrict e, const float* __restrict pw,
                                  const int* __restrict lit, float* __restrict sr,
                                  float* __restrict sg, float* __restrict sb) {
  for (size_t j = 0; j < m; ++j) {
    const float s = e[j] * specular * pw[j];
    const bool on = lit[j] != 0;
    sr[j] += on ? s * cr : 0.0f;
    sg[j] += on ? s * cg : 0.0f;
    sb[j] += on ? s * cb : 0.0f;
  }
}

// Shade's diffuse sums without shadows, light by light over n hits (structure of arrays): plain
// loops that the compiler vectorises, cloned for wider vector units. Only IEEE-exact operations
// (add, mul, div, sqrt, max) in Shade's order, so every width gives the scalar loop's bits.
TWIN_SIMD_CLONES void DiffuseSums(const LightArrays& lights, const float* __restrict px,
                                  const float* __restrict py, const float* __restrict pz,
                                  const float* __restrict nx, const float* __restrict ny,
                                  const float* __restrict nz, size_t n, float* __restrict dr,
                                  float* __restrict dg, float* __restrict db) {
  for (size_t i = 0; i < lights.x.size(); ++i) {
    const float lxi = lights.x[i], lyi = lights.y[i], lzi = lights.z[i], e0 = lights.e0[i];
    const float cr = lights.r[i], cg = lights.g[i], cb = lights.b[i];
    for (size_t k = 0; k < n; ++k) {
      const float lx = lxi - px[k], ly = lyi - py[k], lz = lzi - pz[k];
      const float r2 = lx * lx + ly * ly + lz * lz;
      const float ndl = std::max(0.0f, (nx[k] * lx + ny[k] * ly + nz[k] * lz) / std::sqrt(r2));
      const float e = e0 / r2 * ndl;
      dr[k] += e * cr;
      dg[k] += e * cg;
      db[k] += e * cb;
    }
  }
}

}  // namespace

void OcclusionRayRow(const HitRow& hits, const uint8_t* active, const Eigen::Vector3d& from,
                     const FloatRayStream& stream) {
  const double f[3] = {from.x(), from.y(), from.z()};
  OcclusionKernel(f, hits.p[0].data(), hits.p[1].data(), hits.p[2].data(), active, hits.size(),
                  stream);
}

void ShadeRowUnshadowed(const Scene& scene, const LightArrays& lights, const HitRow& hits,
                        const RayRow& rays, float light_gain, bool accumulate, ShadeScratch* sc,
                        Eigen::Vector3f* out) {
  const size_t n = hits.size();
  // What Shade computes before its light loops, in the same expressions, across the whole row
  // (pixels without a surface give values nobody reads).
  for (std::vector<float>* a :
       {&sc->px, &sc->py, &sc->pz, &sc->nx, &sc->ny, &sc->nz, &sc->vx, &sc->vy, &sc->vz, &sc->ar,
        &sc->ag, &sc->ab, &sc->dr, &sc->dg, &sc->db, &sc->sr, &sc->sg, &sc->sb}) {
    a->resize(n);
  }
  ShadeInputs(hits.p[0].data(), hits.p[1].data(), hits.p[2].data(), hits.n[0].data(),
              hits.n[1].data(), hits.n[2].data(), rays.d[0].data(), rays.d[1].data(),
              rays.d[2].data(), n, sc->px.data(), sc->py.data(), sc->pz.data(), sc->nx.data(),
              sc->ny.data(), sc->nz.data(), sc->vx.data(), sc->vy.data(), sc->vz.data());
  std::vector<ShadeScratch::ShinyRun>& shiny = sc->shiny;
  shiny.clear();
  for (size_t i = 0; i < n;) {
    if (!hits.valid(i)) {
      ++i;
      continue;
    }
    // A run of pixels on one object: its albedo in one call.
    size_t end = i + 1;
    while (end < n && hits.object[end] == hits.object[i]) ++end;
    const Material& mat = scene.objects[hits.object[i]].mesh.material;
    EvalAlbedoRow(mat, &hits.p_object[0][i], &hits.p_object[1][i], &hits.p_object[2][i],
                  &hits.uv[0][i], &hits.uv[1][i], end - i, &sc->ar[i], &sc->ag[i], &sc->ab[i]);
    const auto specular = static_cast<float>(mat.specular);
    if (specular > 0) shiny.push_back({i, end, specular, static_cast<float>(mat.shininess)});
    i = end;
  }
  for (std::vector<float>* a : {&sc->dr, &sc->dg, &sc->db, &sc->sr, &sc->sg, &sc->sb})
    std::fill(a->begin(), a->end(), 0.0f);
  DiffuseSums(lights, sc->px.data(), sc->py.data(), sc->pz.data(), sc->nx.data(), sc->ny.data(),
              sc->nz.data(), n, sc->dr.data(), sc->dg.data(), sc->db.data());
  // Specular: light by light over the runs of specular pixels, powf per lit pixel.
  for (const ShadeScratch::ShinyRun& run : shiny) {
    const size_t first = run.first, m = run.last - run.first;
    sc->ndh.resize(m);
    sc->e.resize(m);
    sc->pw.resize(m);
    sc->lit.resize(m);
    for (size_t i = 0; i < lights.x.size(); ++i) {
      SpecularLight(lights.x[i], lights.y[i], lights.z[i], lights.e0[i], m, &sc->px[first],
                    &sc->py[first], &sc->pz[first], &sc->nx[first], &sc->ny[first], &sc->nz[first],
                    &sc->vx[first], &sc->vy[first], &sc->vz[first], sc->ndh.data(), sc->e.data(),
                    sc->lit.data());
      for (size_t j = 0; j < m; ++j)
        sc->pw[j] = sc->lit[j] ? std::pow(sc->ndh[j], run.shininess) : 0.0f;
      SpecularAdd(run.specular, lights.r[i], lights.g[i], lights.b[i], m, sc->e.data(),
                  sc->pw.data(), sc->lit.data(), &sc->sr[first], &sc->sg[first], &sc->sb[first]);
    }
  }
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float));
  ShadeCombine(static_cast<float>(scene.render.ambient), light_gain, accumulate, hits.object.data(),
               sc->ar.data(), sc->ag.data(), sc->ab.data(), sc->dr.data(), sc->dg.data(),
               sc->db.data(), sc->sr.data(), sc->sg.data(), sc->sb.data(), n, out[0].data());
}

void SampleRay(const Scene& scene, const StereoRig& rig, Side side, int frame, size_t pixel, int s,
               int x, int y, Eigen::Vector3d* o_cam, Eigen::Vector3d* d_cam, bool* ok) {
  const int spp = scene.render.samples_per_pixel;
  const uint64_t key = HashKey(scene.seed, static_cast<uint64_t>(frame), Stream::kPixelJitter,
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
  *ok = PixelToRay(rig.intrinsics(side), {x + jx, y + jy}, d_cam);
  *o_cam = Eigen::Vector3d::Zero();
  if (*ok && rig.options().defocus.enabled) {
    const uint64_t lk = HashKey(scene.seed, static_cast<uint64_t>(frame), Stream::kLensSample,
                                pixel * 2 + static_cast<uint64_t>(side), static_cast<uint64_t>(s));
    // Uniform point on the aperture disk (polar map), aimed at the focus plane.
    const double rad = rig.aperture_radius_mm() * std::sqrt(ToUnit(Mix64(lk)));
    const double phi = 2 * std::numbers::pi * ToUnit(Mix64(lk ^ 0x1234567ULL));
    const Eigen::Vector3d focus_point = *d_cam * rig.focus_distance_mm();  // d_cam.z == 1
    *o_cam = Eigen::Vector3d(rad * std::cos(phi), rad * std::sin(phi), 0);
    *d_cam = focus_point - *o_cam;
  }
}

std::vector<Eigen::Vector3f> ChiefRays(const Intrinsics& in) {
  std::vector<Eigen::Vector3f> dirs(static_cast<size_t>(in.width_px) * in.height_px);
  for (int y = 0; y < in.height_px; ++y) {
    for (int x = 0; x < in.width_px; ++x) {
      Eigen::Vector3d d;
      dirs[static_cast<size_t>(y) * in.width_px + x] =
          PixelToRay(in, {x, y}, &d) ? Eigen::Vector3f(d.normalized().cast<float>())
                                     : Eigen::Vector3f::Constant(kNaN);
    }
  }
  return dirs;
}

void PrepareFrame(const StereoRig& rig, const std::vector<PlacedMesh>& meshes, int index,
                  Frame* frame) {
  frame->index = index;
  const Eigen::Isometry3d left_from_rig = rig.rig_from_cam(Side::kLeft).inverse();
  frame->cam_left_from_object.clear();
  for (const PlacedMesh& g : meshes)
    frame->cam_left_from_object.push_back(left_from_rig * g.rig_from_object);
  for (int c = 0; c < 2; ++c) {
    const Intrinsics& in = rig.intrinsics(static_cast<Side>(c));
    CameraImages& img = frame->camera[c];
    img.rgb.create(in.height_px, in.width_px, CV_8UC3);
    img.depth_mm.create(in.height_px, in.width_px, CV_32F);
    img.labels.create(in.height_px, in.width_px, CV_8U);
    // Normals are ground truth of the left view only (the right one is not written).
    if (c == 0) img.normals.create(in.height_px, in.width_px, CV_32FC3);
  }
  const Intrinsics& left = rig.intrinsics(Side::kLeft);
  frame->disparity_left.create(left.height_px, left.width_px, CV_32F);
  frame->vparallax_left.create(left.height_px, left.width_px, CV_32F);
}

namespace {

// The depth and normal of WriteTruthRow across the row: Eigen's Matrix3d * Vector3d sums rows 0
// and 1 left to right, row 2 right first.
TWIN_SIMD_CLONES void TruthKernel(const double (&c)[3][3], const double (&origin)[3],
                                  const int* __restrict object, const double* __restrict px,
                                  const double* __restrict py, const double* __restrict pz,
                                  const double* __restrict nx, const double* __restrict ny,
                                  const double* __restrict nz, size_t n, float* __restrict depth,
                                  float* __restrict normals) {
  for (size_t i = 0; i < n; ++i) {
    const bool valid = object[i] >= 0;
    const double qx = px[i] - origin[0], qy = py[i] - origin[1], qz = pz[i] - origin[2];
    const auto z = static_cast<float>(c[2][0] * qx + (c[2][1] * qy + c[2][2] * qz));
    depth[i] = valid ? z : kNaN;
  }
  if (normals == nullptr) return;
  for (size_t i = 0; i < n; ++i) {
    const bool valid = object[i] >= 0;
    const auto n0 = static_cast<float>((c[0][0] * nx[i] + c[0][1] * ny[i]) + c[0][2] * nz[i]);
    const auto n1 = static_cast<float>((c[1][0] * nx[i] + c[1][1] * ny[i]) + c[1][2] * nz[i]);
    const auto n2 = static_cast<float>(c[2][0] * nx[i] + (c[2][1] * ny[i] + c[2][2] * nz[i]));
    normals[3 * i] = valid ? n0 : kNaN;
    normals[3 * i + 1] = valid ? n1 : kNaN;
    normals[3 * i + 2] = valid ? n2 : kNaN;
  }
}

}  // namespace

void WriteTruthRow(const Scene& scene, const HitRow& hits, const Eigen::Matrix3d& cam_from_rig_r,
                   const Eigen::Vector3d& origin, float* depth, cv::Vec3f* normals,
                   uint8_t* labels) {
  double c[3][3], o[3];
  for (int r = 0; r < 3; ++r) {
    o[r] = origin[r];
    for (int k = 0; k < 3; ++k) c[r][k] = cam_from_rig_r(r, k);
  }
  TruthKernel(c, o, hits.object.data(), hits.p[0].data(), hits.p[1].data(), hits.p[2].data(),
              hits.n[0].data(), hits.n[1].data(), hits.n[2].data(), hits.size(), depth,
              normals != nullptr ? normals[0].val : nullptr);
  // Labels by runs of one object.
  for (size_t i = 0; i < hits.size();) {
    if (!hits.valid(i)) {
      labels[i++] = 0;
      continue;
    }
    size_t end = i + 1;
    while (end < hits.size() && hits.object[end] == hits.object[i]) ++end;
    const TriangleMesh& m = scene.objects[hits.object[i]].mesh;
    EvalLabelRow(m.material, m.face_labels, &hits.face[i], &hits.p_object[0][i],
                 &hits.p_object[1][i], &hits.p_object[2][i], &hits.uv[0][i], &hits.uv[1][i],
                 end - i, &labels[i]);
    i = end;
  }
}

StereoProjector::StereoProjector(const StereoRig& rig)
    : left_(rig.intrinsics(Side::kLeft)),
      right_(rig.intrinsics(Side::kRight)),
      left_from_rig_(rig.rig_from_cam(Side::kLeft).inverse()),
      right_from_rig_(rig.rig_from_cam(Side::kRight).inverse()) {}

namespace {

// One camera of ProjectRow: cam_from_rig and the intrinsics with distortion.
struct ProjectCamera {
  double r[3][3], t[3];
  double fx, fy, cx, cy, k1, k2, k3, p1, p2;
  explicit ProjectCamera(const Intrinsics& in, const Eigen::Isometry3d& cam_from_rig)
      : fx(in.fx_px),
        fy(in.fy_px),
        cx(in.cx_px),
        cy(in.cy_px),
        k1(in.distortion.k1),
        k2(in.distortion.k2),
        k3(in.distortion.k3),
        p1(in.distortion.p1),
        p2(in.distortion.p2) {
    for (int i = 0; i < 3; ++i) {
      t[i] = cam_from_rig.translation()[i];
      for (int k = 0; k < 3; ++k) r[i][k] = cam_from_rig.linear()(i, k);
    }
  }
};

// ProjectToPixel's arithmetic (Isometry3d product left to right, then Distort as written).
[[gnu::always_inline]] inline bool ProjectLane(const ProjectCamera& c, double px, double py,
                                               double pz, double* u, double* v) {
  const double x = ((c.r[0][0] * px + c.r[0][1] * py) + c.r[0][2] * pz) + c.t[0];
  const double y = ((c.r[1][0] * px + c.r[1][1] * py) + c.r[1][2] * pz) + c.t[1];
  const double z = ((c.r[2][0] * px + c.r[2][1] * py) + c.r[2][2] * pz) + c.t[2];
  const double xn = x / z, yn = y / z;
  const double r2 = xn * xn + yn * yn;
  const double radial = 1 + r2 * (c.k1 + r2 * (c.k2 + r2 * c.k3));
  const double xd = xn * radial + 2 * c.p1 * xn * yn + c.p2 * (r2 + 2 * xn * xn);
  const double yd = yn * radial + c.p1 * (r2 + 2 * yn * yn) + 2 * c.p2 * xn * yn;
  *u = c.fx * xd + c.cx;
  *v = c.fy * yd + c.cy;
  return z > 0;
}

TWIN_SIMD_CLONES void ProjectKernel(const ProjectCamera& left, const ProjectCamera& right,
                                    double right_width, double right_height,
                                    const int* __restrict object, const double* __restrict px,
                                    const double* __restrict py, const double* __restrict pz,
                                    size_t n, double* __restrict disparity,
                                    double* __restrict vparallax, uint8_t* __restrict ok) {
  for (size_t i = 0; i < n; ++i) {
    double lu, lv, ru, rv;
    const bool l = ProjectLane(left, px[i], py[i], pz[i], &lu, &lv);
    const bool r = ProjectLane(right, px[i], py[i], pz[i], &ru, &rv);
    // Project's test, NaN included: a NaN coordinate fails none of the comparisons.
    const bool inside =
        !(ru < -0.5) & !(ru >= right_width - 0.5) & !(rv < -0.5) & !(rv >= right_height - 0.5);
    ok[i] = (object[i] >= 0) & l & r & inside;
    disparity[i] = lu - ru;
    vparallax[i] = rv - lv;
  }
}

}  // namespace

void StereoProjector::ProjectRow(const HitRow& hits, std::vector<double>* disparity,
                                 std::vector<double>* vparallax, std::vector<uint8_t>* ok) const {
  const size_t n = hits.size();
  disparity->resize(n);
  vparallax->resize(n);
  ok->resize(n);
  const ProjectCamera left(left_, left_from_rig_), right(right_, right_from_rig_);
  ProjectKernel(left, right, right_.width_px, right_.height_px, hits.object.data(),
                hits.p[0].data(), hits.p[1].data(), hits.p[2].data(), n, disparity->data(),
                vparallax->data(), ok->data());
}

namespace {

// DigitiseRow's noise draws: one mix per pixel, three 16-bit table indices from it.
TWIN_SIMD_CLONES void NoiseHashes(uint64_t base, size_t row, size_t n, uint64_t* __restrict h) {
  for (size_t x = 0; x < n; ++x) h[x] = Mix64(base ^ (row + x));
}

// DigitiseRow's sensor arithmetic for one channel across the row (radiance and bgr interleaved
// by pixel: stride 3).
[[gnu::always_inline]] inline uint8_t Digitise(float value, bool noise, float full_well,
                                               float read2, float g) {
  float dn = value * 255.0f;
  if (noise) {
    const float e = std::max(0.0f, value * full_well);
    dn = (e + std::sqrt(e + read2) * g) * (255.0f / full_well);
  }
  return static_cast<uint8_t>(std::clamp(dn, 0.0f, 255.0f) + 0.5f);
}

template <bool kNoise>
[[gnu::always_inline]] inline void DigitiseLoop(const float* __restrict radiance,
                                                const float (&gain)[3], float full_well,
                                                float read2, const float* __restrict g, size_t n,
                                                uint8_t* __restrict bgr) {
  for (size_t x = 0; x < n; ++x) {
    float g0 = 0, g1 = 0, g2 = 0;
    if constexpr (kNoise) {  // g is not read without noise (it may be empty then)
      g0 = g[3 * x], g1 = g[3 * x + 1], g2 = g[3 * x + 2];
    }
    bgr[3 * x + 2] = Digitise(radiance[3 * x] * gain[0], kNoise, full_well, read2, g0);
    bgr[3 * x + 1] = Digitise(radiance[3 * x + 1] * gain[1], kNoise, full_well, read2, g1);
    bgr[3 * x] = Digitise(radiance[3 * x + 2] * gain[2], kNoise, full_well, read2, g2);
  }
}

TWIN_SIMD_CLONES void DigitiseKernel(const float* __restrict radiance, float gain_r, float gain_g,
                                     float gain_b, bool noise, float full_well, float read2,
                                     const float* __restrict g, size_t n, uint8_t* __restrict bgr) {
  const float gain[3] = {gain_r, gain_g, gain_b};
  if (noise) {
    DigitiseLoop<true>(radiance, gain, full_well, read2, g, n, bgr);
  } else {
    DigitiseLoop<false>(radiance, gain, full_well, read2, g, n, bgr);
  }
}

}  // namespace

void DigitiseRow(const Scene& scene, const StereoRig& rig, int frame, int camera, int y,
                 const std::vector<Eigen::Vector3f>& radiance, cv::Vec3b* bgr) {
  const NoiseOptions& n = rig.options().noise;
  const NormalTable& normals = NormalTable::Get();
  const size_t w = radiance.size();
  const size_t row = static_cast<size_t>(y) * w;
  // Keyed by (seed, frame, camera) here and by the pixel below: one mix per pixel.
  const uint64_t noise_base = HashKey(scene.seed, static_cast<uint64_t>(frame), Stream::kShotNoise,
                                      static_cast<uint64_t>(camera), 0);
  const Eigen::Vector3f gain =
      scene.render.white_balance * static_cast<float>(scene.render.exposure);
  const auto full_well = static_cast<float>(n.full_well_e);
  const auto read2 = static_cast<float>(n.read_noise_e * n.read_noise_e);
  // Shot (Poisson, Gaussian limit) and read noise are independent, so one Gaussian of the
  // summed variance has the same distribution.
  thread_local std::vector<uint64_t> hashes;
  thread_local std::vector<float> g;  // three standard normals a pixel; unread without noise
  if (n.enabled) {
    g.resize(3 * w);
    hashes.resize(w);
    NoiseHashes(noise_base, row, w, hashes.data());
    for (size_t x = 0; x < w; ++x) normals.Three(hashes[x], &g[3 * x]);
  }
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float) && sizeof(cv::Vec3b) == 3);
  DigitiseKernel(radiance[0].data(), gain.x(), gain.y(), gain.z(), n.enabled, full_well, read2,
                 g.data(), w, bgr[0].val);
}

}  // namespace twin::sim
