// `mscs-twin ci --suite FILE`: a lab's commands on rendered scenarios, scored, with JUnit XML and a
// Markdown summary; exit status 1 when a threshold fails or a command does.
#include <cstdlib>
#include <memory>

#include "validation/ci/ci_runner.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation::cli {
namespace fs = std::filesystem;

void AddCiCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  struct Args {
    fs::path suite;
    CiOptions o;
  };
  auto a = std::make_shared<Args>();
  CLI::App* cmd = app.add_subcommand(
      "ci", "Run a suite of scenarios through a lab's commands; score; JUnit and Markdown reports");
  cmd->add_option("--suite", a->suite, "The suite YAML (e.g. scenes/ci_suite.yaml)")->required();
  cmd->add_option("--out", a->o.out_dir, "Per-scenario outputs (default: out/ci)");
  cmd->add_option("--junit", a->o.junit, "Write JUnit XML here");
  cmd->add_option("--markdown", a->o.markdown, "Write a Markdown summary table here");
  cmd->add_option("--cache", a->o.cache_dir, "Rendered scenarios (default: the suite's cache_dir)");
  cmd->add_option("--only", a->o.only, "Run only these scenarios");
  out->push_back({cmd, [a, sinks] {
                    if (!RunCiCommand(a->suite, a->o, sinks.log, sinks.print)) std::exit(1);
                  }});
}

}  // namespace twin::validation::cli
