// `mscs-twin experiment NAME`: the paper's experiments, each a subcommand with only the flags it
// reads; the typed result is written as JSON.
#include <functional>

#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/cli/cli.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/fidelity.hpp"
#include "validation/experiments/field_colour.hpp"
#include "validation/experiments/landmarks.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/experiments/segmentation.hpp"
#include "validation/experiments/specular.hpp"

namespace twin::validation::cli {
namespace {

template <typename Options>
struct ExperimentCli {
  SceneArgs scene;
  Options options;
  std::filesystem::path json;
  bool overwrite = false;
};

// One experiment subcommand: the scene (loaded by `load`), --out, --json, the SGBM options and
// what `flags` adds; the options are checked before the scene is loaded.
template <typename Options, typename Run>
void Add(CLI::App* parent, const Sinks& sinks, Commands* out, const char* name, const char* what,
         sim::Scene (*load)(const SceneArgs&, std::optional<int>), Run run,
         const std::function<void(CLI::App*, Options*)>& flags) {
  auto a = std::make_shared<ExperimentCli<Options>>();
  CLI::App* cmd = parent->add_subcommand(name, what);
  AddSceneOptions(cmd, &a->scene, false);
  cmd->add_option("--out", a->options.out_dir, "Output folder (plots, tables, calibrations)")
      ->required();
  cmd->add_option("--json", a->json, "Figures as JSON")->required();
  cmd->add_flag("--overwrite", a->overwrite,
                "Replace the results the --out folder holds (its files are removed first)");
  flags(cmd, &a->options);
  AddSgbmOptions(cmd, &a->options.sgbm);
  out->push_back({cmd, [a, sinks, load, run] {
                    a->options.Check();
                    CheckExperimentFolder(a->options.out_dir, a->overwrite);
                    const sim::Scene scene = load(a->scene, std::nullopt);
                    for (const std::string& w : scene.warnings) sinks.log("warning: " + w);
                    if (a->overwrite) ClearExperimentFolder(a->options.out_dir);
                    WriteExperimentResult(ToJson(run(scene, a->options, sinks.log)), a->json,
                                          a->options.out_dir);
                  }});
}

// The images of `experiment colour` and `landmarks`: photographs with a truth CSV, or a
// dataset folder's split.
void AddImageSources(CLI::App* cmd, std::filesystem::path* truth, std::filesystem::path* data,
                     std::string* split, int* limit) {
  cmd->add_option("--truth", *truth,
                  "Truth CSV of photographs (image,bregma_x,bregma_y,lambda_x,lambda_y,pixel_um)");
  cmd->add_option("--data", *data, "Or a folder written by `mscs-twin dataset`");
  cmd->add_option("--split", *split, "The dataset's split: train or test (default)")
      ->check(CLI::IsMember({"train", "test"}));
  AddNumber(cmd, "--limit", limit, 1, 1e9, "Images used, the first in order (default: all)");
}

}  // namespace

void AddExperimentCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* experiment = app.add_subcommand("experiment", "The paper's experiments on the twin");
  experiment->require_subcommand(1);
  const std::function<void(CLI::App*, ExperimentOptions*)> captures = [](CLI::App* cmd,
                                                                         ExperimentOptions* o) {
    AddNumber(cmd, "--captures", &o->captures, 1, 1000, "Noisy captures per step");
  };
  const std::function<void(CLI::App*, ExperimentOptions*)> none = [](CLI::App*,
                                                                     ExperimentOptions*) {};
  Add(experiment, sinks, out, "step-height", "21 steps of 0.5 mm, both models", &LoadSceneArgs,
      RunStepHeight, captures);
  Add(experiment, sinks, out, "resolution", "21 steps of 0.05 mm, linear model", &LoadSceneArgs,
      RunResolution, captures);
  Add(experiment, sinks, out, "depth-map", "Per-pixel depth error of a whole frame", &LoadSceneArgs,
      RunDepthMap, none);
  Add<SpecularOptions>(
      experiment, sinks, out, "specular",
      "The depth map over the specimen's specular weight and shininess (dry to wet bone)",
      &LoadSceneArgs, RunSpecularSweep, [](CLI::App* cmd, SpecularOptions* o) {
        AddNumber(cmd, "--specular", &o->specular, 0, 100, "Specular weights (Blinn-Phong)")
            ->expected(1, -1);
        AddNumber(cmd, "--shininess", &o->shininess, 0, 1e5, "Blinn-Phong exponents")
            ->expected(1, -1);
        AddNumber(cmd, "--object", &o->object, 0, 1000,
                  "The specimen's index in the scene's objects");
      });
  Add<RegistrationExperimentOptions>(
      experiment, sinks, out, "registration",
      "The registration scheme over a rendered sequence (default: built in)", &LoadSequenceArgs,
      RunRegistrationExperiment, [](CLI::App* cmd, RegistrationExperimentOptions* o) {
        AddNumber(cmd, "--frames", &o->frames, 1, 1e7,
                  "Frames of the sequence to use (default: all)");
        AddNumber(cmd, "--template-seed", &o->template_seed, 0, kMaxSeed,
                  "The template case's model: a procedural individual (0)");
        cmd->add_option("--methods", o->methods,
                        "Methods to run (default: all): R R+Cs R+Co R+Cs+Co "
                        "'R+Cs+Co sheared' 'R+Cs+Co any-class'")
            ->expected(1, -1);
        cmd->add_option("--template", o->template_dir,
                        "The template case's model: a folder written by `mscs-twin skull` "
                        "(another individual, a population template)");
        cmd->add_option("--segment-model", o->segment_model,
                        "Cloud B from this segmenter's labels (train-seg) instead of the rendered "
                        "ones");
        AddIcpGradientNeighboursOption(cmd, &o->icp_gradient_neighbours);
        CLI::Option* bag = cmd->add_option(
            "--bag", o->bag,
            "The frames from this bag (.mcap, .bag: `render --bag` of the scene), scored against "
            "its truth topics, instead of rendering them");
        cmd->add_option("--left-topic", o->left_topic, "--bag: the left images' topic")->needs(bag);
        cmd->add_option("--right-topic", o->right_topic, "--bag: the right images' topic")
            ->needs(bag);
      });
  // Fidelity reads skull folders, not a scene.
  auto fo = std::make_shared<FidelityOptions>();
  auto json = std::make_shared<std::filesystem::path>();
  CLI::App* fid = experiment->add_subcommand(
      "fidelity", "The procedural skull against real vaults (folders written by `skull --ct`)");
  fid->add_option("--skulls", fo->skulls, "Skull folders (written by `mscs-twin skull`)")
      ->required()
      ->expected(1, -1);
  fid->add_option("--out", fo->out_dir, "Output folder (CSV, profiles)")->required();
  fid->add_option("--json", *json, "Figures as JSON")->required();
  AddNumber(fid, "--template-seed", &fo->template_seed, 0, kMaxSeed,
            "The procedural skull compared (0)");
  out->push_back({fid, [fo, json, sinks] {
                    io::WriteJsonAtomic(*json, ToJson(RunFidelity(*fo, sinks.log)));
                  }});
  // Segmentation reads a model and a dataset folder, not a scene.
  auto so = std::make_shared<SegmentationExperimentOptions>();
  auto sjson = std::make_shared<std::filesystem::path>();
  CLI::App* seg = experiment->add_subcommand(
      "segmentation", "The segmenter's per-class IoU on a dataset's test split (exact labels)");
  seg->add_option("--model", so->model, "Model file written by train-seg")->required();
  seg->add_option("--data", so->data_dir, "Folder written by `mscs-twin dataset`")->required();
  seg->add_option("--json", *sjson, "Figures as JSON")->required();
  seg->add_option("--split", so->split, "train or test (default)")
      ->check(CLI::IsMember({"train", "test"}));
  AddNumber(seg, "--limit", &so->limit, 1, 1e9, "Images scored (default: all)");
  AddThreadsOption(seg, &so->threads);
  out->push_back({seg, [so, sjson, sinks] {
                    io::WriteJsonAtomic(*sjson, ToJson(RunSegmentationExperiment(*so, sinks.log)));
                  }});
  // Landmarks reads photographs, a dataset folder or a sequence.
  auto lo = std::make_shared<LandmarksOptions>();
  auto ljson = std::make_shared<std::filesystem::path>();
  auto lscene = std::make_shared<SceneArgs>();
  CLI::App* lm = experiment->add_subcommand(
      "landmarks",
      "Bregma and lambda located (`locate`) against photographs' marks or the twin's "
      "exact projections");
  AddImageSources(lm, &lo->truth, &lo->data_dir, &lo->split, &lo->limit);
  lm->add_option("--scene", lscene->scene,
                 "Or a sequence (e.g. scenes/surgical_sequence.yaml): 2D and 3D errors per frame")
      ->check(CLI::ExistingFile);
  lm->add_option("--set", lscene->overrides, "Override a scene key: key.path=value (repeatable)");
  AddNumber(lm, "--frames", &lo->frames, 1, 1e7, "Frames of the sequence (default: all)");
  AddSgbmOptions(lm, &lo->sgbm);
  lm->add_option("--model", lo->model, "Segmenter model (default: assets/locate/model.pt)");
  lm->add_flag("--exact-labels", lo->exact_labels,
               "Dataset only: locate from the rendered labels (the geometry alone)");
  AddNumber(lm, "--working-pixel-um", &lo->working_pixel_um, 0.1, 1000,
            "Images are resampled to this scale before segmenting (µm a pixel, 35)");
  AddThreadsOption(lm, &lo->threads);
  AddNumber(lm, "--figure-mm", &lo->figure_mm, 0, 1000,
            "Also figure.png: the first overlays cropped to this many mm at 25 µm a pixel");
  AddNumber(lm, "--figure-tiles", &lo->figure_tiles, 1, 100, "Overlays in figure.png (3)");
  lm->add_option("--out", lo->out_dir, "Output folder (landmarks.csv, report.md, overlays)")
      ->required();
  lm->add_option("--json", *ljson, "Figures as JSON")->required();
  out->push_back({lm, [lo, ljson, lscene, sinks] {
                    lo->sequence = lscene->scene.has_value();
                    if (!lo->sequence && !lscene->overrides.empty())
                      throw InputError("--set goes with --scene");
                    const LandmarksResult r =
                        lo->sequence
                            ? RunLandmarksOnSequence(LoadSequenceArgs(*lscene), *lo, sinks.log)
                            : RunLandmarksExperiment(*lo, sinks.log);
                    io::WriteJsonAtomic(*ljson, ToJson(r));
                  }});
  // Colour reads photographs or a dataset folder, not a scene.
  auto co = std::make_shared<ColourOptions>();
  auto cjson = std::make_shared<std::filesystem::path>();
  CLI::App* col = experiment->add_subcommand(
      "colour",
      "CIELAB of bone, suture and fur in photographs (a truth CSV) or a dataset's images, "
      "regions laid out from bregma and lambda");
  AddImageSources(col, &co->truth, &co->data_dir, &co->split, &co->limit);
  col->add_option("--fur-points", co->fur_points,
                  "With --truth: a point on the coat per photograph (image,fur_x,fur_y)");
  col->add_option("--reference", co->reference,
                  "Another run's --json (the photographs'): ΔE of each region and the a* spread");
  col->add_option("--out", co->out_dir, "Output folder (colour.csv, regions/ overlays)")
      ->required();
  col->add_option("--json", *cjson, "Figures as JSON")->required();
  out->push_back({col, [co, cjson, sinks] {
                    io::WriteJsonAtomic(*cjson, ToJson(RunColourExperiment(*co, sinks.log)));
                  }});
}

}  // namespace twin::validation::cli
