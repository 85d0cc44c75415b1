// `mscs-twin dataset`: the command's options; the work is validation/dataset/dataset_files.
#include <unistd.h>

#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/dataset/dataset_files.hpp"
#include "validation/sweep/slurm.hpp"

namespace twin::validation::cli {

void AddDatasetCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<DatasetArgs>();
  CLI::App* cmd = app.add_subcommand(
      "dataset", "Synthetic segmentation data with exact labels (keras image-segmentation layout)");
  cmd->add_option("--config", a->config, "Dataset YAML (scenes/dataset.yaml)")
      ->required()
      ->check(CLI::ExistingFile);
  AddNumber(cmd, "--count", &a->count, 1, 1e7, "Samples over all shards")->required();
  cmd->add_option("--out", a->out_dir, "Output folder")->required();
  cmd->add_option("--shard", a->shard, "i/n: make the samples whose index is i modulo n");
  cmd->add_flag("--resume", a->resume, "Keep the samples an interrupted run finished");
  AddThreadsOption(cmd, &a->threads);
  auto slurm_on = std::make_shared<bool>(false);
  auto so = std::make_shared<slurm::SlurmOptions>();
  AddSlurmOptions(cmd, slurm_on.get(), so.get());
  out->push_back({cmd, [a, sinks, slurm_on, so] {
                    if (*slurm_on) {
                      SubmitDatasetSlurm(*a, *so, sinks.log);
                      return;
                    }
                    a->progress_bar = ::isatty(STDERR_FILENO) != 0;
                    RunDataset(*a, sinks.log);
                  }});
}

}  // namespace twin::validation::cli
