// `mscs-twin render`: the command's options (and --backend, --gl-context for `bench render`); the
// work is validation/render/render_files.
#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/render/render_files.hpp"

namespace twin::validation::cli {

void AddBackendOptions(CLI::App* cmd, std::optional<std::string>* backend,
                       std::optional<std::string>* gl_context) {
  cmd->add_option("--backend", *backend, "Renderer: embree (default) or gl (render.backend)")
      ->check(CLI::IsMember({"embree", "gl"}));
  cmd->add_option("--gl-context", *gl_context,
                  "gl's headless context: egl (default: Mesa's surfaceless platform, else an EGL "
                  "device), egl_device (EGL_EXT_platform_device: a GPU's vendor driver) or osmesa "
                  "(render.gl_context)")
      ->check(CLI::IsMember({"egl", "egl_device", "osmesa"}));
}

void AddRenderCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<RenderArgs>();
  CLI::App* cmd = app.add_subcommand("render", "Render stereo frames with exact ground truth");
  AddSceneOptions(cmd, &a->scene, true);
  cmd->add_option("--out", a->out_dir, "Output folder")->required();
  AddNumber(cmd, "--frames", &a->frames, 1, 1e7, "Number of frames (default: the scene's)");
  AddThreadsOption(cmd, &a->threads);
  cmd->add_flag("--resume", a->resume,
                "Keep the frames an interrupted run of the same settings finished");
  cmd->add_flag("--overwrite", a->overwrite, "Replace the render the --out folder holds");
  cmd->add_option("--bag", a->bag, "Also write the render as a ROS bag: FILE.mcap or FILE.bag");
  AddBackendOptions(cmd, &a->backend, &a->gl_context);
  out->push_back({cmd, [a, sinks] { RunRender(*a, sinks.log); }});
}

}  // namespace twin::validation::cli
