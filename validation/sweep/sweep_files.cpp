#include "validation/sweep/sweep_files.hpp"

#include <algorithm>
#include <filesystem>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::validation::sweep {
namespace fs = std::filesystem;

void RunSweepCommand(const SweepArgs& a, const Log& log) {
  SweepOptions o = a.run;
  if (o.config.empty()) throw InputError("sweep: --config is required");
  if (o.out_dir.empty()) throw InputError("sweep: --out is required");
  if (!a.shard.empty()) ParseShard(a.shard, &o.shard, &o.shards);
  o.self = slurm::SelfPath();
  if (a.slurm) {
    if (!a.shard.empty()) throw InputError("sweep: --slurm makes its own shards; drop --shard");
    // Everything a task needs is checked here, before anything is submitted.
    slurm::CheckSlurmOptions(a.slurm_options);
    const SweepConfig c = LoadSweepConfig(o.config);
    const std::vector<Cell> cells = ExpandCells(c);
    CheckCells(c, cells);
    // The tasks write onto the same (shared) disk: every cell still to run (none done by an
    // earlier submission's tasks, in its shards) must fit before any is submitted.
    std::vector<fs::path> shards;
    if (fs::is_directory(o.out_dir / "shards")) {
      for (const fs::directory_entry& shard : fs::directory_iterator(o.out_dir / "shards"))
        shards.push_back(shard.path());
    }
    std::vector<Cell> todo;
    for (const Cell& cell : cells) {
      if (std::none_of(shards.begin(), shards.end(),
                       [&](const fs::path& shard) { return CellDoneIn(shard, cell); }))
        todo.push_back(cell);
    }
    CheckSweepDisk(c, todo, o.out_dir);
    slurm::SlurmJob j;
    j.name = "mscs-sweep";
    const fs::path out = fs::absolute(o.out_dir);
    j.dir = out / "slurm";
    j.options = a.slurm_options;
    j.task_command = {o.self.string(), "sweep",
                      "--config",      fs::absolute(o.config).string(),
                      "--out",         (out / "shards" / "{task}").string(),
                      "--shard",       "{task}/{tasks}",
                      "--jobs",        "1",
                      "--threads",     "{cpus}"};
    if (o.retry_failed) j.task_command.push_back("--retry-failed");
    j.merge_command = {o.self.string(), "sweep", "merge"};
    for (int i = 0; i < j.options.array_size; ++i)
      j.merge_command.push_back((out / "shards" / std::to_string(i)).string());
    j.merge_command.insert(j.merge_command.end(), {"--out", out.string()});
    slurm::SubmitSlurm(j, log);
    return;
  }
  const int failed = RunSweep(o, log);
  if (failed > 0)
    log(
        fmt::format("sweep: {} cell(s) failed; their records hold the errors, and "
                    "--retry-failed runs them again",
                    failed));
}

}  // namespace twin::validation::sweep
