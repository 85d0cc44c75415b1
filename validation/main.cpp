// mscs-twin: the command-line program. Bad input ends in one line on stderr and exit code 2.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/commands.hpp"
#include "validation/experiments.hpp"
#include "validation/pipeline_commands.hpp"
#include "validation/registration.hpp"
#include "validation/skull_command.hpp"

namespace {

void AddSceneOptions(CLI::App* cmd, twin::validation::SceneArgs* a, bool positional) {
  auto opt = positional
                 ? cmd->add_option("scene", a->scene, "Scene YAML (default: the built-in scene)")
                 : cmd->add_option("--scene", a->scene, "Scene YAML (default: the built-in scene)");
  opt->check(CLI::ExistingFile);
  cmd->add_option("--set", a->overrides, "Override a scene key: key.path=value (repeatable)");
}

void AddSgbmOptions(CLI::App* cmd, twin::pipeline::SgbmOptions* o) {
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
  cmd->add_flag("!--no-refine", o->refine, "Skip the sub-pixel refinement after SGBM");
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"mscs-twin: a digital twin of a microscopic stereo camera system"};
  app.require_subcommand(1);

  twin::validation::RenderArgs render;
  CLI::App* render_cmd =
      app.add_subcommand("render", "Render stereo frames with exact ground truth");
  AddSceneOptions(render_cmd, &render.scene, true);
  render_cmd->add_option("--out", render.out_dir, "Output folder")->required();
  render_cmd->add_option("--frames", render.frames, "Number of frames (default: the scene's)");
  render_cmd->add_option("--threads", render.threads, "Worker threads, 0 = all cores");
  render_cmd->add_flag("--resume", render.resume,
                       "Keep frames an interrupted run already finished");

  CLI::App* bench = app.add_subcommand("bench", "Benchmarks that print and record figures");
  bench->require_subcommand(1);
  twin::validation::BenchRenderArgs bench_render;
  CLI::App* bench_render_cmd =
      bench->add_subcommand("render", "Stereo pairs per second vs bare Embree rays");
  AddSceneOptions(bench_render_cmd, &bench_render.scene, false);
  bench_render_cmd->add_option("--json", bench_render.json, "Write the figures here")->required();
  bench_render_cmd->add_option("--repeats", bench_render.repeats, "Timed repetitions");
  bench_render_cmd->add_option("--threads", bench_render.threads, "Worker threads, 0 = all cores");

  twin::validation::DisparityArgs disparity;
  CLI::App* disparity_cmd =
      app.add_subcommand("disparity", "Disparity of any rectified or raw stereo pair");
  disparity_cmd->add_option("--left", disparity.left, "Left image")->required();
  disparity_cmd->add_option("--right", disparity.right, "Right image")->required();
  disparity_cmd->add_option("--out", disparity.out, "Output float32 TIFF")->required();
  AddSgbmOptions(disparity_cmd, &disparity.sgbm);

  twin::validation::ReconstructArgs reconstruct;
  CLI::App* reconstruct_cmd =
      app.add_subcommand("reconstruct", "Coloured point cloud from a stereo pair");
  reconstruct_cmd->add_option("--left", reconstruct.left, "Left image")->required();
  reconstruct_cmd->add_option("--right", reconstruct.right, "Right image")->required();
  reconstruct_cmd->add_option("--calib", reconstruct.calib, "Calibration file (linear or pinhole)")
      ->required();
  reconstruct_cmd->add_option("--out", reconstruct.out_dir, "Output folder")->required();
  reconstruct_cmd->add_option("--labels", reconstruct.labels,
                              "Class-label image of the left view: also write cloud_b.ply");
  reconstruct_cmd->add_flag("!--no-compensation", reconstruct.compensate,
                            "Skip the distortion compensation");
  AddSgbmOptions(reconstruct_cmd, &reconstruct.sgbm);

  CLI::App* calibrate =
      app.add_subcommand("calibrate", "Calibrate the linear or the pinhole model");
  calibrate->require_subcommand(1);
  twin::validation::CalibrateLinearArgs lin;
  CLI::App* lin_cmd =
      calibrate->add_subcommand("linear", "P_rho from boards, h_rho from steps, compensation");
  lin_cmd->add_option("--board-left", lin.board_left, "Checkerboard images of the left camera")
      ->required();
  lin_cmd->add_option("--board", lin.board, "COLSxROWS inner corners")->required();
  lin_cmd->add_option("--square-mm", lin.square_mm, "Checkerboard square size (mm)")->required();
  lin_cmd->add_option("--step-left", lin.step_left, "Step-height images, left")->required();
  lin_cmd->add_option("--step-right", lin.step_right, "Step-height images, right")->required();
  lin_cmd
      ->add_option("--heights-mm", lin.heights_mm,
                   "Stage height of each step (mm, towards the camera)")
      ->required();
  lin_cmd->add_option("--flat-left", lin.flat_left, "Flat board, left (compensation map)");
  lin_cmd->add_option("--flat-right", lin.flat_right, "Flat board, right (compensation map)");
  lin_cmd->add_option("--compensation-degree", lin.compensation_degree,
                      "Polynomial degree of the map");
  lin_cmd->add_option("--parallax-degree", lin.parallax_degree,
                      "Polynomial degree of the vertical parallax map");
  lin_cmd->add_option("--d-e-mm", lin.d_e_mm, "Effective working distance d_e (mm)");
  lin_cmd->add_option("--out", lin.out, "Calibration file (OpenCV YAML)")->required();
  lin_cmd->add_option("--json", lin.json, "Also write a report here");
  AddSgbmOptions(lin_cmd, &lin.sgbm);
  twin::validation::CalibratePinholeArgs pin;
  CLI::App* pin_cmd =
      calibrate->add_subcommand("pinhole", "OpenCV stereo calibration and rectification");
  pin_cmd->add_option("--left", pin.left, "Left checkerboard images")->required();
  pin_cmd->add_option("--right", pin.right, "Right checkerboard images, same order")->required();
  pin_cmd->add_option("--board", pin.board, "COLSxROWS inner corners")->required();
  pin_cmd->add_option("--square-mm", pin.square_mm, "Checkerboard square size (mm)")->required();
  pin_cmd->add_option("--out", pin.out, "Calibration file (OpenCV YAML)")->required();

  std::string experiment_name;
  twin::validation::ExperimentArgs experiment;
  CLI::App* experiment_cmd =
      app.add_subcommand("experiment", "The paper's experiments on the twin");
  experiment_cmd
      ->add_option("name", experiment_name, "step-height, resolution, depth-map or registration")
      ->required();
  AddSceneOptions(experiment_cmd, &experiment.scene, false);
  experiment_cmd
      ->add_option("--out", experiment.out_dir, "Output folder (plots, tables, calibrations)")
      ->required();
  experiment_cmd->add_option("--json", experiment.json, "Figures as JSON")->required();
  experiment_cmd->add_option("--captures", experiment.captures, "Noisy captures per step");
  int experiment_frames = 0, template_seed = 0;
  experiment_cmd->add_option("--frames", experiment_frames,
                             "registration: frames of the sequence to use (default: all)");
  experiment_cmd->add_option("--template-seed", template_seed,
                             "registration: the template model's seed (0)");
  AddSgbmOptions(experiment_cmd, &experiment.sgbm);

  twin::validation::SkullArgs skull;
  CLI::App* skull_cmd =
      app.add_subcommand("skull", "Generate a procedural skull and its pre-operative model");
  skull_cmd->add_option("--seed", skull.seed, "Individual (0: the template)");
  skull_cmd->add_option("--out", skull.out_dir, "Output folder")->required();
  skull_cmd->add_option("--grid", skull.grid, "Vertices across each surface");
  skull_cmd->add_option("--texture-rows", skull.texture_rows, "Texture height in pixels");
  skull_cmd->add_option("--cloud-spacing-mm", skull.cloud_spacing_mm, "Cloud A point spacing");
  skull_cmd->add_option("--craniotomy-center-mm", skull.craniotomy_center_mm, "x y from bregma")
      ->expected(2);
  skull_cmd->add_option("--craniotomy-radius-mm", skull.craniotomy_radius_mm, "Craniotomy radius");

  twin::validation::BenchReconstructArgs bench_reconstruct;
  CLI::App* bench_reconstruct_cmd =
      bench->add_subcommand("reconstruct", "Reconstruction fps vs bare SGBM");
  AddSceneOptions(bench_reconstruct_cmd, &bench_reconstruct.scene, false);
  bench_reconstruct_cmd->add_option("--json", bench_reconstruct.json, "Write the figures here")
      ->required();
  bench_reconstruct_cmd->add_option("--repeats", bench_reconstruct.repeats, "Timed repetitions");

  twin::validation::RegisterArgs reg;
  std::string reg_method;
  CLI::App* register_cmd = app.add_subcommand(
      "register", "Register a model cloud to a coloured cloud (RANSAC + colored ICP)");
  register_cmd->add_option("--cloud", reg.cloud, "Target cloud (PLY), e.g. the masked Cloud B")
      ->required();
  register_cmd->add_option("--model", reg.model, "Source cloud (PLY), e.g. the model's Cloud A")
      ->required();
  register_cmd->add_option("--json", reg.json, "Also write the result here");
  register_cmd->add_option("--method", reg_method,
                           "Preset: R, R+Cs, R+Co or R+Cs+Co (the options below override it)");
  auto& ro = reg.options;
  register_cmd->add_flag("!--no-same-class", ro.ransac.same_class,
                         "RANSAC correspondences between any classes");
  register_cmd->add_flag("!--any-class-icp", ro.icp.same_class,
                         "ICP correspondences between any classes (nearest point)");
  register_cmd->add_flag("!--geometric", ro.icp.colored, "Point-to-plane ICP, no colour term");
  register_cmd->add_flag("--constrain", ro.ransac.constraint.enabled,
                         "Bound the orientation (see --nominal-rotation-deg)");
  register_cmd
      ->add_option("--nominal-rotation-deg", reg.nominal_rotation_deg,
                   "Expected rotation target_from_source, extrinsic x y z (180 0 0)")
      ->expected(3);
  register_cmd->add_option("--max-twist-deg", ro.ransac.constraint.max_twist_deg,
                           "Bound on the rotation about the target's z axis");
  register_cmd->add_option("--max-tilt-deg", ro.ransac.constraint.max_tilt_deg,
                           "Bound on the tilt of the z axis");
  std::vector<double> roi;
  register_cmd
      ->add_option("--roi-mm", roi,
                   "x y z r: refine last on the cloud within r of (x, y, z) in the model's frame")
      ->expected(4);
  register_cmd->add_option("--voxel-mm", ro.ransac.voxel_mm, "RANSAC grid (mm)");
  register_cmd->add_option("--feature-radius-mm", ro.ransac.feature_radius_mm, "FPFH radius (mm)");
  register_cmd->add_option("--ransac-iterations", ro.ransac.iterations, "Hypotheses drawn");
  register_cmd->add_option("--seed", ro.ransac.seed, "RANSAC seed");
  register_cmd->add_option("--icp-voxel-mm", ro.icp_voxel_mm, "ICP grid (mm)");
  register_cmd->add_option("--lambda-geometric", ro.icp.lambda_geometric,
                           "Colored ICP weight of the geometric term");

  twin::validation::BenchRegisterArgs bench_register;
  CLI::App* bench_register_cmd =
      bench->add_subcommand("register", "Registration time per frame (RANSAC + colored ICP)");
  AddSceneOptions(bench_register_cmd, &bench_register.scene, false);
  bench_register_cmd->add_option("--json", bench_register.json, "Write the figures here")
      ->required();
  bench_register_cmd->add_option("--repeats", bench_register.repeats, "Timed repetitions");

  if (argc > 1 && std::string(argv[1]) == "register") {
    // A preset first, so that explicit flags given with it override it.
    for (int i = 2; i < argc; ++i) {
      const std::string arg = argv[i];
      std::string name;
      if (arg == "--method" && i + 1 < argc) name = argv[i + 1];
      if (arg.rfind("--method=", 0) == 0) name = arg.substr(9);
      if (name.empty()) continue;
      try {
        reg.options = twin::validation::MethodOptions(name);
      } catch (const twin::InputError& e) {
        std::cerr << "mscs-twin: error: --method: " << e.what() << "\n";
        return 2;
      }
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  }

  const auto log = [](const std::string& line) { std::cerr << line << std::endl; };
  const auto print = [](const std::string& line) { std::cout << line << std::endl; };
  try {
    if (render_cmd->parsed()) {
      twin::validation::RunRender(render, log);
    } else if (bench_render_cmd->parsed()) {
      twin::validation::RunBenchRender(bench_render, print);
    } else if (bench_reconstruct_cmd->parsed()) {
      twin::validation::RunBenchReconstruct(bench_reconstruct, print);
    } else if (disparity_cmd->parsed()) {
      twin::validation::RunDisparity(disparity, log);
    } else if (reconstruct_cmd->parsed()) {
      twin::validation::RunReconstruct(reconstruct, log);
    } else if (lin_cmd->parsed()) {
      twin::validation::RunCalibrateLinear(lin, log);
    } else if (pin_cmd->parsed()) {
      twin::validation::RunCalibratePinhole(pin, log);
    } else if (skull_cmd->parsed()) {
      twin::validation::RunSkull(skull, log);
    } else if (experiment_cmd->parsed() && experiment_name == "registration") {
      twin::validation::RegistrationExperimentArgs r;
      r.scene = experiment.scene;
      r.out_dir = experiment.out_dir;
      r.json = experiment.json;
      r.sgbm = experiment.sgbm;
      r.frames = experiment_frames;
      r.template_seed = template_seed;
      twin::validation::RunRegistrationExperiment(r, log);
    } else if (experiment_cmd->parsed()) {
      twin::validation::RunExperiment(experiment_name, experiment, log);
    } else if (register_cmd->parsed()) {
      if (roi.size() == 4) {
        if (!(roi[3] > 0)) throw twin::InputError("--roi-mm: the radius must be > 0");
        reg.options.roi_center_mm = {roi[0], roi[1], roi[2]};
        reg.options.roi_radius_mm = roi[3];
      }
      twin::validation::RunRegister(reg, print);
    } else if (bench_register_cmd->parsed()) {
      twin::validation::RunBenchRegister(bench_register, print);
    } else {
      std::cerr << "mscs-twin: error: no command run\n";
      return 2;
    }
  } catch (const twin::InputError& e) {
    std::cerr << "mscs-twin: error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "mscs-twin: internal error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
