// `mscs-twin sweep`'s work: the cells of a sweep run here, or submitted to Slurm as a job array
// (one task a shard) and a merge job. The command line (validation/cli/sweep_commands.cpp)
// parses into SweepArgs and calls RunSweepCommand.
#pragma once

#include <string>

#include "validation/log.hpp"
#include "validation/sweep/slurm.hpp"
#include "validation/sweep/sweep.hpp"

namespace twin::validation::sweep {

struct SweepArgs {
  SweepOptions run;
  std::string shard;  // "i/n", or empty: every cell
  bool slurm = false;
  slurm::SlurmOptions slurm_options;
};

// Throws InputError for a missing --config or --out, a bad --shard, --shard with --slurm, and
// (before anything is submitted) bad Slurm options, cells or a disk too small for the cells to
// run. Logs how many cells failed (their records hold the errors).
void RunSweepCommand(const SweepArgs& a, const Log& log);

}  // namespace twin::validation::sweep
