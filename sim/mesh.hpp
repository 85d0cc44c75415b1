// Triangle meshes and their materials. Frame: the object's own frame, millimetres.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace twin::sim {

// How the albedo is made. Procedural textures are functions of the object-frame point (x, y) in
// mm, so they need no UVs and have exact edges; kImage samples `image` bilinearly at the UVs.
// kSkin: kSpeckle's skin tones with hair near one edge; kMuscle: albedo with fibres and fascia.
enum class TextureKind { kConstant, kChecker, kSpeckle, kImage, kSkin, kMuscle };

struct Material {
  TextureKind texture = TextureKind::kConstant;
  Eigen::Vector3f albedo{0.8f, 0.8f, 0.8f};  // linear RGB in [0,1]; the colour for kConstant
  Eigen::Vector3f albedo_dark{0.05f, 0.05f, 0.05f};  // kChecker's dark squares, kSpeckle's dark end
  double checker_square_mm = 1.0;
  Eigen::Vector2d checker_origin_mm{0, 0};  // a corner of the square grid
  Eigen::Vector2d checker_extent_mm{0, 0};  // half-size of the checkered area; outside: albedo
  double speckle_size_mm = 0.25;            // finest feature of the speckle
  // kSkin: hair within hair_band_mm of the edge at x = hair_edge_x_mm (object frame) on the side
  // hair_side (+1: +x, -1: -x, 0: no hair), lying along hair_angle_deg from +x. kMuscle: fibres
  // along fiber_angle_deg from +x.
  int hair_side = 0;
  double hair_band_mm = 1.5, hair_edge_x_mm = 0, hair_angle_deg = 0;
  double fiber_angle_deg = 90;
  // The speckle baked onto a grid over the mesh's (x, y) extent (BakeSpeckle), sampled
  // bilinearly; empty: evaluated procedurally.
  cv::Mat speckle_grid;  // CV_32F
  Eigen::Vector2d speckle_grid_origin_mm{0, 0};
  double speckle_grid_texel_mm = 0;
  uint64_t texture_seed = 0;
  cv::Mat image;          // CV_8UC3 BGR for kImage; v = 0 is the image's bottom row (assimp/OpenGL)
  double specular = 0.0;  // Blinn-Phong weight
  double shininess = 40.0;
  // Labels: a label image (CV_8U, nearest sampling at the UVs) wins over per-face labels,
  // which win over the constant.
  uint8_t label = 0;
  cv::Mat label_image;
  bool skull_standin_labels = false;
  // Planar mapping: image and label_image are sampled at (x, y) over this rectangle of the
  // object frame instead of at the mesh's UVs (textures made from landmarks).
  bool planar = false;
  Eigen::Vector2d planar_min_mm{0, 0}, planar_max_mm{1, 1};
  // With planar mapping, the surface the images belong to (a real skull's dorsal surface): its
  // height over a grid (CV_32F, NaN where there is none); points more than the tolerance below
  // it (the inner tables, the base, the side walls) get `albedo` with a bone grain and label 0.
  cv::Mat planar_surface_mm;
  Eigen::Vector2d planar_surface_origin_mm{0, 0};
  double planar_surface_spacing_mm = 0.05;
  double planar_surface_tolerance_mm = 0.1;
};

struct TriangleMesh {
  std::vector<Eigen::Vector3f> vertices_mm;
  std::vector<Eigen::Vector3i> faces;    // counter-clockwise seen from outside
  std::vector<Eigen::Vector3f> normals;  // per vertex, or empty (flat shading)
  std::vector<Eigen::Vector2f> uvs;      // per vertex, or empty; v = 0 at the image's bottom
  std::vector<uint8_t> face_labels;      // per face, or empty
  // Per face, an index into material_names (the file's materials: OBJ usemtl, glTF materials);
  // empty for procedural meshes. Scenes map material names to class labels with it.
  std::vector<uint16_t> face_materials;
  std::vector<std::string> material_names;
  Material material;
};

// Bakes a kSpeckle material's noise onto a grid of speckle_size/4 texels over the mesh's (x, y)
// bounding box, when that takes at most 2^24 texels; larger areas stay procedural.
void BakeSpeckle(TriangleMesh* mesh);

// Throws InputError naming `name` for an empty mesh, NaN/Inf vertices, out-of-range indices, or
// only degenerate faces. Degenerate faces among good ones are dropped; returns how many.
size_t ValidateMesh(TriangleMesh* mesh, const std::string& name);

// Topology of a mesh as loaded: edges used by one face (holes) or more than two.
struct MeshTopology {
  size_t boundary_edges = 0, nonmanifold_edges = 0;
};
MeshTopology InspectTopology(const TriangleMesh& mesh);

// Writes the mesh with assimp: format_id is assimp's ("ply", "plyb", "stl", "obj", "gltf2",
// "glb2"); `texture_file`, when given, is referenced as the diffuse texture (glTF, OBJ). Writes
// directly to `path` (callers wanting atomicity write into a temporary folder first).
void ExportMesh(const TriangleMesh& mesh, const std::filesystem::path& path,
                const std::string& format_id, const std::string& texture_file = "");

// Millimetres per unit for "um", "mm", "cm", "m"; 0 for anything else.
double UnitScaleToMm(const std::string& units);

// Loads PLY/STL/OBJ/glTF with assimp, merged into one mesh, scaled by `scale_to_mm`.
TriangleMesh LoadMesh(const std::filesystem::path& path, double scale_to_mm);

}  // namespace twin::sim
