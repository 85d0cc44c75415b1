// `mscs-twin skull`: the command's options; the work is validation/specimens/skull_files.
#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/specimens/skull_files.hpp"

namespace twin::validation::cli {

void AddSkullCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<SkullArgs>();
  auto w = std::make_shared<SkullWords>();
  CLI::App* cmd = app.add_subcommand(
      "skull",
      "Make a skull specimen and its pre-operative model: procedural (--seed), from micro-CT "
      "(--ct) or from a mesh (--mesh)");
  CLI::Option* seed =
      AddNumber(cmd, "--seed", &a->seed, 0, kMaxSeed, "Procedural individual (0: the template)");
  CLI::Option* ct = cmd->add_option("--ct", a->ct, "Micro-CT volume (.nii, .nii.gz, .nrrd, .nhdr)");
  cmd->add_option("--landmarks", a->landmarks, "--ct: landmarks (.mrk.json, .fcsv, .csv)");
  AddNumber(cmd, "--threshold", &a->threshold, -1e9, 1e9, "--ct: bone threshold (default: Otsu)");
  AddNumber(cmd, "--triangles", &a->triangles, 100, 5e7, "--ct: triangle budget (400000)");
  CLI::Option* mesh = cmd->add_option("--mesh", a->mesh, "A skull mesh (PLY, STL, OBJ, glTF)");
  seed->excludes(ct)->excludes(mesh);
  ct->excludes(mesh);
  cmd->add_option("--bregma", w->bregma, "--ct: landmark id; --mesh: X Y Z")->expected(1, 3);
  cmd->add_option("--lambda", w->lambda, "--ct: landmark id; --mesh: X Y Z")->expected(1, 3);
  cmd->add_option("--dorsal", w->dorsal, "--mesh: dorsal direction (default: from symmetry)")
      ->expected(3);
  cmd->add_option("--units", a->units, "--mesh: units of the mesh and landmarks (mm)")
      ->check(CLI::IsMember({"um", "mm", "cm", "m"}));
  cmd->add_option("--out", a->out_dir, "Output folder")->required();
  AddNumber(cmd, "--grid", &a->grid, 8, 4096, "Procedural: vertices across each surface");
  AddNumber(cmd, "--texture-rows", &a->texture_rows, 16, 16384, "Texture height in pixels");
  AddNumber(cmd, "--cloud-spacing-mm", &a->cloud_spacing_mm, 0.001, 10, "Cloud A point spacing");
  AddNumber(cmd, "--craniotomy-center-mm", &w->centre, -50, 50, "x y from bregma (2 -2)")
      ->expected(2);
  AddNumber(cmd, "--craniotomy-radius-mm", &a->plan.radius_mm, 0.01, 20, "Craniotomy radius (1.5)");
  out->push_back({cmd, [a, w, sinks] {
                    ApplySkullWords(*w, a.get());
                    RunSkull(*a, sinks.log);
                  }});
}

}  // namespace twin::validation::cli
