// mscs-twin: the command-line program. Bad input ends in one line on stderr and exit code 2.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/commands.hpp"

namespace {

void AddSceneOptions(CLI::App* cmd, twin::validation::SceneArgs* a, bool positional) {
  auto opt = positional
                 ? cmd->add_option("scene", a->scene, "Scene YAML (default: the built-in scene)")
                 : cmd->add_option("--scene", a->scene, "Scene YAML (default: the built-in scene)");
  opt->check(CLI::ExistingFile);
  cmd->add_option("--set", a->overrides, "Override a scene key: key.path=value (repeatable)");
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"mscs-twin: a digital twin of a microscopic stereo camera system"};
  app.require_subcommand(1);

  twin::validation::RenderArgs render;
  CLI::App* render_cmd =
      app.add_subcommand("render", "Render stereo frames with exact ground truth");
  AddSceneOptions(render_cmd, &render.scene, true);
  render_cmd->add_option("--out", render.out_dir, "Output folder")->required();
  render_cmd->add_option("--frames", render.frames, "Number of frames (default: the scene's)");
  render_cmd->add_option("--threads", render.threads, "Worker threads, 0 = all cores");
  render_cmd->add_flag("--resume", render.resume,
                       "Keep frames an interrupted run already finished");

  CLI::App* bench = app.add_subcommand("bench", "Benchmarks that print and record figures");
  bench->require_subcommand(1);
  twin::validation::BenchRenderArgs bench_render;
  CLI::App* bench_render_cmd =
      bench->add_subcommand("render", "Stereo pairs per second vs bare Embree rays");
  AddSceneOptions(bench_render_cmd, &bench_render.scene, false);
  bench_render_cmd->add_option("--json", bench_render.json, "Write the figures here")->required();
  bench_render_cmd->add_option("--repeats", bench_render.repeats, "Timed repetitions");
  bench_render_cmd->add_option("--threads", bench_render.threads, "Worker threads, 0 = all cores");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  }

  const auto log = [](const std::string& line) { std::cerr << line << std::endl; };
  try {
    if (render_cmd->parsed()) {
      twin::validation::RunRender(render, log);
    } else if (bench_render_cmd->parsed()) {
      twin::validation::RunBenchRender(
          bench_render, [](const std::string& line) { std::cout << line << std::endl; });
    }
  } catch (const twin::InputError& e) {
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "mscs-twin: internal error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
