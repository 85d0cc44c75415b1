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

// An axis-aligned box centred on the origin (a head-holder bar, a clamp).
TriangleMesh MakeBox(const Eigen::Vector3d& size_mm);

// A skin flap: a w x h sheet of `thickness_mm` arched about the y axis with `bend_radius_mm`
// (0: flat; the edges drop as over a dome), its lower face through the origin at x = 0; wet,
// tissue-coloured speckle.
TriangleMesh MakeFlap(double width_mm, double height_mm, double thickness_mm,
                      double bend_radius_mm);

// A drill bit: tip at the origin, a cone of `tip_length_mm` widening to a shaft of `radius_mm`
// along +z up to `length_mm`; steel-coloured and shiny.
TriangleMesh MakeDrill(double radius_mm, double length_mm, double tip_length_mm);

// Albedo (linear RGB) at an object-frame point with interpolated UV.
Eigen::Vector3f EvalAlbedo(const Material& m, const Eigen::Vector3d& p_in_object,
                           const Eigen::Vector2f& uv);

// EvalAlbedo at n points (object frame, mm) with their UVs, as arrays: the same bits, speckle on
// a baked grid (and the stand-in's sutures) vectorised across the points.
void EvalAlbedoRow(const Material& m, const double* x, const double* y, const double* z,
                   const float* u, const float* v, size_t n, float* r, float* g, float* b);

// EvalLabel at n points of one mesh's material (object frame, mm), their UVs and faces (indices
// into `face_labels`, the mesh's per-face labels or empty): the same labels, the stand-in's
// computed across the points.
void EvalLabelRow(const Material& m, const std::vector<uint8_t>& face_labels, const int* face,
                  const double* x, const double* y, const double* z, const float* u, const float* v,
                  size_t n, uint8_t* out);

// Class label; `face_label` is the mesh's per-face label or -1 when it has none.
uint8_t EvalLabel(const Material& m, const Eigen::Vector3d& p_in_object, const Eigen::Vector2f& uv,
                  int face_label);

// Band-limited value noise in [0, 1], a function of (x, y) in mm and a seed.
float SpeckleNoise(double x_mm, double y_mm, double size_mm, uint64_t seed);

}  // namespace twin::sim
