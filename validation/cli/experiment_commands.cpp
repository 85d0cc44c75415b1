// `mscs-twin experiment NAME`: the paper's experiments, each a subcommand with only the flags it
// reads; the typed result is written as JSON.
#include <functional>

#include "fmt/format.h"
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

// Removes what a folder holds (files and subfolders), keeping the folder.
void ClearFolder(const std::filesystem::path& dir) {
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    std::error_code ec;
    std::filesystem::remove_all(e.path(), ec);
    if (ec)
      throw InputError(
          fmt::format("cannot remove '{}' for --overwrite: {}", e.path().string(), ec.message()));
  }
}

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
                    if (!a->overwrite &&
                        std::filesystem::exists(a->options.out_dir / "result.json"))
                      throw InputError(fmt::format(
                          "'{}' holds an experiment's results (result.json): --overwrite "
                          "replaces them",
                          a->options.out_dir.string()));
                    const sim::Scene scene = load(a->scene, std::nullopt);
                    for (const std::string& w : scene.warnings) sinks.log("warning: " + w);
                    // --overwrite of an experiment's folder (it has result.json): its files go
                    // first, or a shorter run would leave a longer one's (frames, estimates)
                    // beside its own. Only once the scene and options have been accepted.
                    if (a->overwrite && std::filesystem::exists(a->options.out_dir / "result.json"))
                      ClearFolder(a->options.out_dir);
                    const nlohmann::json result = ToJson(run(scene, a->options, sinks.log));
                    io::WriteJsonAtomic(a->json, result);
                    // Beside the plots too, for `mscs-twin report`.
                    io::WriteJsonAtomic(a->options.out_dir / "result.json", result);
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
  cmd->add_option("--limit", *limit, "Images used, the first in order (default: all)")
      ->check(InRange(1, 1e9));
}

}  // namespace

void AddExperimentCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* experiment = app.add_subcommand("experiment", "The paper's experiments on the twin");
  experiment->require_subcommand(1);
  const std::function<void(CLI::App*, ExperimentOptions*)> captures = [](CLI::App* cmd,
                                                                         ExperimentOptions* o) {
    cmd->add_option("--captures", o->captures, "Noisy captures per step")->check(InRange(1, 1000));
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
        cmd->add_option("--specular", o->specular, "Specular weights (Blinn-Phong)")
            ->check(InRange(0, 100))
            ->expected(1, -1);
        cmd->add_option("--shininess", o->shininess, "Blinn-Phong exponents")
            ->check(InRange(0, 1e5))
            ->expected(1, -1);
        cmd->add_option("--object", o->object, "The specimen's index in the scene's objects")
            ->check(InRange(0, 1000));
      });
  Add<RegistrationExperimentOptions>(
      experiment, sinks, out, "registration",
      "The registration scheme over a rendered sequence (default: built in)", &LoadSequenceArgs,
      RunRegistrationExperiment, [](CLI::App* cmd, RegistrationExperimentOptions* o) {
        cmd->add_option("--frames", o->frames, "Frames of the sequence to use (default: all)")
            ->check(InRange(1, 1e7));
        cmd->add_option("--template-seed", o->template_seed,
                        "The template case's model: a procedural individual (0)")
            ->check(InRange(0, kMaxSeed));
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
        cmd->add_option("--icp-gradient-neighbours", o->icp_gradient_neighbours,
                        "Colour gradients of the ICP target from this many nearest points (0: "
                        "16, -1: all within the normal radius)")
            ->check(InRange(-1, 1e6));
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
  fid->add_option("--template-seed", fo->template_seed, "The procedural skull compared (0)")
      ->check(InRange(0, kMaxSeed));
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
  seg->add_option("--limit", so->limit, "Images scored (default: all)")->check(InRange(1, 1e9));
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
  lm->add_option("--frames", lo->frames, "Frames of the sequence (default: all)")
      ->check(InRange(1, 1e7));
  AddSgbmOptions(lm, &lo->sgbm);
  lm->add_option("--model", lo->model, "Segmenter model (default: assets/locate/model.pt)");
  lm->add_flag("--exact-labels", lo->exact_labels,
               "Dataset only: locate from the rendered labels (the geometry alone)");
  lm->add_option("--working-pixel-um", lo->working_pixel_um,
                 "Images are resampled to this scale before segmenting (µm a pixel, 35)")
      ->check(InRange(0.1, 1000));
  AddThreadsOption(lm, &lo->threads);
  lm->add_option("--figure-mm", lo->figure_mm,
                 "Also figure.png: the first overlays cropped to this many mm at 25 µm a pixel")
      ->check(InRange(0, 1000));
  lm->add_option("--figure-tiles", lo->figure_tiles, "Overlays in figure.png (3)")
      ->check(InRange(1, 100));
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
