// mscs-twin: the command-line program. Bad input ends in one line on stderr and exit code 2.
#include <CLI/CLI.hpp>
#include <iostream>

#include "pipeline/io/errors.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/cli/cli.hpp"

namespace cli = twin::validation::cli;

namespace {

// CLI11 says only "A subcommand is required" when a command group gets a name it does not know:
// name the word and the choices instead.
std::string SubcommandError(CLI::App& app, int argc, char** argv) {
  CLI::App* group = &app;
  std::string path;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg.rfind("-", 0) == 0) break;
    CLI::App* sub = nullptr;
    for (CLI::App* c : group->get_subcommands({})) {
      if (c->get_name() == arg) sub = c;
    }
    if (sub == nullptr) {
      std::string choices;
      for (const CLI::App* c : group->get_subcommands({}))
        choices += (choices.empty() ? "" : ", ") + c->get_name();
      return (path.empty() ? "" : path + ": ") + "unknown command '" + arg + "' (" + choices + ")";
    }
    path += (path.empty() ? "" : " ") + arg;
    group = sub;
  }
  std::string choices;
  for (const CLI::App* c : group->get_subcommands({}))
    choices += (choices.empty() ? "" : ", ") + c->get_name();
  return (path.empty() ? "" : path + ": ") + "a command is required (" + choices + ")";
}

}  // namespace

int main(int argc, char** argv) {
  twin::pipeline::KeepFreedMemoryForTorch();  // the segmenter's speed (segmenter.hpp)
  CLI::App app{"mscs-twin: a digital twin of a microscopic stereo camera system"};
  app.require_subcommand(1);
  const cli::Sinks sinks{[](const std::string& line) { std::cerr << line << std::endl; },
                         [](const std::string& line) { std::cout << line << std::endl; }};
  cli::Commands commands;
  cli::AddRenderCommands(app, sinks, &commands);
  cli::AddPipelineCommands(app, sinks, &commands);
  cli::AddRegisterCommand(app, sinks, &commands);
  cli::AddSkullCommand(app, sinks, &commands);
  cli::AddExperimentCommands(app, sinks, &commands);
  cli::AddBenchCommands(app, sinks, &commands);
  cli::AddDatasetCommand(app, sinks, &commands);
  cli::AddSegmentCommands(app, sinks, &commands);
  cli::AddScoreCommands(app, sinks, &commands);
  cli::AddCiCommand(app, sinks, &commands);
  cli::AddSweepCommands(app, sinks, &commands);
  cli::AddViewCommand(app, sinks, &commands);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    const std::string what = e.what();
    std::cerr << "mscs-twin: error: "
              << (what == "A subcommand is required" ? SubcommandError(app, argc, argv) : what)
              << "\n";
    return 2;
  }
  try {
    for (const cli::Command& c : commands) {
      if (c.app->parsed()) {
        c.run();
        return 0;
      }
    }
    std::cerr << "mscs-twin: error: no command run\n";
    return 2;
  } catch (const twin::InputError& e) {
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "mscs-twin: internal error: " << e.what() << "\n";
    return 1;
  }
}
