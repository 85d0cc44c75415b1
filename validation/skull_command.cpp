#include "validation/skull_command.hpp"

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
  if (a.craniotomy_center_mm.size() != 2)
    throw InputError("--craniotomy-center-mm takes two numbers: x y");
  if (!(a.craniotomy_radius_mm > 0)) throw InputError("--craniotomy-radius-mm must be > 0");
  const sim::Skull skull =
      sim::GenerateSkull(static_cast<uint64_t>(a.seed), a.grid, a.texture_rows);
  const sim::SkullModel model(skull.params);
  std::error_code ec;
  fs::create_directories(a.out_dir, ec);
  if (ec)
    throw InputError(
        fmt::format("cannot create output folder '{}': {}", a.out_dir.string(), ec.message()));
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

  // Cloud A: the colourless surface with each class painted in its label colour.
  const sim::LabeledCloud a_cloud = sim::SampleCloudA(model, a.cloud_spacing_mm);
  io::ColoredCloud cloud;
  cloud.points_mm = a_cloud.points_mm;
  cloud.labels = a_cloud.labels;
  for (uint8_t l : a_cloud.labels) cloud.rgb.push_back(io::LabelColor8(l));
  io::WritePly(tmp / "cloud_a.ply", cloud);

  // The plan: a circular craniotomy and the bone thickness along its rim.
  const double cx = a.craniotomy_center_mm[0], cy = a.craniotomy_center_mm[1],
               r = a.craniotomy_radius_mm;
  nlohmann::json rim = nlohmann::json::array();
  double t_min = 1e9, t_max = 0;
  for (int k = 0; k < 72; ++k) {
    const double ang = 2 * std::numbers::pi * k / 72;
    const double x = cx + r * std::cos(ang), y = cy + r * std::sin(ang);
    if (std::abs(x) > model.HalfWidth(y) || y < skull.params.y_min_mm ||
        y > skull.params.y_max_mm) {
      throw InputError(
          fmt::format("the craniotomy rim leaves the skull at ({:.2f}, {:.2f}) mm", x, y));
    }
    const double t = model.Thickness(x, y);
    t_min = std::min(t_min, t);
    t_max = std::max(t_max, t);
    rim.push_back({{"angle_deg", 5.0 * k},
                   {"point_mm", {x, y, model.OuterHeight(x, y)}},
                   {"thickness_mm", t}});
  }
  const nlohmann::json plan = {
      {"frame", "skull (origin bregma, +x right, +y rostral, +z dorsal), mm"},
      {"craniotomy", {{"center_mm", {cx, cy}}, {"radius_mm", r}}},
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
