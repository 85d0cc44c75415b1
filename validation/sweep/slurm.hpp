// Slurm job arrays for long work (sweeps, datasets): one array task per shard and a job that
// joins the shards once every task has succeeded (--dependency=afterok).
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "validation/log.hpp"

namespace twin::validation::slurm {

struct SlurmOptions {
  std::string partition;  // empty: the cluster's default
  int array_size = 4;     // tasks (shards)
  int cpus_per_task = 1;
  std::string time_limit;  // sbatch --time, empty: the partition's default
  bool dry_run = false;    // write the scripts, submit nothing
};

struct SlurmJob {
  std::string name;           // job name
  std::filesystem::path dir;  // scripts and the tasks' logs go here (created)
  // The array task's command; "{task}" becomes $SLURM_ARRAY_TASK_ID, "{tasks}" the array size
  // and "{cpus}" the CPUs per task.
  std::vector<std::string> task_command;
  std::vector<std::string> merge_command;  // run once after every task succeeded
  SlurmOptions options;
};

// Throws InputError naming the option, or when sbatch is not on PATH (unless dry_run): callers
// check before they write anything.
void CheckSlurmOptions(const SlurmOptions& o);

// Writes DIR/array.sbatch and DIR/merge.sbatch and, unless dry_run, submits both with sbatch
// (the merge depending on the array); logs the job ids or, dry, the commands to submit them.
// Throws InputError when sbatch is missing or refuses a script (its message included).
void SubmitSlurm(const SlurmJob& job, const Log& log);

// The path of this running program (/proc/self/exe), for commands that run it again.
std::filesystem::path SelfPath();

// A word quoted for bash (single quotes; a quote inside becomes '\'').
std::string ShellQuote(const std::string& word);

}  // namespace twin::validation::slurm
