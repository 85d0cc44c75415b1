// `mscs-twin bench render|reconstruct|register`: benchmarks that print and record figures.
#include "validation/bench/bench.hpp"
#include "validation/cli/cli.hpp"
#include "validation/experiments/registration.hpp"

namespace twin::validation::cli {
namespace {

struct BenchCli {
  SceneArgs scene;
  BenchOptions options;
};

std::shared_ptr<BenchCli> AddBench(CLI::App* bench, const char* name, const char* what, int repeats,
                                   bool threads, CLI::App** cmd) {
  auto a = std::make_shared<BenchCli>();
  a->options.repeats = repeats;
  *cmd = bench->add_subcommand(name, what);
  AddSceneOptions(*cmd, &a->scene, false);
  (*cmd)->add_option("--json", a->options.json, "Write the figures here")->required();
  (*cmd)->add_option("--repeats", a->options.repeats, "Timed repetitions");
  if (threads) (*cmd)->add_option("--threads", a->options.threads, "Worker threads, 0 = all");
  return a;
}

}  // namespace

void AddBenchCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  CLI::App* bench = app.add_subcommand("bench", "Benchmarks that print and record figures");
  bench->require_subcommand(1);
  CLI::App* cmd = nullptr;
  auto r = AddBench(bench, "render", "Stereo pairs per second vs bare Embree rays", 15, true, &cmd);
  out->push_back({cmd, [r, sinks] {
                    r->options.Check();
                    RunBenchRender(LoadSceneArgs(r->scene), r->options, sinks.print);
                  }});
  auto c = AddBench(bench, "reconstruct", "Reconstruction fps vs bare SGBM", 21, false, &cmd);
  out->push_back({cmd, [c, sinks] {
                    c->options.Check();
                    RunBenchReconstruct(LoadSceneArgs(c->scene), c->options, sinks.print);
                  }});
  auto g = AddBench(bench, "register", "Registration time per frame (RANSAC + colored ICP)", 15,
                    false, &cmd);
  out->push_back({cmd, [g, sinks] {
                    g->options.Check();
                    RunBenchRegister(LoadSequenceArgs(g->scene), g->options, sinks.print);
                  }});
}

}  // namespace twin::validation::cli
