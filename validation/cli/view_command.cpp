// `mscs-twin view DIR`: the command's options; the work is validation/view/view_files (in the
// library twin_view, as this file is: the program alone links the viewer).
#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/report/report.hpp"
#include "validation/view/view_files.hpp"

namespace twin::validation::cli {

void AddViewCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<ViewArgs>();
  CLI::App* cmd = app.add_subcommand(
      "view", "Show a run folder's clouds and registered model in a VTK window, or a snapshot");
  cmd->add_option("DIR", a->in.dir,
                  "Folder written by render, reconstruct, register --json or experiment "
                  "registration")
      ->required();
  AddNumber(cmd, "--frame", &a->in.frame, 0, 1e7, "A render folder's frame (0)");
  cmd->add_option("--snapshot", a->snapshot,
                  "Render off-screen to this PNG (written atomically) instead of a window");
  cmd->add_option("--camera", a->camera,
                  "left, top, oblique or side (default: left when calibrated, else top)")
      ->check(CLI::IsMember({"left", "top", "oblique", "side"}));
  cmd->add_option("--size", a->size, "WIDTHxHEIGHT in px (default: the left camera's, or 960x540)");
  cmd->add_option(
      "--layers", a->layers,
      "Layers shown at the start, comma-separated: rgb,cloud_b,estimate,truth,second (all)");
  cmd->add_option("--calib", a->in.calib_dir,
                  "Folder with calib_pinhole.yaml, calib_linear.yaml, result.json (default: DIR)");
  cmd->add_option("--pose", a->in.pose, "The estimated pose (register --json, or estimates file)");
  cmd->add_option("--model", a->in.model, "The model cloud (PLY) the pose places");
  AddNumber(cmd, "--point-size", &a->point_size_px, 0, 64,
            "Point size in px (default: from the point spacing on screen)");
  cmd->add_flag("--legend", a->legend, "Draw the layer legend in the snapshot too");
  cmd->footer(ViewFooter());
  out->push_back({cmd, [a, sinks] { RunView(*a, sinks.log, sinks.print); }});
  report::SetSnapshot(ReportSnapshot);  // the report command cannot link the viewer itself
}

}  // namespace twin::validation::cli
