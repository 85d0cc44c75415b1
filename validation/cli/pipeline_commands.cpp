// `mscs-twin disparity`, `reconstruct` and `calibrate linear|pinhole`: the pipeline on image
// files, as on a real microscope; the work is in validation/stereo/stereo_files.
#include <memory>

#include "validation/cli/cli.hpp"
#include "validation/stereo/stereo_files.hpp"

namespace twin::validation::cli {

void AddPipelineCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto d = std::make_shared<DisparityArgs>();
  CLI::App* disparity =
      app.add_subcommand("disparity", "Disparity of any rectified or raw stereo pair");
  disparity->add_option("--left", d->left, "Left image")->required();
  disparity->add_option("--right", d->right, "Right image")->required();
  disparity->add_option("--out", d->out, "Output float32 TIFF")->required();
  AddSgbmOptions(disparity, &d->sgbm);
  AddThreadsOption(disparity, &d->threads);
  out->push_back({disparity, [d, sinks] { RunDisparity(*d, sinks.log); }});

  auto r = std::make_shared<ReconstructArgs>();
  CLI::App* reconstruct = app.add_subcommand("reconstruct", "Coloured point cloud from a pair");
  CLI::Option* left = reconstruct->add_option("--left", r->left, "Left image");
  CLI::Option* right = reconstruct->add_option("--right", r->right, "Right image");
  reconstruct->add_option("--calib", r->calib,
                          "Calibration file (linear or pinhole); with --bag, default: the "
                          "topics' camera_info");
  CLI::Option* bag = reconstruct->add_option(
      "--bag", r->bag, "A bag (.mcap, .bag) of stereo pairs instead of --left and --right");
  bag->excludes(left)->excludes(right);
  reconstruct->add_option("--left-topic", r->left_topic, "--bag: the left images' topic")
      ->needs(bag);
  reconstruct->add_option("--right-topic", r->right_topic, "--bag: the right images' topic")
      ->needs(bag);
  AddNumber(reconstruct, "--stamp-tolerance-ms", &r->stamp_tolerance_ms, 0, 1e6,
            "--bag: the largest stamp gap of a pair (1 ms)")
      ->needs(bag);
  reconstruct->add_option("--out", r->out_dir, "Output folder")->required();
  reconstruct->add_option("--labels", r->labels,
                          "Class-label image of the left view: also write cloud_b.ply");
  reconstruct
      ->add_option("--segment-model", r->segment_model,
                   "Segmenter model (train-seg): its labels of the left view make cloud_b.ply")
      ->excludes("--labels");
  reconstruct->add_flag("!--no-compensation", r->compensate, "Skip the distortion compensation");
  AddSgbmOptions(reconstruct, &r->sgbm);
  AddThreadsOption(reconstruct, &r->threads);
  out->push_back({reconstruct, [r, sinks] { RunReconstruct(*r, sinks.log); }});

  CLI::App* calibrate = app.add_subcommand("calibrate", "Calibrate the linear or pinhole model");
  calibrate->require_subcommand(1);
  auto l = std::make_shared<CalibrateLinearArgs>();
  CLI::App* lin =
      calibrate->add_subcommand("linear", "P_rho from boards, h_rho from steps, compensation");
  lin->add_option("--board-left", l->board_left, "Checkerboard images of the left camera")
      ->required();
  lin->add_option("--board", l->board, "COLSxROWS inner corners")->required();
  AddNumber(lin, "--square-mm", &l->square_mm, 0.001, 1000, "Checkerboard square size (mm)")
      ->required();
  lin->add_option("--step-left", l->step_left, "Step-height images, left")->required();
  lin->add_option("--step-right", l->step_right, "Step-height images, right")->required();
  AddNumber(lin, "--heights-mm", &l->heights_mm, -1e4, 1e4,
            "Stage height of each step (mm, to the camera)")
      ->required();
  lin->add_option("--flat-left", l->flat_left, "Flat board, left (compensation map)");
  lin->add_option("--flat-right", l->flat_right, "Flat board, right (compensation map)");
  AddNumber(lin, "--compensation-degree", &l->compensation_degree, 2, 14,
            "Degree of the map [2, 14]");
  AddNumber(lin, "--parallax-degree", &l->parallax_degree, 1, 14,
            "Degree of the vertical parallax map [1, 14]");
  AddNumber(lin, "--d-e-mm", &l->d_e_mm, 0, 1e5, "Effective working distance d_e (mm)");
  lin->add_option("--out", l->out, "Calibration file (OpenCV YAML)")->required();
  lin->add_option("--json", l->json, "Also write a report here");
  AddSgbmOptions(lin, &l->sgbm);
  out->push_back({lin, [l, sinks] { RunCalibrateLinear(*l, sinks.log); }});

  auto p = std::make_shared<CalibratePinholeArgs>();
  CLI::App* pin = calibrate->add_subcommand("pinhole", "OpenCV stereo calibration, rectification");
  pin->add_option("--left", p->left, "Left checkerboard images")->required();
  pin->add_option("--right", p->right, "Right checkerboard images, same order")->required();
  pin->add_option("--board", p->board, "COLSxROWS inner corners")->required();
  AddNumber(pin, "--square-mm", &p->square_mm, 0.001, 1000, "Checkerboard square size (mm)")
      ->required();
  pin->add_option("--out", p->out, "Calibration file (OpenCV YAML)")->required();
  pin->add_option("--stage-left", p->stage_left,
                  "Left images of a speckled plate on a stage, one per height (absolute scale)");
  pin->add_option("--stage-right", p->stage_right, "Right images of the plate, same order");
  AddNumber(pin, "--heights-mm", &p->heights_mm, -1e4, 1e4,
            "Stage heights of those images (mm, towards the camera; 20-30 mm of travel)");
  pin->add_option("--json", p->json, "Also write a report here");
  out->push_back({pin, [p, sinks] { RunCalibratePinhole(*p, sinks.log); }});
}

}  // namespace twin::validation::cli
