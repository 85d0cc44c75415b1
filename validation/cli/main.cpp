// mscs-twin: the command-line program. Bad input ends in one line on stderr and exit code 2
// (validation/program).
#include <iostream>

#include "pipeline/segmentation/segmenter.hpp"
#include "validation/cli/cli.hpp"

namespace cli = twin::validation::cli;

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
  cli::AddBagCommand(app, sinks, &commands);
  cli::AddViewCommand(app, sinks, &commands);
  return twin::validation::program::Run(app, commands, argc, argv);
}
