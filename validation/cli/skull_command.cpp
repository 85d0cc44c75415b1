#include "validation/cli/skull_command.hpp"

#include <unistd.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <numbers>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/io/ply.hpp"
#include "sim/skull.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

void RunSkull(const SkullArgs& a, const Log& log) {
  if (a.seed < 0) throw InputError(fmt::format("--seed must be >= 0, got {}", a.seed));
  if (a.grid < 8 || a.grid > 2048)
    throw InputError(fmt::format("--grid must be in [8, 2048], got {}", a.grid));
  if (a.texture_rows < 16 || a.texture_rows > 8192) {
    throw InputError(fmt::format("--texture-rows must be in [16, 8192], got {}", a.texture_rows));
  }
  if (!(a.cloud_spacing_mm >= 0.01)) throw InputError("--cloud-spacing-mm must be >= 0.01");
  a.plan.Check();
  const sim::Skull skull =
      sim::GenerateSkull(static_cast<uint64_t>(a.seed), a.grid, a.texture_rows);
  const sim::SkullModel model(skull.params);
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

  // Cloud A: the outer surface, each point in its class's label colour.
  const io::ColoredCloud cloud = CloudA(model, a.cloud_spacing_mm);
  io::WritePly(tmp / "cloud_a.ply", cloud);

  // The plan: a circular craniotomy and the bone thickness along its rim.
  nlohmann::json rim = nlohmann::json::array();
  double t_min = 1e9, t_max = 0;
  const std::vector<Eigen::Vector3d> rim_points = a.plan.Rim(model);
  for (int k = 0; k < a.plan.rim_points; ++k) {
    const Eigen::Vector3d& p = rim_points[k];
    if (std::abs(p.x()) > model.HalfWidth(p.y()) || p.y() < skull.params.y_min_mm ||
        p.y() > skull.params.y_max_mm) {
      throw InputError(
          fmt::format("the craniotomy rim leaves the skull at ({:.2f}, {:.2f}) mm", p.x(), p.y()));
    }
    const double t = model.Thickness(p.x(), p.y());
    t_min = std::min(t_min, t);
    t_max = std::max(t_max, t);
    rim.push_back({{"angle_deg", a.plan.RimAngleDeg(k)},
                   {"point_mm", {p.x(), p.y(), p.z()}},
                   {"thickness_mm", t}});
  }
  const nlohmann::json plan = {
      {"frame", "skull (origin bregma, +x right, +y rostral, +z dorsal), mm"},
      {"craniotomy",
       {{"center_mm", {a.plan.center_mm.x(), a.plan.center_mm.y()}},
        {"radius_mm", a.plan.radius_mm}}},
      {"rim", rim},
      {"thickness_min_mm", t_min},
      {"thickness_max_mm", t_max},
      {"seed", a.seed}};
  io::WriteJsonAtomic(tmp / "plan.json", plan);

  for (const auto& e : fs::directory_iterator(tmp))
    fs::rename(e.path(), a.out_dir / e.path().filename());
  fs::remove_all(tmp);
  const Eigen::Vector3d b = skull.landmarks.at("bregma"), l = skull.landmarks.at("lambda");
  log(
      fmt::format("skull seed {}: {} vertices, {} faces; bregma ({:.3f}, {:.3f}, {:.3f}), lambda "
                  "({:.3f}, {:.3f}, "
                  "{:.3f}) mm; Cloud A {} points -> {}",
                  a.seed, skull.mesh.vertices_mm.size(), skull.mesh.faces.size(), b.x(), b.y(),
                  b.z(), l.x(), l.y(), l.z(), cloud.points_mm.size(), a.out_dir.string()));
}

}  // namespace twin::validation

namespace twin::validation::cli {

void AddSkullCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<SkullArgs>();
  auto centre = std::make_shared<std::vector<double>>();
  CLI::App* cmd =
      app.add_subcommand("skull", "Generate a procedural skull and its pre-operative model");
  cmd->add_option("--seed", a->seed, "Individual (0: the template)");
  cmd->add_option("--out", a->out_dir, "Output folder")->required();
  cmd->add_option("--grid", a->grid, "Vertices across each surface");
  cmd->add_option("--texture-rows", a->texture_rows, "Texture height in pixels");
  cmd->add_option("--cloud-spacing-mm", a->cloud_spacing_mm, "Cloud A point spacing");
  cmd->add_option("--craniotomy-center-mm", *centre, "x y from bregma (2 -2)")->expected(2);
  cmd->add_option("--craniotomy-radius-mm", a->plan.radius_mm, "Craniotomy radius (1.5)");
  out->push_back({cmd, [a, centre, sinks] {
                    if (centre->size() == 2) a->plan.center_mm = {(*centre)[0], (*centre)[1]};
                    RunSkull(*a, sinks.log);
                  }});
}

}  // namespace twin::validation::cli
