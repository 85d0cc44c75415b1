#include "sim/specimen.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <nanoflann.hpp>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/ct_volume.hpp"
#include "sim/landmarks.hpp"
#include "sim/ray_caster.hpp"

namespace twin::sim {
namespace fs = std::filesystem;

void SpecimenOptions::Check() const {
  if (grid < 8 || grid > 2048)
    throw InputError(fmt::format("SpecimenOptions.grid must be in [8, 2048], got {}", grid));
  if (texture_rows < 16 || texture_rows > 8192) {
    throw InputError(
        fmt::format("SpecimenOptions.texture_rows must be in [16, 8192], got {}", texture_rows));
  }
  dorsal.Check();
  if (!(max_landmark_offset_mm > 0))
    throw InputError("SpecimenOptions.max_landmark_offset_mm must be > 0");
}

SkullSpecimen ProceduralSpecimen(uint64_t seed, const SpecimenOptions& o) {
  o.Check();
  SkullParams params = SkullParams::FromSeed(seed);
  o.appearance.ApplyTo(&params);
  Skull skull = GenerateSkull(params, o.grid, o.texture_rows);
  SkullSpecimen s;
  s.source = fmt::format("procedural seed {}", seed);
  s.seed = static_cast<int>(seed);
  s.mesh = std::move(skull.mesh);
  s.landmarks = skull.landmarks;
  s.surface = std::make_shared<SkullModel>(skull.params);
  s.thickness_mm = skull.thickness_mm;
  s.thickness_min_mm = skull.uv_min_mm;
  s.thickness_max_mm = skull.uv_max_mm;
  s.topology = InspectTopology(s.mesh);
  return s;
}

Eigen::Isometry3d SkullFrameFromLandmarks(const Eigen::Vector3d& bregma,
                                          const Eigen::Vector3d& lambda,
                                          const Eigen::Vector3d& dorsal) {
  const Eigen::Vector3d y = bregma - lambda;
  if (!y.allFinite() || !dorsal.allFinite() || y.norm() < 1e-6)
    throw InputError("bregma and lambda coincide or are not finite");
  const Eigen::Vector3d yn = y.normalized();
  const Eigen::Vector3d z = dorsal - dorsal.dot(yn) * yn;
  if (z.norm() < 1e-6 * std::max(1.0, dorsal.norm()))
    throw InputError("the dorsal direction is parallel to lambda-bregma");
  Eigen::Matrix3d source_from_skull;
  source_from_skull << yn.cross(z.normalized()), yn, z.normalized();
  Eigen::Isometry3d skull_from_source = Eigen::Isometry3d::Identity();
  skull_from_source.linear() = source_from_skull.transpose();
  skull_from_source.translation() = -(source_from_skull.transpose() * bregma);
  return skull_from_source;
}

namespace {

// nanoflann reads the vertices through this.
struct VertexAdaptor {
  const std::vector<Eigen::Vector3f>* v;
  size_t kdtree_get_point_count() const { return v->size(); }
  float kdtree_get_pt(uint32_t i, size_t d) const { return (*v)[i][d]; }
  template <class BBox>
  bool kdtree_get_bbox(BBox&) const {
    return false;
  }
};
using VertexTree =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, VertexAdaptor>,
                                        VertexAdaptor, 3, uint32_t>;

}  // namespace

Eigen::Vector3d DorsalDirection(const TriangleMesh& mesh, const Eigen::Vector3d& bregma,
                                const Eigen::Vector3d& lambda) {
  if (mesh.vertices_mm.size() < 100) throw InputError("the skull mesh has too few vertices");
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3f& v : mesh.vertices_mm) centroid += v.cast<double>();
  centroid /= static_cast<double>(mesh.vertices_mm.size());
  const Eigen::Vector3d y = (bregma - lambda).normalized();
  // The midsagittal plane holds bregma and lambda: one angle about their line is unknown. It is
  // the angle whose mirror image of the mesh lies closest to the mesh itself.
  const Eigen::Vector3d u = y.unitOrthogonal(), w = y.cross(u);
  const VertexAdaptor adaptor{&mesh.vertices_mm};
  VertexTree tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(16));
  tree.buildIndex();
  const size_t step = std::max<size_t>(1, mesh.vertices_mm.size() / 3000);
  auto cost = [&](double angle) {
    const Eigen::Vector3d n = std::cos(angle) * u + std::sin(angle) * w;
    double sum = 0;
    size_t count = 0;
    for (size_t i = 0; i < mesh.vertices_mm.size(); i += step) {
      const Eigen::Vector3d p = mesh.vertices_mm[i].cast<double>();
      const Eigen::Vector3f q = (p - 2 * (p - bregma).dot(n) * n).cast<float>();
      uint32_t index = 0;
      float d2 = 0;
      nanoflann::KNNResultSet<float, uint32_t> result(1);
      result.init(&index, &d2);
      tree.findNeighbors(result, q.data(), nanoflann::SearchParams());
      sum += std::min<double>(std::sqrt(d2), 1.0);  // mm; far misses count alike
      ++count;
    }
    return sum / count;
  };
  constexpr double kPi = 3.14159265358979323846;
  double best = 0, best_cost = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 180; ++k) {  // planes repeat after a half turn
    const double a = k * kPi / 180, c = cost(a);
    if (c < best_cost) {
      best_cost = c;
      best = a;
    }
  }
  for (double span = kPi / 180; span > 1e-4; span /= 4) {  // refine to about 0.005 degrees
    for (double a = best - span; a <= best + span + 1e-12; a += span / 4) {
      const double c = cost(a);
      if (c < best_cost) {
        best_cost = c;
        best = a;
      }
    }
  }
  const Eigen::Vector3d lateral = std::cos(best) * u + std::sin(best) * w;
  Eigen::Vector3d z = lateral.cross(y).normalized();
  if (z.dot((bregma + lambda) / 2 - centroid) < 0) z = -z;  // the vault is above the centroid
  return z;
}

SkullSpecimen MeshSpecimen(LandmarkedMesh in, const SpecimenOptions& o) {
  o.Check();
  TriangleMesh& mesh = in.mesh;
  if (mesh.faces.empty()) throw InputError(in.source + ": the skull mesh has no faces");
  SkullSpecimen s;
  s.source = in.source;
  // The landmarks must be on this mesh: a wrong id or frame shows here first.
  for (const auto& [name, p] : {std::pair{"bregma", in.bregma}, std::pair{"lambda", in.lambda}}) {
    const double d = MeshRayCaster::Distance(mesh, p);
    s.landmark_offsets_mm[name] = d;
    if (d > o.max_landmark_offset_mm) {
      throw InputError(fmt::format(
          "{}: landmark {} ({:.3f}, {:.3f}, {:.3f}) is {:.2f} mm from the skull surface (at most "
          "{} mm): wrong id, units or coordinate system?",
          in.source, name, p.x(), p.y(), p.z(), d, o.max_landmark_offset_mm));
    }
  }
  const double bregma_lambda = (in.bregma - in.lambda).norm();
  if (!(bregma_lambda > 0.5 && bregma_lambda < 50)) {
    throw InputError(fmt::format(
        "{}: bregma and lambda are {:.3f} mm apart (a mouse's are about 4 mm): wrong ids or units?",
        in.source, bregma_lambda));
  }
  Eigen::Isometry3d skull_from_source = Eigen::Isometry3d::Identity();
  auto place = [&](const Eigen::Isometry3d& t) {
    for (Eigen::Vector3f& v : mesh.vertices_mm) v = (t * v.cast<double>()).cast<float>();
    for (Eigen::Vector3f& n : mesh.normals) n = (t.linear() * n.cast<double>()).cast<float>();
  };
  if (!in.in_skull_frame) {
    const Eigen::Vector3d dorsal =
        in.dorsal ? *in.dorsal : DorsalDirection(mesh, in.bregma, in.lambda);
    skull_from_source = SkullFrameFromLandmarks(in.bregma, in.lambda, dorsal);
    place(skull_from_source);
    // Bregma onto the dorsal surface: the first surface above or below it, seen from above.
    const MeshRayCaster caster(mesh);
    // The median height of the surface within 0.3 mm of bregma, near bregma's own height (a gap
    // of the isosurface under bregma is looked past).
    std::vector<double> z;
    for (double y = -0.3; y <= 0.3 + 1e-9; y += 0.05) {
      for (double x = -0.3; x <= 0.3 + 1e-9; x += 0.05) {
        if (std::hypot(x, y) > 0.3 + 1e-9) continue;
        const MeshRayCaster::Hit h = caster.Cast({x, y, 1e3}, -Eigen::Vector3d::UnitZ());
        if (h.hit && std::abs(h.point_mm.z()) <= o.max_landmark_offset_mm)
          z.push_back(h.point_mm.z());
      }
    }
    if (z.empty()) throw InputError(in.source + ": no surface of the mesh above or below bregma");
    std::nth_element(z.begin(), z.begin() + z.size() / 2, z.end());
    Eigen::Isometry3d shift = Eigen::Isometry3d::Identity();
    shift.translation() = Eigen::Vector3d(0, 0, -z[z.size() / 2]);
    place(shift);
    skull_from_source = shift * skull_from_source;
  }
  const Eigen::Vector3d lambda = skull_from_source * in.lambda;
  // The suture layout: the template's, scaled to this bregma-lambda distance.
  SkullParams layout;
  layout.lambda_y_mm = lambda.y();
  o.appearance.ApplyTo(&layout);
  auto map = std::make_shared<DorsalMap>(mesh, layout, o.dorsal);
  // Vessels and blood spots spread over the vault's extent.
  SkullParams albedo = layout;
  albedo.half_width_mm = std::max(std::abs(map->ExtentMin().x()), map->ExtentMax().x());
  albedo.y_min_mm = map->ExtentMin().y();
  albedo.y_max_mm = map->ExtentMax().y();
  const SkullModel albedo_model(albedo);

  Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
  for (const Eigen::Vector3f& v : mesh.vertices_mm) {
    lo = lo.cwiseMin(v.head<2>().cast<double>());
    hi = hi.cwiseMax(v.head<2>().cast<double>());
  }
  Material& m = mesh.material;
  BakeTextures(albedo_model, lo, hi, o.texture_rows, &m.image, &m.label_image, nullptr, map.get());
  m.texture = TextureKind::kImage;
  m.planar = true;
  m.planar_min_mm = lo;
  m.planar_max_mm = hi;
  m.albedo = BoneColor(layout);
  m.planar_surface_mm = map->outer_height_mm();
  m.planar_surface_origin_mm = map->origin_mm();
  m.planar_surface_spacing_mm = map->spacing_mm();
  m.specular = 0.35;
  m.shininess = 60;

  s.landmarks["bregma"] = Eigen::Vector3d::Zero();
  const double lz = map->Contains(lambda.x(), lambda.y()) ? map->OuterHeight(lambda.x(), lambda.y())
                                                          : map->TopHeight(lambda.x(), lambda.y());
  s.landmarks["lambda"] = {lambda.x(), lambda.y(), std::isfinite(lz) ? lz : lambda.z()};
  for (const auto& [id, p] : in.others) s.landmarks[id] = skull_from_source * p;
  // The thickness map over the vault's box, row 0 rostral.
  const cv::Mat& t = map->thickness_mm();
  const double sp = map->spacing_mm();
  const Eigen::Vector2d org = map->origin_mm();
  const int c0 = static_cast<int>(std::lround((map->ExtentMin().x() - org.x()) / sp)),
            c1 = static_cast<int>(std::lround((map->ExtentMax().x() - org.x()) / sp)),
            r0 = static_cast<int>(std::lround((map->ExtentMin().y() - org.y()) / sp)),
            r1 = static_cast<int>(std::lround((map->ExtentMax().y() - org.y()) / sp));
  cv::flip(t(cv::Range(r0, r1 + 1), cv::Range(c0, c1 + 1)), s.thickness_mm, 0);
  s.thickness_min_mm = map->ExtentMin();
  s.thickness_max_mm = map->ExtentMax();
  s.vault_cells = map->vault_cells();
  s.gap_cells = map->gap_cells();
  s.surface = std::move(map);
  s.topology = InspectTopology(mesh);
  s.mesh = std::move(mesh);
  return s;
}

LandmarkedMesh LoadSkullMesh(const fs::path& file, double scale_to_mm) {
  LandmarkedMesh in;
  in.source = file.string();
  in.mesh = LoadMesh(file, scale_to_mm);
  ValidateMesh(&in.mesh, file.string());
  return in;
}

SkullSpecimen CtSpecimen(const CtSpecimenInput& in, const SpecimenOptions& o) {
  o.Check();
  const auto landmarks = ReadLandmarks(in.landmarks);
  for (const std::string* id : {&in.bregma_id, &in.lambda_id}) {
    if (!landmarks.count(*id)) {
      std::vector<std::string> ids;
      for (const auto& [k, v] : landmarks) ids.push_back(k);
      throw InputError(fmt::format("{}: no landmark '{}' (it has {} landmarks: {})",
                                   in.landmarks.string(), *id, ids.size(), fmt::join(ids, ", ")));
    }
  }
  CtSurfaceOptions co;
  co.threshold = in.threshold;
  co.triangles = in.triangles;
  CtSurface surface = ExtractCtSurface(in.volume, co);
  LandmarkedMesh lm;
  lm.source = in.volume.string();
  lm.mesh = std::move(surface.mesh);
  lm.bregma = landmarks.at(in.bregma_id);
  lm.lambda = landmarks.at(in.lambda_id);
  for (const auto& [id, p] : landmarks) {
    if (id != in.bregma_id && id != in.lambda_id) lm.others[id] = p;
  }
  SkullSpecimen s = MeshSpecimen(std::move(lm), o);
  // Every landmark's distance to the isosurface, in the skull frame (a rigid move keeps them).
  for (const auto& [id, p] : s.landmarks) {
    if (id != "bregma" && id != "lambda")
      s.landmark_offsets_mm[id] = MeshRayCaster::Distance(s.mesh, p);
  }
  return s;
}

SkullSpecimen FolderSpecimen(const fs::path& dir, const SpecimenOptions& o) {
  const fs::path mesh_file = dir / "skull.ply", lm_file = dir / "landmarks.json";
  for (const fs::path& p : {mesh_file, lm_file}) {
    if (!io::Exists(p))
      throw InputError(fmt::format("{}: no {} (is it a folder written by `mscs-twin skull`?)",
                                   dir.string(), p.filename().string()));
  }
  const nlohmann::json j = io::ReadJson(lm_file);
  LandmarkedMesh lm = LoadSkullMesh(mesh_file, 1.0);
  lm.source = dir.string();
  auto read = [&](const std::string& name, const nlohmann::json& v) {
    if (!v.is_array() || v.size() != 3 || !v[0].is_number() || !v[1].is_number() ||
        !v[2].is_number())
      throw InputError(fmt::format("{}: '{}' must be [x, y, z]", lm_file.string(), name));
    return Eigen::Vector3d(v[0].get<double>(), v[1].get<double>(), v[2].get<double>());
  };
  if (!j.is_object() || !j.contains("bregma") || !j.contains("lambda"))
    throw InputError(lm_file.string() + ": needs bregma and lambda");
  for (const auto& [k, v] : j.items()) {
    const Eigen::Vector3d p = read(k, v);
    if (k == "bregma") {
      lm.bregma = p;
    } else if (k == "lambda") {
      lm.lambda = p;
    } else {
      lm.others[k] = p;
    }
  }
  lm.in_skull_frame = true;
  return MeshSpecimen(std::move(lm), o);
}

}  // namespace twin::sim
