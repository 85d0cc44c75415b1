// `mscs-twin experiment NAME`: the paper's experiments, each a subcommand with only the flags it
// reads; the typed result is written as JSON.
#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/cli/cli.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/registration.hpp"

namespace twin::validation::cli {
namespace {

struct ExperimentCli {
  SceneArgs scene;
  ExperimentOptions options;
  std::filesystem::path json;
};

CLI::App* AddCommon(CLI::App* parent, const char* name, const char* what, ExperimentCli* a,
                    bool captures) {
  CLI::App* cmd = parent->add_subcommand(name, what);
  AddSceneOptions(cmd, &a->scene, false);
  cmd->add_option("--out", a->options.out_dir, "Output folder (plots, tables, calibrations)")
      ->required();
  cmd->add_option("--json", a->json, "Figures as JSON")->required();
  if (captures) cmd->add_option("--captures", a->options.captures, "Noisy captures per step");
  AddSgbmOptions(cmd, &a->options.sgbm);
  return cmd;
}

template <typename Run>
void Add(CLI::App* parent, const Sinks& sinks, Commands* out, const char* name, const char* what,
         bool captures, Run run) {
  auto a = std::make_shared<ExperimentCli>();
  CLI::App* cmd = AddCommon(parent, name, what, a.get(), captures);
  out->push_back({cmd, [a, sinks, run] {
                    a->options.Check();  // before the scene is rendered
                    const sim::Scene scene = LoadSceneArgs(a->scene);
                    for (const std::string& w : scene.warnings) sinks.log("warning: " + w);
                    io::WriteJsonAtomic(a->json, ToJson(run(scene, a->options, sinks.log)));
                  }});
}

}  // namespace

void AddExperimentCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* experiment = app.add_subcommand("experiment", "The paper's experiments on the twin");
  experiment->require_subcommand(1);
  Add(experiment, sinks, out, "step-height", "21 steps of 0.5 mm, both models", true,
      RunStepHeight);
  Add(experiment, sinks, out, "resolution", "21 steps of 0.05 mm, linear model", true,
      RunResolution);
  Add(experiment, sinks, out, "depth-map", "Per-pixel depth error of a whole frame", false,
      RunDepthMap);

  struct RegistrationCli {
    SceneArgs scene;
    RegistrationExperimentOptions options;
    std::filesystem::path json;
  };
  auto r = std::make_shared<RegistrationCli>();
  CLI::App* reg = experiment->add_subcommand(
      "registration", "The registration scheme over a rendered sequence (default: built in)");
  AddSceneOptions(reg, &r->scene, false);
  reg->add_option("--out", r->options.out_dir, "Output folder (plots, tables, calibrations)")
      ->required();
  reg->add_option("--json", r->json, "Figures as JSON")->required();
  reg->add_option("--frames", r->options.frames, "Frames of the sequence to use (default: all)");
  reg->add_option("--template-seed", r->options.template_seed, "The template model's seed (0)");
  AddSgbmOptions(reg, &r->options.sgbm);
  out->push_back({reg, [r, sinks] {
                    r->options.Check();
                    const sim::Scene scene = LoadSequenceArgs(r->scene);
                    for (const std::string& w : scene.warnings) sinks.log("warning: " + w);
                    io::WriteJsonAtomic(
                        r->json, ToJson(RunRegistrationExperiment(scene, r->options, sinks.log)));
                  }});
}

}  // namespace twin::validation::cli
