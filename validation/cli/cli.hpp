// The command-line program's parts: each command group adds its subcommands to the app and a
// runner per subcommand; main parses and runs the one that was chosen (validation/program). Flags
// live on the subcommand that reads them, so a flag the chosen command does not read is an error
// (pbrt's unused-parameter rule), not silently ignored.
#pragma once

#include <CLI/CLI.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/stereo/disparity.hpp"
#include "validation/program/program.hpp"
#include "validation/scene_args.hpp"
#include "validation/sweep/slurm.hpp"
#include "validation/threads.hpp"

namespace twin::pipeline {
struct RegistrationOptions;
}  // namespace twin::pipeline

namespace twin::validation::cli {

using program::AddNumber;
using program::Command;
using program::Commands;
using program::kMaxSeed;
using program::OverPreset;
using program::Sinks;

void AddRenderCommands(CLI::App& app, const Sinks& sinks, Commands* out);      // render
void AddPipelineCommands(CLI::App& app, const Sinks& sinks, Commands* out);    // disparity, ...
void AddRegisterCommand(CLI::App& app, const Sinks& sinks, Commands* out);     // register
void AddSkullCommand(CLI::App& app, const Sinks& sinks, Commands* out);        // skull
void AddExperimentCommands(CLI::App& app, const Sinks& sinks, Commands* out);  // experiment ...
void AddBenchCommands(CLI::App& app, const Sinks& sinks, Commands* out);       // bench ...
void AddDatasetCommand(CLI::App& app, const Sinks& sinks, Commands* out);      // dataset
void AddSegmentCommands(CLI::App& app, const Sinks& sinks, Commands* out);     // train-seg, segment
void AddScoreCommands(CLI::App& app, const Sinks& sinks, Commands* out);       // score ...
void AddCiCommand(CLI::App& app, const Sinks& sinks, Commands* out);           // ci
void AddSweepCommands(CLI::App& app, const Sinks& sinks, Commands* out);       // sweep, report
void AddBagCommand(CLI::App& app, const Sinks& sinks, Commands* out);          // bag
// view (VTK rendering: in the library twin_view, which only the program links).
void AddViewCommand(CLI::App& app, const Sinks& sinks, Commands* out);

// Shared flags.
void AddSceneOptions(CLI::App* cmd, SceneArgs* a, bool positional);
// --slurm, --partition, --array-size, --cpus-per-task, --time, --dry-run.
void AddSlurmOptions(CLI::App* cmd, bool* on, slurm::SlurmOptions* o);
void AddSgbmOptions(CLI::App* cmd, pipeline::SgbmOptions* o);
// --backend and --gl-context (render, bench render; defined in render_command.cpp).
void AddBackendOptions(CLI::App* cmd, std::optional<std::string>* backend,
                       std::optional<std::string>* gl_context);

// --icp-gradient-neighbours (register, experiment registration): ModelOptions'
// icp_gradient_neighbours, 0 derived (16), -1 all.
CLI::Option* AddIcpGradientNeighboursOption(CLI::App* cmd, int* neighbours);
// The registration's flags (register --help) over a method preset; --nominal-rotation-deg's
// angles go to `nominal_rotation_deg` (extrinsic x, y, z), turned into the constraint later.
void AddRegistrationOptions(CLI::App* cmd, OverPreset<pipeline::RegistrationOptions>* p,
                            std::vector<double>* nominal_rotation_deg);
// `register`'s flags as on its command line ("--method", "R", "--ransac-iterations", "2000",
// "--constrain", ...) to the options it runs with (the preset, then the flags given, then the
// orientation constraint's nominal rotation). Throws InputError: one line naming the flag. Also
// the Python package's (validation/python), so both run with the same options and checks.
pipeline::RegistrationOptions RegistrationOptionsFromFlags(const std::vector<std::string>& flags);
// --threads N, every command's one binder: 0 (all cores) to sim::kMaxThreads, refused outside
// at parse time. Results do not depend on it (tests/test_determinism.cpp). A scene command
// passes it to the scene reader as render.threads (LoadSceneArgs), not recorded in run
// files; LimitThreads (validation/threads.hpp) sets the limit for the rest of the process.
inline constexpr const char* kThreadsHelp = "Threads, 0 = all cores";
void AddThreadsOption(CLI::App* cmd, int* threads, const char* help = kThreadsHelp);
void AddThreadsOption(CLI::App* cmd, std::optional<int>* threads, const char* help = kThreadsHelp);

}  // namespace twin::validation::cli
