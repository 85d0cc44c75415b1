#include "sim/scene.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <set>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "sim/head.hpp"
#include "sim/objects.hpp"
#include "sim/params.hpp"
#include "sim/random.hpp"
#include "sim/skull.hpp"
#include "sim/specimen.hpp"

namespace twin::sim {
namespace {

Eigen::Vector3f ReadColor(const Params& p, const std::string& key, const Eigen::Vector3f& def) {
  const Eigen::Vector3d c = p.GetVec3(key, def.cast<double>());
  for (int i = 0; i < 3; ++i) p.CheckRange(key, c[i], 0.0, 1.0);
  return c.cast<float>();
}

Distortion ReadDistortion(const Params& p, const Distortion& def) {
  Distortion d;
  d.k1 = p.GetDouble("k1", def.k1);
  d.k2 = p.GetDouble("k2", def.k2);
  d.k3 = p.GetDouble("k3", def.k3);
  d.p1 = p.GetDouble("p1", def.p1);
  d.p2 = p.GetDouble("p2", def.p2);
  return d;
}

RigOptions ReadRig(const Params& p) {
  RigOptions r;
  r.baseline_mm = p.GetOptionalDouble("baseline_mm");
  r.convergence_distance_mm = p.GetOptionalDouble("convergence_distance_mm");
  r.convergence_half_angle_deg =
      p.GetDouble("convergence_half_angle_deg", r.convergence_half_angle_deg);
  const Params lens = p.Child("lens");
  r.lens.focal_length_mm = lens.GetDouble("focal_length_mm", r.lens.focal_length_mm);
  r.lens.magnification = lens.GetDouble("magnification", r.lens.magnification);
  r.lens.f_number = lens.GetDouble("f_number", r.lens.f_number);
  const Params sensor = p.Child("sensor");
  r.sensor.width_px = sensor.GetInt("width_px", r.sensor.width_px);
  r.sensor.height_px = sensor.GetInt("height_px", r.sensor.height_px);
  r.sensor.pixel_pitch_um = sensor.GetDouble("pixel_pitch_um", r.sensor.pixel_pitch_um);
  r.sensor.binning = sensor.GetInt("binning", r.sensor.binning);
  if (sensor.Has("principal_point_px")) {
    const std::vector<double> pp = sensor.GetDoubles("principal_point_px", {}, 2);
    r.sensor.principal_point_px = Eigen::Vector2d(pp[0], pp[1]);
  }
  r.distortion_left = ReadDistortion(p.Child("distortion"), Distortion{});
  r.distortion_right = p.Has("distortion_right")
                           ? ReadDistortion(p.Child("distortion_right"), r.distortion_left)
                           : r.distortion_left;
  const Params defocus = p.Child("defocus");
  r.defocus.enabled = defocus.GetBool("enabled", r.defocus.enabled);
  r.defocus.focus_distance_mm = defocus.GetOptionalDouble("focus_distance_mm");
  const Params noise = p.Child("noise");
  r.noise.enabled = noise.GetBool("enabled", r.noise.enabled);
  r.noise.full_well_e = noise.GetDouble("full_well_e", r.noise.full_well_e);
  r.noise.read_noise_e = noise.GetDouble("read_noise_e", r.noise.read_noise_e);
  return r;  // checked in ParseScene after the unknown-key check: a misspelt key explains more
}

// A list of [x, y, z] points.
std::vector<std::vector<double>> ReadPoints(const Params& p, const std::string& key) {
  std::vector<std::vector<double>> out;
  for (const std::vector<double>& pt : p.GetPointList(key)) out.push_back(pt);
  return out;
}

Eigen::Isometry3d ReadPose(const Params& p) {
  const Eigen::Vector3d t = p.GetVec3("translation_mm", Eigen::Vector3d::Zero());
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = geom::RotationXyzDeg(p.GetVec3("rotation_deg", Eigen::Vector3d::Zero()));
  pose.translation() = t;
  return pose;
}

cv::Mat ReadImageFile(const Params& p, const std::string& key, const std::filesystem::path& base,
                      int flags) {
  std::filesystem::path path = p.RequireString(key);
  if (path.is_relative()) path = base / path;
  if (!io::Exists(path))
    p.Fail(key, fmt::format("names '{}', which does not exist", path.string()));
  try {
    return io::ReadImage(path, flags);
  } catch (const InputError& e) {
    p.Fail(key, fmt::format("names an image that cannot be used: {}", e.what()));
  }
  return {};
}

void ReadMaterial(const Params& p, const std::filesystem::path& base, Material* m) {
  const std::string tex = p.GetString("texture", "");
  if (tex == "constant") {
    m->texture = TextureKind::kConstant;
  } else if (tex == "checker") {
    m->texture = TextureKind::kChecker;
  } else if (tex == "speckle") {
    m->texture = TextureKind::kSpeckle;
  } else if (tex == "image") {
    m->texture = TextureKind::kImage;
  } else if (tex == "skin") {
    m->texture = TextureKind::kSkin;
  } else if (tex == "muscle") {
    m->texture = TextureKind::kMuscle;
  } else if (tex == "skull") {
    // Made by ReadObject from the mesh's landmarks.
  } else if (!tex.empty()) {
    p.Fail(
        "texture",
        "must be one of constant, checker, speckle, image, skin, muscle, skull; got '" + tex + "'");
  }
  m->albedo = ReadColor(p, "albedo", m->albedo);
  m->albedo_dark = ReadColor(p, "albedo_dark", m->albedo_dark);
  m->speckle_size_mm = p.GetDouble("speckle_size_mm", m->speckle_size_mm);
  p.CheckRange("speckle_size_mm", m->speckle_size_mm, 1e-4, 1e4);
  m->hair_side = p.GetInt("hair_side", m->hair_side);
  p.CheckRange("hair_side", m->hair_side, -1, 1);
  m->hair_band_mm = p.GetDouble("hair_band_mm", m->hair_band_mm);
  p.CheckRange("hair_band_mm", m->hair_band_mm, 1e-3, 1e3);
  m->hair_angle_deg = p.GetDouble("hair_angle_deg", m->hair_angle_deg);
  p.CheckRange("hair_angle_deg", m->hair_angle_deg, -360, 360);
  m->fiber_angle_deg = p.GetDouble("fiber_angle_deg", m->fiber_angle_deg);
  p.CheckRange("fiber_angle_deg", m->fiber_angle_deg, -360, 360);
  m->specular = p.GetDouble("specular", m->specular);
  p.CheckRange("specular", m->specular, 0, 10);
  m->shininess = p.GetDouble("shininess", m->shininess);
  p.CheckRange("shininess", m->shininess, 1, 1e5);
  const int label = p.GetInt("label", m->label);
  p.CheckRange("label", label, 0, 255);
  m->label = static_cast<uint8_t>(label);
  // A generated texture (the skull's) needs no file; an explicit `texture: image` does.
  if (tex == "image") m->image = ReadImageFile(p, "image", base, cv::IMREAD_COLOR);
  if (p.Has("label_image")) {
    m->label_image = ReadImageFile(p, "label_image", base, cv::IMREAD_GRAYSCALE);
  }
}

// Per-face labels from the mesh file's materials: {material name: label}; other faces get the
// material's constant label.
void ReadLabelsByMaterial(const Params& p, TriangleMesh* mesh) {
  const auto entries = p.GetIntMap("labels_by_material");
  if (entries.empty()) return;
  std::vector<int> by_index(mesh->material_names.size(), -1);
  for (const auto& [name, label] : entries) {
    p.CheckRange("labels_by_material." + name, label, 0, 255);
    const auto it = std::find(mesh->material_names.begin(), mesh->material_names.end(), name);
    if (it == mesh->material_names.end()) {
      p.Fail("labels_by_material." + name, fmt::format("names no material of the mesh (it has: {})",
                                                       fmt::join(mesh->material_names, ", ")));
    }
    by_index[it - mesh->material_names.begin()] = label;
  }
  mesh->face_labels.resize(mesh->faces.size());
  for (size_t f = 0; f < mesh->faces.size(); ++f) {
    const int l = by_index[mesh->face_materials[f]];
    mesh->face_labels[f] = static_cast<uint8_t>(l >= 0 ? l : mesh->material.label);
  }
}

double UnitsToMm(const Params& p) {
  const std::string u = p.GetString("units", "mm");
  if (const double s = UnitScaleToMm(u); s > 0) return s;
  p.Fail("units", "must be one of um, mm, cm, m; got '" + u + "'");
}

// Puts an external mesh into the skull frame from landmarks given in the mesh's own frame (and
// units): origin at bregma, +y from lambda to bregma, +z towards `dorsal` made orthogonal.
void PlaceInSkullFrame(const Params& p, double scale, SceneObject* o) {
  const Params lm = p.Child("landmarks");
  if (!lm.Has("bregma") || !lm.Has("lambda"))
    p.Fail("landmarks", "needs both bregma and lambda ([x, y, z])");
  const Eigen::Vector3d bregma = lm.GetVec3("bregma", {}) * scale,
                        lambda = lm.GetVec3("lambda", {}) * scale;
  const Eigen::Vector3d dorsal = p.GetVec3("dorsal", Eigen::Vector3d::UnitZ());
  if ((bregma - lambda).norm() < 1e-6) p.Fail("landmarks", "bregma and lambda coincide");
  Eigen::Isometry3d skull_from_mesh;
  try {
    skull_from_mesh = SkullFrameFromLandmarks(bregma, lambda, dorsal);
  } catch (const InputError&) {
    p.Fail("dorsal", "is parallel to the bregma-lambda line");
  }
  for (Eigen::Vector3f& v : o->mesh.vertices_mm)
    v = (skull_from_mesh * v.cast<double>()).cast<float>();
  for (Eigen::Vector3f& n : o->mesh.normals)
    n = (skull_from_mesh.linear() * n.cast<double>()).cast<float>();
  o->landmarks["bregma"] = Eigen::Vector3d::Zero();
  o->landmarks["lambda"] = skull_from_mesh * lambda;
}

void ReadCheckerboard(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kCheckerboard;
  const std::vector<double> sq = p.GetDoubles("squares", {10, 7}, 2);
  o->board_cols = static_cast<int>(sq[0]);
  o->board_rows = static_cast<int>(sq[1]);
  if (o->board_cols != sq[0] || o->board_rows != sq[1] || o->board_cols < 2 || o->board_rows < 2) {
    p.Fail("squares", "must be two integers >= 2 (squares, not inner corners)");
  }
  o->board_square_mm = p.GetDouble("square_mm", 0.5);
  p.CheckRange("square_mm", o->board_square_mm, 1e-3, 1e4);
  const double margin = p.GetDouble("margin_mm", o->board_square_mm);
  p.CheckRange("margin_mm", margin, 0, 1e4);
  o->mesh = MakeCheckerboard(o->board_cols, o->board_rows, o->board_square_mm, margin);
}

void ReadPlate(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kPlate;
  const std::vector<double> size = p.GetDoubles("size_mm", {80, 50}, 2);
  p.CheckRange("size_mm", size[0], 1e-3, 1e5);
  p.CheckRange("size_mm", size[1], 1e-3, 1e5);
  o->mesh = MakeRectangle(size[0], size[1]);
  o->mesh.material.texture = TextureKind::kSpeckle;
  o->stage_heights_mm = p.GetDoubles("stage_heights_mm", {}, 0);
}

void ReadDome(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kDome;
  const std::vector<double> axes = p.GetDoubles("semi_axes_mm", {5.5, 11.5}, 2);
  p.CheckRange("semi_axes_mm", axes[0], 1e-3, 1e4);
  p.CheckRange("semi_axes_mm", axes[1], 1e-3, 1e4);
  const double h = p.GetDouble("height_mm", 1.3);
  p.CheckRange("height_mm", h, 0, 1e4);
  const int rings = p.GetInt("rings", 96);
  p.CheckRange("rings", rings, 2, 4096);
  o->mesh = MakeDome(axes[0], axes[1], h, rings);
  o->mesh.material.texture = TextureKind::kSpeckle;
  o->mesh.material.albedo = {0.93f, 0.86f, 0.74f};
  o->mesh.material.albedo_dark = {0.55f, 0.45f, 0.36f};
  o->mesh.material.specular = 0.3;
}

// A skull's grid, texture size and bone look (its `appearance`).
SpecimenOptions ReadSpecimenOptions(const Params& p) {
  SpecimenOptions so;
  so.grid = p.GetInt("grid", 160);
  p.CheckRange("grid", so.grid, 8, 2048);
  so.texture_rows = p.GetInt("texture_rows", 1024);
  p.CheckRange("texture_rows", so.texture_rows, 16, 8192);
  // The bone's look, for datasets: unset keys keep the specimen's own.
  const Params look = p.Child("appearance");
  auto look_double = [&](const char* key, double lo, double hi) -> std::optional<double> {
    if (!look.Has(key)) return std::nullopt;
    const double v = look.GetDouble(key, 0);
    look.CheckRange(key, v, lo, hi);
    return v;
  };
  auto look_int = [&](const char* key, int lo, int hi) -> std::optional<int> {
    if (!look.Has(key)) return std::nullopt;
    const int v = look.GetInt(key, 0);
    look.CheckRange(key, v, lo, hi);
    return v;
  };
  SkullAppearance& a = so.appearance;
  a.pinkness = look_double("pinkness", 0, 1);
  a.mottle = look_double("mottle", 0, 1);
  a.suture_contrast = look_double("suture_contrast", 0, 1);
  a.suture_half_width_mm = look_double("suture_half_width_mm", 0.01, 1);
  a.vessels = look_int("vessels", 0, 100);
  a.blood_spots = look_int("blood_spots", 0, 100);
  a.translucency = look_double("translucency", 0, 1);
  a.parietal_pallor = look_double("parietal_pallor", 0, 1);
  a.brain_vessels = look_int("brain_vessels", 0, 100);
  a.suture_blood = look_double("suture_blood", 0, 1);
  a.dry_patches = look_double("dry_patches", 0, 1);
  a.blood_pools = look_int("blood_pools", 0, 100);
  if (const std::optional<int> t = look_int("texture_seed", 0, 2147483647))
    a.texture_seed = static_cast<uint64_t>(*t);
  return so;
}

// One source: a procedural individual (seed), a micro-CT volume, a skull mesh, or a folder
// written by `mscs-twin skull`.
SkullSpecimen ReadSpecimen(const Params& p, const std::filesystem::path& base,
                           const SpecimenOptions& so) {
  const int sources = p.Has("seed") + p.Has("ct") + p.Has("mesh") + p.Has("folder");
  if (sources > 1) p.Fail("seed", "give one of seed, ct, mesh, folder");
  auto resolve = [&](const Params& q, const std::string& key) {
    std::filesystem::path f = q.RequireString(key);
    return f.is_relative() ? base / f : f;
  };
  SkullSpecimen spec;
  try {
    if (p.Has("ct")) {
      const Params ct = p.Child("ct");
      CtSpecimenInput in;
      in.volume = resolve(ct, "volume");
      in.landmarks = resolve(ct, "landmarks");
      in.bregma_id = ct.RequireString("bregma");
      in.lambda_id = ct.RequireString("lambda");
      in.threshold = ct.GetDouble("threshold", in.threshold);
      in.triangles = ct.GetInt("triangles", in.triangles);
      ct.CheckRange("triangles", in.triangles, 1000, 20000000);
      spec = CtSpecimen(in, so);
    } else if (p.Has("mesh")) {
      const Params m = p.Child("mesh");
      const double scale = UnitsToMm(m);
      LandmarkedMesh in = LoadSkullMesh(resolve(m, "path"), scale);
      in.bregma = m.GetVec3("bregma", {}) * scale;
      in.lambda = m.GetVec3("lambda", {}) * scale;
      if (!m.Has("bregma") || !m.Has("lambda")) m.Fail("bregma", "needs bregma and lambda");
      if (m.Has("dorsal")) in.dorsal = m.GetVec3("dorsal", {});
      spec = MeshSpecimen(std::move(in), so);
    } else if (p.Has("folder")) {
      spec = FolderSpecimen(resolve(p, "folder"), so);
    } else {
      const int seed = p.GetInt("seed", 0);
      p.CheckRange("seed", seed, 0, 2147483647);
      spec = ProceduralSpecimen(static_cast<uint64_t>(seed), so);
    }
  } catch (const InputError& e) {
    p.Fail("type", std::string("skull: ") + e.what());
  }
  return spec;
}

void ReadSkull(const Params& p, const std::filesystem::path& base, SceneObject* o) {
  o->kind = ObjectKind::kSkull;
  const SpecimenOptions so = ReadSpecimenOptions(p);
  SkullSpecimen spec = ReadSpecimen(p, base, so);
  o->mesh = std::move(spec.mesh);
  spec.mesh = TriangleMesh();
  o->landmarks = spec.landmarks;
  o->specimen = std::make_shared<const SkullSpecimen>(std::move(spec));
}

void ReadBox(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kBox;
  const Eigen::Vector3d size = p.GetVec3("size_mm", {4, 20, 4});
  for (int i = 0; i < 3; ++i) p.CheckRange("size_mm", size[i], 1e-3, 1e5);
  o->mesh = MakeBox(size);
}

void ReadFlap(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kFlap;
  const std::vector<double> size = p.GetDoubles("size_mm", {6, 14}, 2);
  p.CheckRange("size_mm", size[0], 1e-2, 1e4);
  p.CheckRange("size_mm", size[1], 1e-2, 1e4);
  const double t = p.GetDouble("thickness_mm", 0.8);
  p.CheckRange("thickness_mm", t, 1e-3, 100);
  const double bend = p.GetDouble("bend_radius_mm", 8);
  p.CheckRange("bend_radius_mm", bend, 0, 1e5);
  if (bend > 0 && bend < size[0] / 2)
    p.Fail("bend_radius_mm", "must be 0 or at least half the flap's width");
  o->mesh = MakeFlap(size[0], size[1], t, bend);
}

// `index` and the scene's `seed` give the head's own seed when it names none.
void ReadHead(const Params& p, size_t index, uint64_t seed, SceneObject* o) {
  o->kind = ObjectKind::kHead;
  HeadParams h;
  const std::string coat = p.GetString("coat", "black");
  if (!ParseCoat(coat, &h.coat))
    p.Fail("coat", "must be one of black, agouti, white, grey; got '" + coat + "'");
  const std::vector<double> centre = p.GetDoubles("opening_center_mm", {0, -2.0}, 2);
  const std::vector<double> axes = p.GetDoubles("opening_mm", {5.5, 8.0}, 2);
  for (int i = 0; i < 2; ++i) {
    p.CheckRange("opening_center_mm", centre[i], -10, 10);
    p.CheckRange("opening_mm", axes[i], 1, 15);
  }
  h.opening_center_mm = {centre[0], centre[1]};
  h.opening_mm = {axes[0], axes[1]};
  h.skin_lift_mm = p.GetDouble("skin_lift_mm", h.skin_lift_mm);
  p.CheckRange("skin_lift_mm", h.skin_lift_mm, 0, 5);
  h.skin_edge_mm = p.GetDouble("skin_edge_mm", h.skin_edge_mm);
  p.CheckRange("skin_edge_mm", h.skin_edge_mm, 0, 3);
  h.hair_length_mm = p.GetDouble("hair_length_mm", h.hair_length_mm);
  p.CheckRange("hair_length_mm", h.hair_length_mm, 0.1, 10);
  h.hair_angle_deg = p.GetDouble("hair_angle_deg", h.hair_angle_deg);
  p.CheckRange("hair_angle_deg", h.hair_angle_deg, -180, 180);
  h.hair_density = p.GetDouble("hair_density", h.hair_density);
  p.CheckRange("hair_density", h.hair_density, 0, 4);
  h.ears = p.GetBool("ears", h.ears);
  h.eyes = p.GetBool("eyes", h.eyes);
  h.whiskers = p.GetInt("whiskers", h.whiskers);
  p.CheckRange("whiskers", h.whiskers, 0, 200);
  h.texel_mm = p.GetDouble("texel_mm", h.texel_mm);
  p.CheckRange("texel_mm", h.texel_mm, 0.01, 0.5);
  const int head_seed = p.GetInt("seed", 0);
  p.CheckRange("seed", head_seed, 0, 2147483647);
  h.seed = head_seed ? static_cast<uint64_t>(head_seed) : Mix64(seed ^ Mix64(index + 1));
  Eigen::Vector3d fur;
  o->mesh = MakeHead(h, &fur);
  o->landmarks["fur"] = fur;
}

void ReadDrill(const Params& p, SceneObject* o) {
  o->kind = ObjectKind::kDrill;
  const double r = p.GetDouble("radius_mm", 0.25), len = p.GetDouble("length_mm", 12),
               tip = p.GetDouble("tip_length_mm", 0.5);
  p.CheckRange("radius_mm", r, 1e-3, 100);
  p.CheckRange("length_mm", len, 1e-2, 1e4);
  p.CheckRange("tip_length_mm", tip, 1e-3, len * 0.99);
  o->mesh = MakeDrill(r, len, tip);
}

void ReadMeshObject(const Params& p, const std::filesystem::path& base,
                    std::vector<std::string>* warnings, SceneObject* o) {
  o->kind = ObjectKind::kMesh;
  std::filesystem::path path = p.RequireString("path");
  if (path.is_relative()) path = base / path;
  const double scale = UnitsToMm(p);
  size_t dropped = 0;
  try {
    o->mesh = LoadMesh(path, scale);
    dropped = ValidateMesh(&o->mesh, path.string());
  } catch (const InputError& e) {
    p.Fail("path", std::string("names an unusable mesh: ") + e.what());
  }
  // Repairs and oddities are warnings: the renderer needs no closed surface.
  if (dropped > 0) {
    warnings->push_back(
        fmt::format("{}: mesh '{}': dropped {} zero-area faces", p.file(), path.string(), dropped));
  }
  const MeshTopology topo = InspectTopology(o->mesh);
  if (topo.boundary_edges > 0 || topo.nonmanifold_edges > 0) {
    warnings->push_back(
        fmt::format("{}: mesh '{}' is not closed: {} boundary edges (holes), {} non-manifold "
                    "edges; rendered as it is",
                    p.file(), path.string(), topo.boundary_edges, topo.nonmanifold_edges));
  }
  if (p.Has("landmarks")) PlaceInSkullFrame(p, scale, o);
}

// The keys every type shares, after the type's own: the material over the type's defaults, then
// the textures made from it.
void ReadObjectMaterial(const Params& p, size_t index, const std::filesystem::path& base,
                        uint64_t seed, SceneObject* obj) {
  SceneObject& o = *obj;
  o.mesh.material.texture_seed = Mix64(seed ^ Mix64(index + 1));
  ReadMaterial(p.Child("material"), base, &o.mesh.material);
  if (o.kind == ObjectKind::kMesh) ReadLabelsByMaterial(p.Child("material"), &o.mesh);
  if (o.mesh.material.texture == TextureKind::kSkin && o.mesh.material.hair_side != 0) {
    // The hair's edge: the mesh's extreme x on that side.
    float edge = 0;
    for (const Eigen::Vector3f& v : o.mesh.vertices_mm)
      edge = o.mesh.material.hair_side > 0 ? std::max(edge, v.x()) : std::min(edge, v.x());
    o.mesh.material.hair_edge_x_mm = edge;
  }
  if (p.Child("material").GetString("texture", "") == "skull") {
    if (o.kind != ObjectKind::kMesh || !o.landmarks.count("bregma")) {
      p.Fail("material.texture", "'skull' needs a mesh with landmarks (bregma, lambda)");
    }
    const int rows = p.Child("material").GetInt("texture_rows", 1024);
    p.CheckRange("material.texture_rows", rows, 16, 8192);
    TextureFromLandmarks(&o.mesh, o.landmarks.at("lambda").norm(), rows);
  }
  if (o.mesh.material.texture == TextureKind::kImage || !o.mesh.material.label_image.empty()) {
    if (o.mesh.uvs.empty() && !o.mesh.material.planar)
      p.Fail("material", "uses an image texture but the mesh has no UV coordinates");
  }
}

SceneObject ReadObject(const Params& p, size_t index, const std::filesystem::path& base,
                       uint64_t seed, std::vector<std::string>* warnings) {
  SceneObject o;
  const std::string type = p.RequireString("type");
  o.name = p.GetString("name", fmt::format("{}{}", type, index));
  if (o.name.empty() ||
      o.name.find_first_not_of("abcdefghijklmnopqrstuvwxyz0123456789_") != std::string::npos) {
    p.Fail("name", "must be lower-case letters, digits and '_', got '" + o.name + "'");
  }
  if (type == "checkerboard") {
    ReadCheckerboard(p, &o);
  } else if (type == "plate") {
    ReadPlate(p, &o);
  } else if (type == "dome") {
    ReadDome(p, &o);
  } else if (type == "skull") {
    ReadSkull(p, base, &o);
  } else if (type == "box") {
    ReadBox(p, &o);
  } else if (type == "flap") {
    ReadFlap(p, &o);
  } else if (type == "head") {
    ReadHead(p, index, seed, &o);
  } else if (type == "drill") {
    ReadDrill(p, &o);
  } else if (type == "mesh") {
    ReadMeshObject(p, base, warnings, &o);
  } else {
    p.Fail("type",
           "must be one of checkerboard, plate, dome, skull, box, flap, drill, head, mesh; got '" +
               type + "'");
  }
  ReadObjectMaterial(p, index, base, seed, &o);
  BakeSpeckle(&o.mesh);
  o.rig_from_object = ReadPose(p.Child("pose"));
  const Params motion = p.Child("motion");
  for (const std::vector<double>& k : ReadPoints(motion, "path_mm"))
    o.path_mm.emplace_back(k[0], k[1], k[2]);
  try {
    const size_t dropped = ValidateMesh(&o.mesh, o.name);
    (void)dropped;  // zero-area faces cannot be hit; dropping them changes no image
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", p.file(), e.what()));
  }
  return o;
}

void ReadLights(const Params& root, Scene* s) {
  for (const Params& p : root.List("lights")) {
    const std::string type = p.RequireString("type");
    PointLight base;
    base.color = ReadColor(p, "color", base.color);
    base.intensity = p.GetDouble("intensity", 1.0);
    p.CheckRange("intensity", base.intensity, 0, 1e6);
    base.reference_distance_mm = p.GetDouble("reference_distance_mm", 500.0);
    p.CheckRange("reference_distance_mm", base.reference_distance_mm, 1e-3, 1e7);
    if (type == "point") {
      base.position_in_rig_mm = p.GetVec3("position_mm", Eigen::Vector3d::Zero());
      s->lights.push_back(base);
    } else if (type == "ring") {
      // A ring of point lights around the rig's z axis, sharing `intensity`.
      const int count = p.GetInt("count", 8);
      p.CheckRange("count", count, 1, 1024);
      const double radius = p.GetDouble("radius_mm", 70.0);
      p.CheckRange("radius_mm", radius, 0, 1e5);
      const double z = p.GetDouble("z_mm", 0.0);
      base.intensity /= count;
      for (int i = 0; i < count; ++i) {
        const double a = 2 * std::numbers::pi * (i + 0.5) / count;
        PointLight l = base;
        l.position_in_rig_mm = {radius * std::cos(a), radius * std::sin(a), z};
        s->lights.push_back(l);
      }
    } else {
      p.Fail("type", "must be point or ring; got '" + type + "'");
    }
  }
}

}  // namespace

double Scene::LightGain(int frame) const {
  if (light_flicker == 0) return 1.0;
  const uint64_t h = HashKey(seed, static_cast<uint64_t>(frame), Stream::kLightFlicker, 0, 0);
  return std::max(0.0, 1.0 + light_flicker * NormalTable::Get()(static_cast<uint16_t>(h & 0xFFFF)));
}

Eigen::Isometry3d Scene::RigFromObject(const SceneObject& o, int frame) const {
  Eigen::Isometry3d pose = o.rig_from_object;
  if (o.path_mm.size() == 1) pose.pretranslate(o.path_mm[0]);
  if (o.path_mm.size() > 1) {
    const double t =
        frames > 1 ? std::clamp(static_cast<double>(frame) / (frames - 1), 0.0, 1.0) : 0.0;
    const double seg = t * (o.path_mm.size() - 1);
    const size_t i = std::min(static_cast<size_t>(seg), o.path_mm.size() - 2);
    pose.pretranslate(o.path_mm[i] + (seg - i) * (o.path_mm[i + 1] - o.path_mm[i]));
  }
  if (!o.stage_heights_mm.empty()) {
    const size_t i =
        std::min(static_cast<size_t>(std::max(frame, 0)), o.stage_heights_mm.size() - 1);
    pose = pose * Eigen::Translation3d(0, 0, o.stage_heights_mm[i]);
  }
  return pose;
}

namespace {

YAML::Node ParseWithOverrides(const std::string& text, const std::string& source,
                              const std::vector<std::string>& overrides) {
  YAML::Node doc = ParseYaml(text, source);
  if (doc.IsNull() || !doc.IsDefined()) doc = YAML::Node(YAML::NodeType::Map);
  for (const std::string& o : overrides) {
    // Baseline and convergence distance are two ways to say one thing: overriding one replaces
    // the other that the file gives, so "--set rig.baseline_mm=120" works on any scene.
    const std::string key = o.substr(0, o.find('='));
    const char* other = key == "rig.baseline_mm"               ? "convergence_distance_mm"
                        : key == "rig.convergence_distance_mm" ? "baseline_mm"
                                                               : nullptr;
    if (other != nullptr && doc.IsMap() && doc["rig"].IsMap()) doc["rig"].remove(other);
    try {
      ApplyOverride(doc, o);
    } catch (const InputError& e) {
      throw InputError(fmt::format("{}: {}", source, e.what()));
    }
  }
  return doc;
}

}  // namespace

SceneHead ParseSceneHead(const std::string& text, const std::string& source,
                         const std::vector<std::string>& overrides) {
  const Params root(ParseWithOverrides(text, source, overrides), source);
  SceneHead h;
  h.rig = ReadRig(root.Child("rig"));
  h.exposure = root.Child("render").GetDouble("exposure", 1.0);
  h.has_offset = root.Has("offset_mm");
  try {
    h.rig.Check();
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", source, e.what()));
  }
  return h;
}

Scene ParseScene(const std::string& text, const std::string& source,
                 const std::filesystem::path& base_dir, const std::vector<std::string>& overrides) {
  const Params root(ParseWithOverrides(text, source, overrides), source);
  Scene s;
  s.source = source;
  const int seed = root.GetInt("seed", 1);
  root.CheckRange("seed", seed, 0, 2147483647);
  s.seed = static_cast<uint64_t>(seed);
  s.rig = ReadRig(root.Child("rig"));
  const Params render = root.Child("render");
  const std::string backend = render.GetString("backend", "embree");
  if (backend == "embree") {
    s.render.backend = RenderBackend::kEmbree;
  } else if (backend == "gl") {
    s.render.backend = RenderBackend::kGl;
  } else {
    render.Fail("backend", fmt::format("must be embree or gl; got '{}'", backend));
  }
  const std::string context = render.GetString("gl_context", "egl");
  if (context == "egl") {
    s.render.gl_context = GlContext::kEgl;
  } else if (context == "egl_device") {
    s.render.gl_context = GlContext::kEglDevice;
  } else if (context == "osmesa") {
    s.render.gl_context = GlContext::kOsMesa;
  } else {
    render.Fail("gl_context", fmt::format("must be egl, egl_device or osmesa; got '{}'", context));
  }
  s.render.gl_oversample = render.GetInt("gl_oversample", s.render.gl_oversample);
  render.CheckRange("gl_oversample", s.render.gl_oversample, 1, 8);
  s.render.samples_per_pixel = render.GetInt("samples_per_pixel", 1);
  render.CheckRange("samples_per_pixel", s.render.samples_per_pixel, 1, 4096);
  s.render.threads = render.GetInt("threads", 0);
  render.CheckRange("threads", s.render.threads, 0, kMaxThreads);
  s.render.ambient = render.GetDouble("ambient", s.render.ambient);
  render.CheckRange("ambient", s.render.ambient, 0, 1);
  s.render.shadows = render.GetBool("shadows", s.render.shadows);
  s.render.exposure = render.GetDouble("exposure", s.render.exposure);
  render.CheckRange("exposure", s.render.exposure, 0, 1e6);
  const std::vector<double> wb = render.GetDoubles("white_balance", {1, 1, 1}, 3);
  for (int i = 0; i < 3; ++i) {
    render.CheckRange("white_balance", wb[i], 0, 100);
    s.render.white_balance[i] = static_cast<float>(wb[i]);
  }
  s.render.max_memory_mb = render.GetDouble("max_memory_mb", 0);
  render.CheckRange("max_memory_mb", s.render.max_memory_mb, 0, 1e9);
  // Refused before any object is built or output written: a 20000x20000 request would need
  // tens of GB and fail (or swap) halfway.
  if (const double need = EstimatedRenderMemoryMb(s.rig, s.render),
      limit = io::MemoryLimitMb(s.render.max_memory_mb);
      need > limit) {
    throw InputError(fmt::format(
        "{}: a {}x{} frame needs about {:.0f} MB to render, above the limit of {:.0f} MB "
        "(render.max_memory_mb{}); lower the resolution or raise the limit",
        source, s.rig.sensor.width_px / std::max(s.rig.sensor.binning, 1),
        s.rig.sensor.height_px / std::max(s.rig.sensor.binning, 1), need, limit,
        s.render.max_memory_mb > 0 ? "" : ": 80% of this machine's memory"));
  }
  ReadLights(root, &s);
  const std::vector<Params> objects = root.List("objects");
  std::set<std::string> names;
  size_t max_heights = 0;
  for (size_t i = 0; i < objects.size(); ++i) {
    s.objects.push_back(ReadObject(objects[i], i, base_dir, s.seed, &s.warnings));
    if (!names.insert(s.objects.back().name).second) {
      objects[i].Fail("name", "'" + s.objects.back().name + "' is used by another object");
    }
    const size_t n = s.objects.back().stage_heights_mm.size();
    if (n > 1 && max_heights > 1 && n != max_heights) {
      objects[i].Fail("stage_heights_mm", "must have as many entries as the other objects' lists");
    }
    max_heights = std::max(max_heights, n);
  }
  if (s.objects.empty())
    throw InputError(fmt::format("{}: key 'objects' must list at least one object", source));
  // Moves every object together (rig frame, mm): a sweep puts the specimen where a rig converges.
  const Eigen::Vector3d offset = root.GetVec3("offset_mm", Eigen::Vector3d::Zero());
  for (int i = 0; i < 3; ++i) root.CheckRange("offset_mm", offset[i], -1e5, 1e5);
  for (SceneObject& o : s.objects) o.rig_from_object.pretranslate(offset);
  const Params sequence = root.Child("sequence");
  s.frames = sequence.GetInt(
      "frames", root.GetInt("frames", static_cast<int>(std::max<size_t>(max_heights, 1))));
  root.CheckRange("frames", s.frames, 1, 1000000);
  if (sequence.Has("fps")) {
    s.fps = sequence.GetDouble("fps", 15.0);
    sequence.CheckRange("fps", *s.fps, 1e-3, 1e6);
  }
  s.light_flicker = sequence.GetDouble("light_flicker", 0.0);
  sequence.CheckRange("light_flicker", s.light_flicker, 0, 0.5);
  root.CheckAllKeysUsed();
  // What the OpenGL backend cannot render (sim/gl_renderer.cpp says why), refused here so that
  // the message names the file.
  if (s.render.backend == RenderBackend::kGl) {
    if (s.rig.defocus.enabled)
      root.Child("rig").Child("defocus").Fail("enabled", "must be false with render.backend gl");
    if (s.render.shadows) render.Fail("shadows", "must be false with render.backend gl");
  }
  try {
    s.rig.Check();
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", source, e.what()));
  }
  return s;
}

namespace {
// Pixels of one view: the sensor over its binning.
double ImagePixels(const RigOptions& rig) {
  return static_cast<double>(rig.sensor.width_px / std::max(rig.sensor.binning, 1)) *
         (rig.sensor.height_px / std::max(rig.sensor.binning, 1));
}
}  // namespace

double EstimatedRenderMemoryMb(const RigOptions& rig, const RenderOptions& render) {
  constexpr double kBaseMb = 400, kBytesPerPixel = 100;
  const double pixels = ImagePixels(rig);
  double bytes = kBytesPerPixel * pixels;
  if (render.backend == RenderBackend::kGl) {
    // Both views' RG32UI ids and 32-bit depth at oversample^2 texels a pixel, read back.
    bytes += 2.0 * 12 * render.gl_oversample * render.gl_oversample * pixels;
  }
  return kBaseMb + bytes / 1e6;
}

double RenderFrameBytes(const RigOptions& rig) {
  constexpr double kBytesPerPixel = 52, kJsonBytes = 4096;
  return kBytesPerPixel * ImagePixels(rig) + kJsonBytes;
}

Scene LoadScene(const std::filesystem::path& path, const std::vector<std::string>& overrides) {
  if (!io::IsFile(path)) {
    throw InputError(fmt::format("scene file '{}' does not exist", path.string()));
  }
  return ParseScene(io::ReadFile(path), path.string(), path.parent_path(), overrides);
}

Scene LoadDefaultScene(const std::vector<std::string>& overrides) {
  return ParseScene(DefaultSceneText(), "<default scene>", std::filesystem::current_path(),
                    overrides);
}

Scene LoadSequenceScene(const std::vector<std::string>& overrides) {
  return ParseScene(SequenceSceneText(), "<built-in scenes/skull_sequence.yaml>",
                    std::filesystem::current_path(), overrides);
}

}  // namespace twin::sim
