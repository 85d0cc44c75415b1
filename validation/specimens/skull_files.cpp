#include "validation/specimens/skull_files.hpp"

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/ply.hpp"
#include "sim/specimen.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

namespace {

double UnitsToMm(const std::string& u) {
  if (const double s = sim::UnitScaleToMm(u); s > 0) return s;
  throw InputError("--units must be one of um, mm, cm, m; got '" + u + "'");
}

sim::SkullSpecimen MakeSpecimen(const SkullArgs& a) {
  sim::SpecimenOptions so;
  so.grid = a.grid;
  so.texture_rows = a.texture_rows;
  const int sources = !a.ct.empty() + !a.mesh.empty();
  if (sources > 1) throw InputError("give one of --seed, --ct, --mesh");
  if (!a.ct.empty()) {
    if (a.landmarks.empty() || a.bregma_id.empty() || a.lambda_id.empty())
      throw InputError("--ct needs --landmarks FILE, --bregma ID and --lambda ID");
    if (a.triangles < 1000 || a.triangles > 20000000)
      throw InputError(fmt::format("--triangles must be in [1000, 2e7], got {}", a.triangles));
    return sim::CtSpecimen({a.ct, a.landmarks, a.bregma_id, a.lambda_id, a.threshold, a.triangles},
                           so);
  }
  if (!a.mesh.empty()) {
    if (!a.bregma || !a.lambda) throw InputError("--mesh needs --bregma X Y Z and --lambda X Y Z");
    const double scale = UnitsToMm(a.units);
    sim::LandmarkedMesh in = sim::LoadSkullMesh(a.mesh, scale);
    in.bregma = *a.bregma * scale;
    in.lambda = *a.lambda * scale;
    in.dorsal = a.dorsal;
    return sim::MeshSpecimen(std::move(in), so);
  }
  if (a.seed < 0) throw InputError(fmt::format("--seed must be >= 0, got {}", a.seed));
  return sim::ProceduralSpecimen(static_cast<uint64_t>(a.seed), so);
}

}  // namespace

void ApplySkullWords(const SkullWords& w, SkullArgs* a) {
  if (w.centre.size() == 2) a->plan.center_mm = {w.centre[0], w.centre[1]};
  auto point = [](const std::vector<std::string>& v, const char* flag) {
    Eigen::Vector3d p;
    size_t used = 0;
    for (size_t k = 0; k < v.size() && k < 3; ++k) {
      try {
        p[k] = std::stod(v[k], &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (used != v[k].size() || !std::isfinite(p[k])) used = 0;
      if (used == 0) break;
    }
    if (v.size() != 3 || used == 0)
      throw InputError(fmt::format("{} needs three numbers X Y Z", flag));
    return p;
  };
  if (!a->ct.empty()) {
    auto id = [](const std::vector<std::string>& v, const char* flag) {
      if (v.size() != 1) throw InputError(fmt::format("--ct needs {} ID (one landmark id)", flag));
      return v[0];
    };
    if (!w.bregma.empty()) a->bregma_id = id(w.bregma, "--bregma");
    if (!w.lambda.empty()) a->lambda_id = id(w.lambda, "--lambda");
  } else if (!a->mesh.empty()) {
    if (!w.bregma.empty()) a->bregma = point(w.bregma, "--bregma");
    if (!w.lambda.empty()) a->lambda = point(w.lambda, "--lambda");
  } else if (!w.bregma.empty() || !w.lambda.empty()) {
    throw InputError("--bregma and --lambda go with --ct or --mesh");
  }
  if (!w.dorsal.empty()) a->dorsal = point(w.dorsal, "--dorsal");
}

void RunSkull(const SkullArgs& a, const Log& log) {
  if (!(a.cloud_spacing_mm >= 0.01)) throw InputError("--cloud-spacing-mm must be >= 0.01");
  a.plan.Check();
  const auto t0 = std::chrono::steady_clock::now();
  const sim::SkullSpecimen skull = MakeSpecimen(a);
  const sim::SkullSurface& surface = *skull.surface;
  // The plan first: a rim off the vault is bad input, and nothing is written.
  const nlohmann::json plan = PlanJson(a.plan, surface);
  io::CreateOutputFolder(a.out_dir);
  const fs::path tmp = a.out_dir / fmt::format(".skull.partial.{}", static_cast<long>(::getpid()));
  fs::remove_all(tmp);
  fs::create_directory(tmp);

  io::WritePng(tmp / "skull_color.png", skull.mesh.material.image);
  io::WritePng(tmp / "skull_labels.png", skull.mesh.material.label_image);
  io::WriteFloatTiff(tmp / "thickness_mm.tiff", skull.thickness_mm);
  sim::ExportMesh(skull.mesh, tmp / "skull.ply", "plyb");
  sim::ExportMesh(skull.mesh, tmp / "skull.gltf", "gltf2", "skull_color.png");

  nlohmann::json landmarks;
  for (const auto& [name, p] : skull.landmarks) landmarks[name] = {p.x(), p.y(), p.z()};
  io::WriteJsonAtomic(tmp / "landmarks.json", landmarks);

  // Cloud A: the vault's outer surface, each point in its class's label colour.
  const io::ColoredCloud cloud = CloudA(surface, a.cloud_spacing_mm);
  io::WritePly(tmp / "cloud_a.ply", cloud);
  nlohmann::json p = plan;
  if (skull.seed >= 0) p["seed"] = skull.seed;
  io::WriteJsonAtomic(tmp / "plan.json", p);

  nlohmann::json offsets;
  for (const auto& [name, d] : skull.landmark_offsets_mm) offsets[name] = d;
  const nlohmann::json spec = {
      {"source", skull.source},
      {"frame", "skull (origin bregma, +x right, +y rostral, +z dorsal), mm"},
      {"mesh",
       {{"vertices", skull.mesh.vertices_mm.size()},
        {"faces", skull.mesh.faces.size()},
        {"boundary_edges", skull.topology.boundary_edges},
        {"nonmanifold_edges", skull.topology.nonmanifold_edges},
        {"watertight",
         skull.topology.boundary_edges == 0 && skull.topology.nonmanifold_edges == 0}}},
      {"landmark_to_mesh_mm", offsets},
      {"vault",
       {{"cells", skull.vault_cells},
        {"bridged_gap_cells", skull.gap_cells},
        {"bridged_fraction",
         skull.vault_cells > 0 ? static_cast<double>(skull.gap_cells) / skull.vault_cells : 0.0}}},
      {"thickness_map",
       {{"file", "thickness_mm.tiff"},
        {"x_range_mm", {skull.thickness_min_mm.x(), skull.thickness_max_mm.x()}},
        {"y_range_mm", {skull.thickness_min_mm.y(), skull.thickness_max_mm.y()}},
        {"row0", "rostral end"}}},
      {"cloud_a_points", cloud.points_mm.size()}};
  io::WriteJsonAtomic(tmp / "specimen.json", spec);

  for (const auto& e : fs::directory_iterator(tmp))
    fs::rename(e.path(), a.out_dir / e.path().filename());
  fs::remove_all(tmp);
  const Eigen::Vector3d l = skull.landmarks.at("lambda");
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  log(fmt::format(
      "skull {}: {} vertices, {} faces ({} boundary, {} non-manifold edges); lambda "
      "({:.3f}, {:.3f}, {:.3f}) mm; rim thickness {:.3f} to {:.3f} mm; Cloud A {} "
      "points -> {} ({:.1f} s)",
      skull.source, skull.mesh.vertices_mm.size(), skull.mesh.faces.size(),
      skull.topology.boundary_edges, skull.topology.nonmanifold_edges, l.x(), l.y(), l.z(),
      plan["thickness_min_mm"].get<double>(), plan["thickness_max_mm"].get<double>(),
      cloud.points_mm.size(), a.out_dir.string(), s));
}

}  // namespace twin::validation
