// `mscs-twin sweep` (run, merge, on Slurm) and `mscs-twin report`.
#include <unistd.h>

#include <cstdlib>
#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/report/report.hpp"
#include "validation/sweep/slurm.hpp"
#include "validation/sweep/sweep.hpp"
#include "validation/sweep/sweep_files.hpp"
#include "validation/sweep/sweep_report.hpp"

namespace twin::validation::cli {
namespace fs = std::filesystem;

void AddSlurmOptions(CLI::App* cmd, bool* on, slurm::SlurmOptions* o) {
  CLI::Option* slurm = cmd->add_flag(
      "--slurm", *on, "Submit a Slurm job array (one task per shard) and a merge job");
  // Without --slurm these would be read by nothing: refused, not ignored (a run would start).
  cmd->add_option("--partition", o->partition, "Slurm partition (default: the cluster's)")
      ->needs(slurm);
  AddNumber(cmd, "--array-size", &o->array_size, 1, 100000, "Slurm array tasks, one shard each (4)")
      ->needs(slurm);
  AddNumber(cmd, "--cpus-per-task", &o->cpus_per_task, 1, 1024, "CPUs per Slurm task (1)")
      ->needs(slurm);
  cmd->add_option("--time", o->time_limit, "Slurm time limit per task (sbatch --time)")
      ->needs(slurm);
  cmd->add_flag("--dry-run", o->dry_run, "With --slurm: write the scripts, submit nothing")
      ->needs(slurm);
}

void AddSweepCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<sweep::SweepArgs>();
  CLI::App* sw = app.add_subcommand(
      "sweep", "Sweep rig and scene parameters over a grid; each cell runs the experiments");
  sw->add_option("--config", a->run.config, "Sweep YAML (scenes/sweep_baseline_angle.yaml)");
  sw->add_option("--out", a->run.out_dir, "Output folder (a record per cell; resumable)");
  AddNumber(sw, "--jobs", &a->run.jobs, 1, 1024, "Cells run at once, each in its own process (1)");
  AddThreadsOption(sw, &a->run.threads, "Threads per cell, 0 = cores / jobs");
  sw->add_option("--shard", a->shard, "i/n: run the cells whose index is i modulo n");
  sw->add_flag("--retry-failed", a->run.retry_failed, "Run failed cells again");
  AddSlurmOptions(sw, &a->slurm, &a->slurm_options);
  // merge
  auto dirs = std::make_shared<std::vector<fs::path>>();
  auto merged = std::make_shared<fs::path>();
  auto without_timings = std::make_shared<bool>(false);
  CLI::App* merge =
      sw->add_subcommand("merge", "Join sweep folders (shards) into results.csv/json");
  merge->add_option("dirs", *dirs, "Sweep folders")->required()->expected(1, -1);
  merge->add_option("--out", *merged, "Output folder")->required();
  merge->add_flag("--without-timings", *without_timings,
                  "Leave out the clock's columns (cell time, frames/s): bytes depend on the "
                  "parameters only");
  out->push_back({merge, [dirs, merged, without_timings, sinks] {
                    sweep::MergeSweep(*dirs, *merged, !*without_timings, sinks.log);
                  }});
  // cell (run by the sweep for each cell; hidden)
  struct CellArgs {
    fs::path config, out;
    std::string hash;
    int threads = 0;
  };
  auto c = std::make_shared<CellArgs>();
  CLI::App* cell = sw->add_subcommand("cell", "One cell (the sweep runs it)");
  cell->group("");  // hidden from --help
  cell->add_option("--config", c->config)->required();
  cell->add_option("--out", c->out)->required();
  cell->add_option("--cell", c->hash)->required();
  AddThreadsOption(cell, &c->threads, "Threads of the cell");
  out->push_back({cell, [c, sinks] {
                    if (sweep::RunCellCommand(c->config, c->out, c->hash, c->threads, sinks.log))
                      std::exit(1);
                  }});
  out->push_back({sw, [a, sinks] {
                    a->run.progress_bar = isatty(2) != 0;
                    sweep::RunSweepCommand(*a, sinks.log);
                  }});
  // report
  auto in = std::make_shared<fs::path>();
  auto report_dir = std::make_shared<fs::path>();
  CLI::App* rep = app.add_subcommand(
      "report", "Markdown report with gnuplot figures of an experiment or sweep folder");
  rep->add_option("dir", *in, "Experiment output folder (--out) or sweep folder")->required();
  rep->add_option("--out", *report_dir, "Report folder (report.md, figures)")->required();
  out->push_back({rep, [in, report_dir, sinks] {
                    if (fs::is_regular_file(*in / "sweep.json")) {
                      sweep::WriteSweepReport(*in, *report_dir, sinks.log);
                    } else {
                      report::WriteExperimentReport(*in, *report_dir, sinks.log);
                    }
                  }});
}

}  // namespace twin::validation::cli
