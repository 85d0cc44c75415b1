// Procedural objects (plate, checkerboard, skull stand-in dome) and texture evaluation.
// Frame: the object's own frame, millimetres; each object's +z is its outward normal (towards
// the camera when it faces the rig).
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "sim/mesh.hpp"

namespace twin::sim {

// A w x h rectangle centred on the origin in the z = 0 plane, normal +z, UVs in [0,1].
TriangleMesh MakeRectangle(double width_mm, double height_mm);

// A checkerboard of cols x rows squares (so (cols-1) x (rows-1) inner corners) centred on the
// origin with a white margin. Inner corner (i, j) is at ((i + 1 - cols/2) s, (j + 1 - rows/2) s,
// 0).
TriangleMesh MakeCheckerboard(int cols, int rows, double square_mm, double margin_mm);

// Inner corner positions in the board frame, row-major (j outer, i inner).
std::vector<Eigen::Vector3d> CheckerboardCorners(int cols, int rows, double square_mm);

// Elliptic paraboloid cap z = h (1 - (x/a)^2 - (y/b)^2) over the ellipse, as a polar grid, with
// analytic normals: a stand-in for the dorsal skull. Labels follow the skull classes of
// DESIGN.md laid out around bregma at the origin (midline sutures, coronal and lambdoid lines).
TriangleMesh MakeDome(double semi_x_mm, double semi_y_mm, double height_mm, int rings);

// Albedo (linear RGB) at an object-frame point with interpolated UV.
Eigen::Vector3f EvalAlbedo(const Material& m, const Eigen::Vector3d& p_in_object,
                           const Eigen::Vector2f& uv);

// Class label; `face_label` is the mesh's per-face label or -1 when it has none.
uint8_t EvalLabel(const Material& m, const Eigen::Vector3d& p_in_object, const Eigen::Vector2f& uv,
                  int face_label);

// Band-limited value noise in [0, 1], a function of (x, y) in mm and a seed.
float SpeckleNoise(double x_mm, double y_mm, double size_mm, uint64_t seed);

}  // namespace twin::sim
