#include <cmath>
#include <cstdlib>
#include <memory>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/scene.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation::cli {

CLI::Validator InRange(double min, double max) {
  const std::string range = fmt::format("[{}, {}]", min, max);
  return CLI::Validator(
      [min, max, range](std::string& value) -> std::string {
        const char* begin = value.c_str();
        char* end = nullptr;
        const double v = std::strtod(begin, &end);
        if (end == begin || *end != '\0') return fmt::format("'{}' is not a number", value);
        if (!std::isfinite(v)) return fmt::format("{} is not a finite number in {}", value, range);
        if (v < min || v > max) return fmt::format("{} is outside {}", value, range);
        return "";
      },
      "in " + range);
}

void AddThreadsOption(CLI::App* cmd, int* threads, const char* help) {
  cmd->add_option("--threads", *threads, help)->check(InRange(0, sim::kMaxThreads));
}

void AddThreadsOption(CLI::App* cmd, std::optional<int>* threads, const char* help) {
  cmd->add_option("--threads", *threads, help)->check(InRange(0, sim::kMaxThreads));
}

void AddSceneOptions(CLI::App* cmd, SceneArgs* a, bool positional) {
  auto opt = positional ? cmd->add_option("scene", a->scene, "Scene YAML (default: built in)")
                        : cmd->add_option("--scene", a->scene, "Scene YAML (default: built in)");
  opt->check(CLI::ExistingFile);
  cmd->add_option("--set", a->overrides, "Override a scene key: key.path=value (repeatable)");
}

void AddSgbmOptions(CLI::App* cmd, pipeline::SgbmOptions* o) {
  cmd->add_option("--min-disparity", o->min_disparity,
                  "Smallest disparity searched (px, may be negative)")
      ->check(InRange(-4096, 4096));
  cmd->add_option("--num-disparities", o->num_disparities, "Disparity range (px, multiple of 16)")
      ->check(InRange(16, 4096));
  cmd->add_option("--block-size", o->block_size, "SGBM block size (odd)")->check(InRange(1, 51));
  cmd->add_option("--p1", o->p1, "SGBM P1 (0: 8 block^2)")->check(InRange(0, 1e7));
  cmd->add_option("--p2", o->p2, "SGBM P2 (0: 32 block^2)")->check(InRange(0, 1e7));
  cmd->add_option("--uniqueness", o->uniqueness_ratio, "SGBM uniqueness ratio (%)")
      ->check(InRange(0, 100));
  cmd->add_option("--speckle-window", o->speckle_window, "Speckle filter window (px, 0: off)")
      ->check(InRange(0, 1e6));
  cmd->add_option("--speckle-range", o->speckle_range, "Speckle filter range")
      ->check(InRange(0, 4096));
  cmd->add_option("--disp12-max-diff", o->disp12_max_diff, "Left-right check (px, <0: off)")
      ->check(InRange(-1, 4096));
  cmd->add_option("--sgbm-mode", o->mode, "sgbm, 3way, hh or hh4")
      ->check(CLI::IsMember({"sgbm", "3way", "hh", "hh4"}));
  cmd->add_option("--highpass", o->highpass_sigma_px,
                  "Subtract each view's Gaussian blur of this sigma before matching (px, 0: off)")
      ->check(InRange(0, 100));
  cmd->add_flag("!--no-refine", o->refine, "Skip the sub-pixel refinement after SGBM");
  cmd->add_flag("--refine-offset", o->refine_offset,
                "Fit a brightness offset per refinement window (sheen that moves between views)");
  cmd->add_option("--consistency", o->consistency_max_dn,
                  "Invalidate pixels whose views differ after matching by more than this mean "
                  "(grey levels, over a Gaussian of --consistency-sigma; 0: off)")
      ->check(InRange(0, 255));
  cmd->add_option("--consistency-sigma", o->consistency_sigma_px,
                  "The consistency check's Gaussian (px)")
      ->check(InRange(0.01, 50));
  cmd->add_flag("--fill", o->fill_invalid,
                "Dense output: fill invalid pixels along rows with the farther neighbour's "
                "disparity");
  cmd->add_flag("--full-width", o->full_width,
                "Match the border columns SGBM leaves out (the left min+num disparities, the right "
                "-min) by widening both views with their edge column");
}

void AddRegistrationOptions(CLI::App* cmd, OverPreset<pipeline::RegistrationOptions>* p,
                            std::vector<double>* nominal_rotation_deg) {
  using Options = pipeline::RegistrationOptions;
  Options& g = p->given;
  // Flags that are no one field: their values live beside the command.
  auto descriptor = std::make_shared<std::string>("auto");
  auto no_same_class = std::make_shared<bool>(true), any_class_icp = std::make_shared<bool>(false);
  auto roi = std::make_shared<std::vector<double>>();
  p->Effect(cmd->add_option("--descriptor", *descriptor,
                            "RANSAC descriptors: auto (label context when both clouds carry "
                            "labels, else FPFH), label-context or fpfh")
                ->check(CLI::IsMember({"auto", "label-context", "fpfh"})),
            [descriptor](Options& o) {
              o.model.descriptor = *descriptor == "fpfh" ? pipeline::Descriptor::kFpfh
                                   : *descriptor == "label-context"
                                       ? pipeline::Descriptor::kLabelContext
                                       : pipeline::Descriptor::kAuto;
            });
  p->Effect(cmd->add_flag("!--no-same-class", *no_same_class,
                          "RANSAC correspondences between any classes (as --descriptor fpfh)"),
            [no_same_class /* keeps the flag's storage alive */](Options& o) {
              o.model.descriptor = pipeline::Descriptor::kFpfh;
            });
  // IcpOptions::same_class is Register's to set (from icp_classes): the flag sets icp_classes.
  p->Effect(cmd->add_flag("!--any-class-icp", *any_class_icp,
                          "ICP correspondences between any classes (nearest point; default: "
                          "within each class when both clouds carry labels)"),
            [any_class_icp /* keeps the flag's storage alive */](Options& o) {
              o.icp_classes = pipeline::ClassRule::kOff;
            });
  p->Effect(cmd->add_flag("!--geometric", g.icp.colored, "Point-to-plane ICP, no colour term"),
            [p](Options& o) { o.icp.colored = p->given.icp.colored; });
  // The orientation constraint: off unless asked for (by any of these, or a method preset); it
  // bounds the RANSAC hypotheses and the final pose.
  auto constrain = [](Options& o) { o.constraint.enabled = true; };
  p->Effect(cmd->add_flag("--constrain", g.constraint.enabled,
                          "Bound the orientation (see --nominal-rotation-deg)"),
            constrain);
  p->Effect(cmd->add_option("--nominal-rotation-deg", *nominal_rotation_deg,
                            "Expected rotation target_from_source, extrinsic x y z (180 0 0); "
                            "implies --constrain")
                ->expected(3)
                ->check(InRange(-360, 360)),
            constrain);
  p->Effect(
      p->Add(
           cmd, "--max-twist-deg", [](Options& o) -> double& { return o.constraint.max_twist_deg; },
           "Bound on the rotation about the target's z axis (30); implies --constrain")
          ->check(InRange(0, 180)),
      constrain);
  p->Effect(
      p->Add(
           cmd, "--max-tilt-deg", [](Options& o) -> double& { return o.constraint.max_tilt_deg; },
           "Bound on the tilt of the z axis (20); implies --constrain")
          ->check(InRange(0, 180)),
      constrain);
  p->Effect(cmd->add_option(
                   "--roi-mm", *roi,
                   "x y z r: refine last on the cloud within r of (x, y, z) in the model's frame")
                ->expected(4)
                ->check(InRange(-1e6, 1e6)),
            [roi](Options& o) {
              if (!((*roi)[3] > 0)) throw InputError("--roi-mm: the radius must be > 0");
              o.roi_center_mm = {(*roi)[0], (*roi)[1], (*roi)[2]};
              o.roi_radius_mm = (*roi)[3];
            });
  // Lengths: derived from the model when not given (register.hpp, "Scale"); the JSON reports
  // what was used.
  p->Add(
       cmd, "--voxel-mm", [](Options& o) -> double& { return o.model.voxel_mm; },
       "RANSAC grid (mm; default: derived)")
      ->check(InRange(0, 1e6));
  p->Add(
       cmd, "--feature-radius-mm", [](Options& o) -> double& { return o.model.feature_radius_mm; },
       "Descriptor radius (mm; default: derived)")
      ->check(InRange(0, 1e6));
  p->Add(
       cmd, "--normal-radius-mm", [](Options& o) -> double& { return o.model.normal_radius_mm; },
       "FPFH normal radius (mm; default: derived)")
      ->check(InRange(0, 1e6));
  p->Add(
       cmd, "--icp-voxel-mm", [](Options& o) -> double& { return o.model.icp_voxel_mm; },
       "ICP grid (mm; default: derived)")
      ->check(InRange(0, 1e6));
  p->Add(
       cmd, "--icp-gradient-neighbours",
       [](Options& o) -> int& { return o.model.icp_gradient_neighbours; },
       "Colour gradients of the ICP target from this many nearest points (0: 16, -1: all "
       "within the normal radius)")
      ->check(InRange(-1, 1e6));
  p->Add(
       cmd, "--inlier-mm", [](Options& o) -> double& { return o.ransac.inlier_mm; },
       "RANSAC inlier distance (mm; default: derived)")
      ->check(InRange(0, 1e6));
  p->Add(
       cmd, "--ransac-iterations", [](Options& o) -> int& { return o.ransac.iterations; },
       "Hypotheses drawn")
      ->check(InRange(1, 1e7));
  p->Add(
       cmd, "--seed", [](Options & o) -> auto& { return o.ransac.seed; }, "RANSAC seed")
      ->check(InRange(0, kMaxSeed));
  p->Add(
       cmd, "--lambda-geometric", [](Options& o) -> double& { return o.icp.lambda_geometric; },
       "Colored ICP weight of the geometric term")
      ->check(InRange(0, 1));
  p->Add(
       cmd, "--min-fitness", [](Options& o) -> double& { return o.min_fitness; },
       "Share of the cloud's points on the model a success needs (0.5)")
      ->check(InRange(0, 1));
}

}  // namespace twin::validation::cli
