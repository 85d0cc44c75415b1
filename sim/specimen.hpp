// Skull specimens: what a scene renders and what the pre-operative model is made of, for the
// procedural skull, any skull mesh with landmarks, and micro-CT volumes. Frame: skull (origin at
// bregma on the outer surface, +x to the animal's right, +y rostral, +z dorsal), millimetres.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>

#include "sim/dorsal_map.hpp"
#include "sim/mesh.hpp"
#include "sim/skull.hpp"

namespace twin::sim {

struct SkullSpecimen {
  std::string source;  // for messages: "procedural seed 3", a file name
  int seed = -1;       // the procedural skull's seed; -1 for a mesh
  TriangleMesh mesh;   // textured; a scene object takes it (and leaves this empty)
  // bregma (the origin), lambda (on the outer surface), and the file's other landmarks by id.
  std::map<std::string, Eigen::Vector3d> landmarks;
  std::shared_ptr<const SkullSurface> surface;  // the dorsal vault
  // Bone thickness (mm, NaN: unknown) over [thickness_min_mm, thickness_max_mm] in (x, y), row 0
  // at the rostral end.
  cv::Mat thickness_mm;
  Eigen::Vector2d thickness_min_mm = Eigen::Vector2d::Zero(),
                  thickness_max_mm = Eigen::Vector2d::Zero();
  MeshTopology topology;  // of the mesh
  // A mesh's vault map: its cells, and those of them bridged over gaps of the isosurface.
  size_t vault_cells = 0, gap_cells = 0;
  // Distances (mm) of the input landmarks to the mesh, before they were put on the surface.
  std::map<std::string, double> landmark_offsets_mm;
};

struct SpecimenOptions {
  int grid = 160;                       // procedural: vertices across each surface
  int texture_rows = 1024;              // over the skull's length
  DorsalMapOptions dorsal;              // a mesh's vault
  double max_landmark_offset_mm = 1.0;  // bregma and lambda this far from the mesh at most
  SkullAppearance appearance;           // the bone's look (the shape is the specimen's)
  // Throws InputError naming the field.
  void Check() const;
};

SkullSpecimen ProceduralSpecimen(uint64_t seed, const SpecimenOptions& o = {});

// skull_from_source from bregma, lambda and a dorsal direction given in a source frame: origin at
// bregma, +y from lambda to bregma, +z the dorsal direction made perpendicular to it. Throws
// InputError when they do not define a frame.
Eigen::Isometry3d SkullFrameFromLandmarks(const Eigen::Vector3d& bregma,
                                          const Eigen::Vector3d& lambda,
                                          const Eigen::Vector3d& dorsal);

// The dorsal direction of a skull mesh from its mirror symmetry: the midsagittal plane through
// bregma and lambda is the one whose mirror image of the mesh lies nearest the mesh; dorsal is in
// it, perpendicular to lambda-bregma, on the side away from the mesh's centroid.
Eigen::Vector3d DorsalDirection(const TriangleMesh& mesh, const Eigen::Vector3d& bregma,
                                const Eigen::Vector3d& lambda);

// A skull mesh in its own frame (already in mm) with bregma and lambda (and more landmarks by id)
// in that frame; `dorsal` when known, else DorsalDirection.
struct LandmarkedMesh {
  std::string source;
  TriangleMesh mesh;
  Eigen::Vector3d bregma = Eigen::Vector3d::Zero(), lambda = Eigen::Vector3d::Zero();
  std::optional<Eigen::Vector3d> dorsal;
  std::map<std::string, Eigen::Vector3d> others;
  bool in_skull_frame = false;  // already placed (a folder written by `mscs-twin skull`)
};

// A skull mesh file (assimp) scaled to mm and validated (ValidateMesh), its landmarks unset.
LandmarkedMesh LoadSkullMesh(const std::filesystem::path& file, double scale_to_mm);

// Puts the mesh in the skull frame (bregma moved along z onto the dorsal surface), measures its
// vault and bone thickness, and textures it: the suture layout fitted to bregma and lambda on the
// vault, bone everywhere else. Throws InputError naming the source for degenerate input.
SkullSpecimen MeshSpecimen(LandmarkedMesh in, const SpecimenOptions& o = {});

// A specimen from a micro-CT volume (sim/ct_volume.hpp) and its landmark file; bregma and lambda
// are landmark ids of that file.
struct CtSpecimenInput {
  std::filesystem::path volume, landmarks;
  std::string bregma_id, lambda_id;
  double threshold = std::numeric_limits<double>::quiet_NaN();  // NaN: Otsu
  int triangles = 400000;
};
SkullSpecimen CtSpecimen(const CtSpecimenInput& in, const SpecimenOptions& o = {});

// A folder written by `mscs-twin skull`: skull.ply and landmarks.json, in the skull frame.
SkullSpecimen FolderSpecimen(const std::filesystem::path& dir, const SpecimenOptions& o = {});

}  // namespace twin::sim
