// Bone surfaces from micro-CT volumes (NIfTI-1, NRRD): the isosurface of the bone, in the volume's
// world frame converted to LPS (x to the patient's left, y posterior, z superior), millimetres.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <filesystem>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "sim/mesh.hpp"

namespace twin::sim {

struct CtSurfaceOptions {
  double threshold = std::numeric_limits<double>::quiet_NaN();  // in voxel units; NaN: Otsu
  // Quadric decimation target (none when the isosurface has fewer). Decimation does not keep the
  // surface manifold: see CtSurface::topology.
  int triangles = 400000;
  int smoothing_iterations = 15;    // vtkWindowedSincPolyDataFilter; 0: no smoothing
  double smoothing_passband = 0.1;  // in (0, 2); lower smooths more
  void Check() const;               // throws InputError naming the field
};

struct CtSurface {
  // LPS, mm; per-vertex normals pointing out of the bone; faces counter-clockwise seen from
  // outside. The volume is padded with background so the surface closes where bone touches its
  // edges.
  TriangleMesh mesh;
  double threshold = 0;  // the one used, in voxel units (after the header's rescale slope)
  bool otsu = false;
  Eigen::Vector3i dims{0, 0, 0};        // voxels, in file order
  Eigen::Vector3d spacing_mm{0, 0, 0};  // voxel edge lengths along the file's axes
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();  // file voxel index -> LPS mm
  size_t isosurface_triangles = 0;                               // before decimation
  size_t components = 0;  // connected components of the isosurface (the largest kept)
  MeshTopology topology;  // of the returned mesh
  std::vector<std::pair<std::string, double>> stage_seconds;  // wall time of each stage, in order
};

// Reads NIfTI-1 (.nii, .nii.gz) or NRRD (.nrrd, .nhdr) and honours the header's voxel-to-world
// transform (NIfTI: sform when sform_code > 0, else qform, else pixdim; NRRD: space directions and
// origin, `space` LPS or RAS). Voxels above the threshold are bone. Throws InputError naming the
// file for a missing file, one that is not a 3-D scalar volume, non-finite voxels, or a threshold
// that leaves no voxel on one of its sides.
CtSurface ExtractCtSurface(const std::filesystem::path& volume, const CtSurfaceOptions& o);

// Otsu's threshold of a set of values: the split of a 256-bin histogram over [min, max] that
// maximises the between-class variance, returned as a value (bone: > threshold). Where several
// splits tie (empty bins between the modes) the middle of the tie. Non-finite values are ignored;
// returns NaN when there are none, min when all are equal.
double OtsuThreshold(const std::vector<float>& values);

}  // namespace twin::sim
