// `mscs-twin skull`: the command's options; the work is validation/specimens/skull_files.
#include <memory>
#include <string>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/cli/cli.hpp"
#include "validation/specimens/skull_files.hpp"

namespace twin::validation::cli {

void AddSkullCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<SkullArgs>();
  auto centre = std::make_shared<std::vector<double>>();
  // --bregma / --lambda: an id with --ct, X Y Z with --mesh; read as words, parsed by the mode.
  auto bregma = std::make_shared<std::vector<std::string>>();
  auto lambda = std::make_shared<std::vector<std::string>>();
  auto dorsal = std::make_shared<std::vector<std::string>>();
  CLI::App* cmd = app.add_subcommand(
      "skull",
      "Make a skull specimen and its pre-operative model: procedural (--seed), from micro-CT "
      "(--ct) or from a mesh (--mesh)");
  CLI::Option* seed = cmd->add_option("--seed", a->seed, "Procedural individual (0: the template)")
                          ->check(InRange(0, kMaxSeed));
  CLI::Option* ct = cmd->add_option("--ct", a->ct, "Micro-CT volume (.nii, .nii.gz, .nrrd, .nhdr)");
  cmd->add_option("--landmarks", a->landmarks, "--ct: landmarks (.mrk.json, .fcsv, .csv)");
  cmd->add_option("--threshold", a->threshold, "--ct: bone threshold (default: Otsu)")
      ->check(InRange(-1e9, 1e9));
  cmd->add_option("--triangles", a->triangles, "--ct: triangle budget (400000)")
      ->check(InRange(100, 5e7));
  CLI::Option* mesh = cmd->add_option("--mesh", a->mesh, "A skull mesh (PLY, STL, OBJ, glTF)");
  seed->excludes(ct)->excludes(mesh);
  ct->excludes(mesh);
  cmd->add_option("--bregma", *bregma, "--ct: landmark id; --mesh: X Y Z")->expected(1, 3);
  cmd->add_option("--lambda", *lambda, "--ct: landmark id; --mesh: X Y Z")->expected(1, 3);
  cmd->add_option("--dorsal", *dorsal, "--mesh: dorsal direction (default: from symmetry)")
      ->expected(3);
  cmd->add_option("--units", a->units, "--mesh: units of the mesh and landmarks (mm)")
      ->check(CLI::IsMember({"um", "mm", "cm", "m"}));
  cmd->add_option("--out", a->out_dir, "Output folder")->required();
  cmd->add_option("--grid", a->grid, "Procedural: vertices across each surface")
      ->check(InRange(8, 4096));
  cmd->add_option("--texture-rows", a->texture_rows, "Texture height in pixels")
      ->check(InRange(16, 16384));
  cmd->add_option("--cloud-spacing-mm", a->cloud_spacing_mm, "Cloud A point spacing")
      ->check(InRange(0.001, 10));
  cmd->add_option("--craniotomy-center-mm", *centre, "x y from bregma (2 -2)")
      ->check(InRange(-50, 50))
      ->expected(2);
  cmd->add_option("--craniotomy-radius-mm", a->plan.radius_mm, "Craniotomy radius (1.5)")
      ->check(InRange(0.01, 20));
  out->push_back({cmd, [a, centre, bregma, lambda, dorsal, sinks] {
                    if (centre->size() == 2) a->plan.center_mm = {(*centre)[0], (*centre)[1]};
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
                        if (v.size() != 1)
                          throw InputError(fmt::format("--ct needs {} ID (one landmark id)", flag));
                        return v[0];
                      };
                      if (!bregma->empty()) a->bregma_id = id(*bregma, "--bregma");
                      if (!lambda->empty()) a->lambda_id = id(*lambda, "--lambda");
                    } else if (!a->mesh.empty()) {
                      if (!bregma->empty()) a->bregma = point(*bregma, "--bregma");
                      if (!lambda->empty()) a->lambda = point(*lambda, "--lambda");
                    } else if (!bregma->empty() || !lambda->empty()) {
                      throw InputError("--bregma and --lambda go with --ct or --mesh");
                    }
                    if (!dorsal->empty()) a->dorsal = point(*dorsal, "--dorsal");
                    RunSkull(*a, sinks.log);
                  }});
}

}  // namespace twin::validation::cli
