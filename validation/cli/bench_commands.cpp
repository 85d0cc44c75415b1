// `mscs-twin bench render|reconstruct|register`: benchmarks that print and record figures.
#include <cstdlib>

#include "validation/assets.hpp"
#include "validation/bench/bench.hpp"
#include "validation/bench/register_table.hpp"
#include "validation/cli/cli.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/render/render_files.hpp"

namespace twin::validation::cli {
namespace {

// One benchmark subcommand: the scene (loaded by `load`), --json, --repeats (default
// `repeats`) and --threads when `threads`; the options are checked before the scene is loaded.
// `threads` also adds --backend and --gl-context (the render benchmark's).
void AddBench(CLI::App* bench, const Sinks& sinks, Commands* out, const char* name,
              const char* what, int repeats, bool threads,
              sim::Scene (*load)(const SceneArgs&, std::optional<int>),
              void (*run)(const sim::Scene&, const BenchOptions&, const Log&)) {
  struct BenchCli {
    SceneArgs scene;
    BenchOptions options;
    std::optional<std::string> backend, gl_context;
  };
  auto a = std::make_shared<BenchCli>();
  a->options.repeats = repeats;
  CLI::App* cmd = bench->add_subcommand(name, what);
  AddSceneOptions(cmd, &a->scene, false);
  cmd->add_option("--json", a->options.json, "Write the figures here")->required();
  AddNumber(cmd, "--repeats", &a->options.repeats, 1, 10000, "Timed repetitions");
  if (threads) {
    AddThreadsOption(cmd, &a->options.threads);
    AddBackendOptions(cmd, &a->backend, &a->gl_context);
  }
  out->push_back({cmd, [a, sinks, load, run] {
                    a->options.Check();
                    run(load(WithBackend(a->scene, a->backend, a->gl_context), std::nullopt),
                        a->options, sinks.print);
                  }});
}

}  // namespace

void AddBenchCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* bench = app.add_subcommand("bench", "Benchmarks that print and record figures");
  bench->require_subcommand(1);
  AddBench(bench, sinks, out, "render",
           "Stereo pairs per second vs the backend's bare primary visibility", 15, true,
           &LoadSceneArgs, &RunBenchRender);
  AddBench(bench, sinks, out, "reconstruct", "Reconstruction fps vs bare SGBM", 21, false,
           &LoadSceneArgs, &RunBenchReconstruct);
  AddBench(bench, sinks, out, "register", "Registration time per frame (RANSAC + colored ICP)", 15,
           false, &LoadSequenceArgs, &RunBenchRegister);
  struct BagCli {
    SceneArgs scene;
    BagBenchOptions options;
  };
  auto bg = std::make_shared<BagCli>();
  CLI::App* bc = bench->add_subcommand(
      "bag",
      "A sequence to MCAP and ROS 1 bags from memory vs writing its PNGs; bag vs folder size");
  AddSceneOptions(bc, &bg->scene, false);
  bc->add_option("--json", bg->options.json, "Write the figures here")->required();
  AddNumber(bc, "--frames", &bg->options.frames, 1, 100000,
            "Frames (default: the scene's; the built-in "
            "sequence has 105)");
  out->push_back({bc, [bg, sinks] {
                    RunBenchBag(LoadSequenceArgs(bg->scene, std::nullopt), bg->options,
                                sinks.print);
                  }});
  // A real pair with ground truth, no scene.
  auto p = std::make_shared<StereoPairOptions>();
  p->sgbm.min_disparity = 0;
  p->sgbm.num_disparities = 256;
  p->sgbm.block_size = 5;
  CLI::App* sp = bench->add_subcommand(
      "stereo-pair", "Disparity on a real pair with ground truth (Aloe) vs bare SGBM");
  sp->add_option("--left", p->left, "Left image (default: assets/stereo_aloe/aloeL.jpg)");
  sp->add_option("--right", p->right, "Right image");
  sp->add_option("--truth", p->truth, "Ground-truth disparity, 8-bit, 0 = unknown");
  AddNumber(sp, "--truth-scale", &p->truth_scale, 1e-6, 1e6, "Ground truth = value / scale (1)");
  sp->add_option("--json", p->json, "Write the figures here")->required();
  AddNumber(sp, "--repeats", &p->repeats, 1, 10000, "Timed repetitions (5)");
  AddSgbmOptions(sp, &p->sgbm);
  out->push_back({sp, [p, sinks] { RunBenchStereoPair(*p, sinks.print); }});
  // The segmenter's needs a model beside the usual flags.
  struct SegmentCli {
    SceneArgs scene;
    BenchOptions options;
    std::filesystem::path model = DefaultAsset("assets/segmenter/model.pt");
  };
  auto s = std::make_shared<SegmentCli>();
  s->options.repeats = 15;
  CLI::App* cmd =
      bench->add_subcommand("segment", "Segmenter ms per frame, and the whole chain per frame");
  AddSceneOptions(cmd, &s->scene, false);
  cmd->add_option("--json", s->options.json, "Write the figures here")->required();
  AddNumber(cmd, "--repeats", &s->options.repeats, 1, 10000, "Timed repetitions");
  AddThreadsOption(cmd, &s->options.threads);
  cmd->add_option("--model", s->model, "Model file (default: assets/segmenter/model.pt)");
  out->push_back({cmd, [s, sinks] {
                    s->options.Check();
                    RunBenchSegment(LoadSequenceArgs(s->scene), s->model, s->options, sinks.print);
                  }});
  auto lb = std::make_shared<LocateBenchOptions>();
  CLI::App* lc = bench->add_subcommand(
      "locate", "locate's ms per one-megapixel photograph, against the segmenter's pass alone");
  lc->add_option("--image", lb->image,
                 "Photograph (default: assets/real_skull_photos/IMG_3014.png)");
  AddNumber(lc, "--pixel-um", &lb->pixel_um, 0.1, 1000,
            "Its scale at the skull, µm per pixel (25.55)");
  AddNumber(lc, "--size", &lb->size_px, 16, 16384, "Resized to this many pixels square (1024)");
  lc->add_option("--model", lb->model, "Model file (default: assets/locate/model.pt)");
  lc->add_option("--json", lb->json, "Write the figures here")->required();
  AddNumber(lc, "--repeats", &lb->repeats, 1, 10000, "Timed repetitions (15)");
  AddThreadsOption(lc, &lb->threads);
  out->push_back({lc, [lb, sinks] { RunBenchLocate(*lb, sinks.print); }});
  auto sb = std::make_shared<StartupBenchOptions>();
  CLI::App* su = bench->add_subcommand(
      "startup", "A command's start-up against a bare process's, and what segmenting adds");
  su->add_option("--model", sb->model, "Model file (default: assets/segmenter/model.pt)");
  su->add_option("--json", sb->json, "Write the figures here")->required();
  AddNumber(su, "--repeats", &sb->repeats, 1, 10000, "Timed repetitions (21)");
  out->push_back({su, [sb, sinks] { RunBenchStartup(*sb, sinks.print); }});
  // register on shapes, scales, colours, noise and overlap: right, ambiguous, refused or wrong.
  auto rt = std::make_shared<TableOptions>();
  auto shapes = std::make_shared<std::vector<std::string>>();
  CLI::App* tb = bench->add_subcommand(
      "register-table",
      "register's defaults over random shapes, scales, colours, noise and overlap: never a wrong "
      "pose marked right");
  AddNumber(tb, "--cases", &rt->cases, 1, 100000, "Random cases (200)");
  AddNumber(tb, "--seed", &rt->seed, 0, kMaxSeed,
            "Seed of the cases (1000; the tests use seeds below 1000)");
  AddNumber(tb, "--case", &rt->only_case, 1, 100000,
            "Run only this case of the draws (a JSON row's \"case\")");
  AddNumber(tb, "--points", &rt->points, 100, 1000000,
            "Points of the model and of the target (20000)");
  tb->add_option("--shapes", *shapes,
                 "Shapes to draw from (all): skull, ct-skull, dome-plate, sphere, plane, box")
      ->check(CLI::IsMember({"skull", "ct-skull", "dome-plate", "sphere", "plane", "box"}));
  tb->add_option("--json", rt->json, "Write the cases and counts here")->required();
  auto tb_threads = std::make_shared<int>(0);
  AddThreadsOption(tb, tb_threads.get());
  out->push_back({tb, [rt, shapes, tb_threads, sinks] {
                    if (!RunRegisterTableCommand(*rt, *shapes, *tb_threads, sinks.log, sinks.print))
                      std::exit(1);
                  }});
}

}  // namespace twin::validation::cli
