#include <memory>

#include "pipeline/io/errors.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/scene.hpp"
#include "validation/cli/cli.hpp"

namespace twin::validation::cli {

void AddThreadsOption(CLI::App* cmd, int* threads, const char* help) {
  AddNumber(cmd, "--threads", threads, 0, sim::kMaxThreads, help);
}

void AddThreadsOption(CLI::App* cmd, std::optional<int>* threads, const char* help) {
  AddNumber(cmd, "--threads", threads, 0, sim::kMaxThreads, help);
}

void AddSceneOptions(CLI::App* cmd, SceneArgs* a, bool positional) {
  auto opt = positional ? cmd->add_option("scene", a->scene, "Scene YAML (default: built in)")
                        : cmd->add_option("--scene", a->scene, "Scene YAML (default: built in)");
  opt->check(CLI::ExistingFile);
  cmd->add_option("--set", a->overrides, "Override a scene key: key.path=value (repeatable)");
}

void AddSgbmOptions(CLI::App* cmd, pipeline::SgbmOptions* o) {
  AddNumber(cmd, "--min-disparity", &o->min_disparity, -4096, 4096,
            "Smallest disparity searched (px, may be negative)");
  AddNumber(cmd, "--num-disparities", &o->num_disparities, 16, 4096,
            "Disparity range (px, multiple of 16)");
  AddNumber(cmd, "--block-size", &o->block_size, 1, 51, "SGBM block size (odd)");
  AddNumber(cmd, "--p1", &o->p1, 0, 1e7, "SGBM P1 (0: 8 block^2)");
  AddNumber(cmd, "--p2", &o->p2, 0, 1e7, "SGBM P2 (0: 32 block^2)");
  AddNumber(cmd, "--uniqueness", &o->uniqueness_ratio, 0, 100, "SGBM uniqueness ratio (%)");
  AddNumber(cmd, "--speckle-window", &o->speckle_window, 0, 1e6,
            "Speckle filter window (px, 0: off)");
  AddNumber(cmd, "--speckle-range", &o->speckle_range, 0, 4096, "Speckle filter range");
  AddNumber(cmd, "--disp12-max-diff", &o->disp12_max_diff, -1, 4096,
            "Left-right check (px, <0: off)");
  cmd->add_option("--sgbm-mode", o->mode, "sgbm, 3way, hh or hh4")
      ->check(CLI::IsMember({"sgbm", "3way", "hh", "hh4"}));
  AddNumber(cmd, "--highpass", &o->highpass_sigma_px, 0, 100,
            "Subtract each view's Gaussian blur of this sigma before matching (px, 0: off)");
  cmd->add_flag("!--no-refine", o->refine, "Skip the sub-pixel refinement after SGBM");
  cmd->add_flag("--refine-offset", o->refine_offset,
                "Fit a brightness offset per refinement window (sheen that moves between views)");
  AddNumber(cmd, "--consistency", &o->consistency_max_dn, 0, 255,
            "Invalidate pixels whose views differ after matching by more than this mean "
            "(grey levels, over a Gaussian of --consistency-sigma; 0: off)");
  AddNumber(cmd, "--consistency-sigma", &o->consistency_sigma_px, 0.01, 50,
            "The consistency check's Gaussian (px)");
  cmd->add_flag("--fill", o->fill_invalid,
                "Dense output: fill invalid pixels along rows with the farther neighbour's "
                "disparity");
  cmd->add_flag("--full-width", o->full_width,
                "Match the border columns SGBM leaves out (the left min+num disparities, the right "
                "-min) by widening both views with their edge column");
}

CLI::Option* AddIcpGradientNeighboursOption(CLI::App* cmd, int* neighbours) {
  return AddNumber(cmd, "--icp-gradient-neighbours", neighbours, -1, 1e6,
                   "Colour gradients of the ICP target from this many nearest points (0: 16, -1: "
                   "all within the normal radius)");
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
  p->Effect(AddNumber(cmd, "--nominal-rotation-deg", nominal_rotation_deg, -360, 360,
                      "Expected rotation target_from_source, extrinsic x y z (180 0 0); "
                      "implies --constrain")
                ->expected(3),
            constrain);
  p->Effect(p->Add(cmd, "--max-twist-deg", &Options::constraint,
                   &pipeline::OrientationConstraint::max_twist_deg, 0, 180,
                   "Bound on the rotation about the target's z axis (30); implies --constrain"),
            constrain);
  p->Effect(p->Add(cmd, "--max-tilt-deg", &Options::constraint,
                   &pipeline::OrientationConstraint::max_tilt_deg, 0, 180,
                   "Bound on the tilt of the z axis (20); implies --constrain"),
            constrain);
  p->Effect(
      AddNumber(cmd, "--roi-mm", roi.get(), -1e6, 1e6,
                "x y z r: refine last on the cloud within r of (x, y, z) in the model's frame")
          ->expected(4),
      [roi](Options& o) {
        if (!((*roi)[3] > 0)) throw InputError("--roi-mm: the radius must be > 0");
        o.roi_center_mm = {(*roi)[0], (*roi)[1], (*roi)[2]};
        o.roi_radius_mm = (*roi)[3];
      });
  // Lengths: derived from the model when not given (register.hpp, "Scale"); the JSON reports
  // what was used.
  p->Add(cmd, "--voxel-mm", &Options::model, &pipeline::ModelOptions::voxel_mm, 0, 1e6,
         "RANSAC grid (mm; default: derived)");
  p->Add(cmd, "--feature-radius-mm", &Options::model, &pipeline::ModelOptions::feature_radius_mm, 0,
         1e6, "Descriptor radius (mm; default: derived)");
  p->Add(cmd, "--normal-radius-mm", &Options::model, &pipeline::ModelOptions::normal_radius_mm, 0,
         1e6, "FPFH normal radius (mm; default: derived)");
  p->Add(cmd, "--icp-voxel-mm", &Options::model, &pipeline::ModelOptions::icp_voxel_mm, 0, 1e6,
         "ICP grid (mm; default: derived)");
  p->Effect(AddIcpGradientNeighboursOption(cmd, &g.model.icp_gradient_neighbours), [p](Options& o) {
    o.model.icp_gradient_neighbours = p->given.model.icp_gradient_neighbours;
  });
  p->Add(cmd, "--inlier-mm", &Options::ransac, &pipeline::RansacOptions::inlier_mm, 0, 1e6,
         "RANSAC inlier distance (mm; default: derived)");
  p->Add(cmd, "--ransac-iterations", &Options::ransac, &pipeline::RansacOptions::iterations, 1, 1e7,
         "Hypotheses drawn");
  p->Add(cmd, "--seed", &Options::ransac, &pipeline::RansacOptions::seed, 0, kMaxSeed,
         "RANSAC seed");
  p->Add(cmd, "--lambda-geometric", &Options::icp, &pipeline::IcpOptions::lambda_geometric, 0, 1,
         "Colored ICP weight of the geometric term");
  p->Add(cmd, "--min-fitness", &Options::min_fitness, 0, 1,
         "Share of the cloud's points on the model a success needs (0.5)");
}

}  // namespace twin::validation::cli
