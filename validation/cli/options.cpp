#include <tbb/global_control.h>

#include <memory>
#include <opencv2/core/utility.hpp>

#include "sim/scene.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation::cli {

void AddThreadsOption(CLI::App* cmd, int* threads, const char* help) {
  cmd->add_option("--threads", *threads, help)->check(CLI::Range(0, sim::kMaxThreads));
}

void AddThreadsOption(CLI::App* cmd, std::optional<int>* threads, const char* help) {
  cmd->add_option("--threads", *threads, help)->check(CLI::Range(0, sim::kMaxThreads));
}

void LimitThreads(int threads) {
  if (threads <= 0) return;
  cv::setNumThreads(threads);
  static std::unique_ptr<tbb::global_control> limit;
  limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                static_cast<size_t>(threads));
}

void AddSceneOptions(CLI::App* cmd, SceneArgs* a, bool positional) {
  auto opt = positional ? cmd->add_option("scene", a->scene, "Scene YAML (default: built in)")
                        : cmd->add_option("--scene", a->scene, "Scene YAML (default: built in)");
  opt->check(CLI::ExistingFile);
  cmd->add_option("--set", a->overrides, "Override a scene key: key.path=value (repeatable)");
}

void AddSgbmOptions(CLI::App* cmd, pipeline::SgbmOptions* o) {
  cmd->add_option("--min-disparity", o->min_disparity,
                  "Smallest disparity searched (px, may be negative)");
  cmd->add_option("--num-disparities", o->num_disparities, "Disparity range (px, multiple of 16)");
  cmd->add_option("--block-size", o->block_size, "SGBM block size (odd)");
  cmd->add_option("--p1", o->p1, "SGBM P1 (0: 8 block^2)");
  cmd->add_option("--p2", o->p2, "SGBM P2 (0: 32 block^2)");
  cmd->add_option("--uniqueness", o->uniqueness_ratio, "SGBM uniqueness ratio (%)");
  cmd->add_option("--speckle-window", o->speckle_window, "Speckle filter window (px, 0: off)");
  cmd->add_option("--speckle-range", o->speckle_range, "Speckle filter range");
  cmd->add_option("--disp12-max-diff", o->disp12_max_diff, "Left-right check (px, <0: off)");
  cmd->add_option("--sgbm-mode", o->mode, "sgbm, 3way, hh or hh4");
  cmd->add_option("--highpass", o->highpass_sigma_px,
                  "Subtract each view's Gaussian blur of this sigma before matching (px, 0: off)");
  cmd->add_flag("!--no-refine", o->refine, "Skip the sub-pixel refinement after SGBM");
  cmd->add_flag("--refine-offset", o->refine_offset,
                "Fit a brightness offset per refinement window (sheen that moves between views)");
  cmd->add_option("--consistency", o->consistency_max_dn,
                  "Invalidate pixels whose views differ after matching by more than this mean "
                  "(grey levels, over a Gaussian of --consistency-sigma; 0: off)");
  cmd->add_option("--consistency-sigma", o->consistency_sigma_px,
                  "The consistency check's Gaussian (px)");
  cmd->add_flag("--fill", o->fill_invalid,
                "Dense output: fill invalid pixels along rows with the farther neighbour's "
                "disparity");
  cmd->add_flag("--full-width", o->full_width,
                "Match the border columns SGBM leaves out (the left min+num disparities, the right "
                "-min) by widening both views with their edge column");
}

}  // namespace twin::validation::cli
