// The twin's calibration targets (boards, the stepped and flat plates) and the calibration of
// both models from their rendered images.
#include "validation/experiments/twin_calibration.hpp"

#include <algorithm>
#include <cmath>

#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "sim/rig.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

// Board for calibration: 12 x 9 squares of 2.5 mm (11 x 8 inner corners).
constexpr int kBoardCols = 12, kBoardRows = 9;
constexpr double kBoardSquareMm = 2.5;

}  // namespace

// A scene with `base`'s rig, render options, lights and seed and the given objects (YAML list).
sim::Scene WithObjects(const sim::Scene& base, const std::string& objects_yaml) {
  sim::Scene s = sim::ParseScene("rig: {baseline_mm: 100}\nobjects:\n" + objects_yaml,
                                 "<experiment>", ".", {});
  s.rig = base.rig;
  s.render = base.render;
  s.lights = base.lights;
  s.seed = base.seed;
  s.source = base.source;
  return s;
}

std::string PlateYaml(double z_mm, double scale, double size) {
  return fmt::format(
      "  - {{name: plate, type: plate, size_mm: [{}, {}], pose: {{translation_mm: [0, 0, {:.6f}], "
      "rotation_deg: [180, 0, 0]}}, material: {{texture: speckle, speckle_size_mm: {}}}}}\n",
      120 * size, 80 * size, z_mm, 0.2 * scale);
}

double FieldRatio(const sim::StereoRig& rig) {
  const sim::Intrinsics& in = rig.intrinsics(sim::Side::kLeft);
  return in.width_px / in.fx_px * rig.convergence_distance_mm() / std::cos(rig.phi_rad()) /
         kPaperFieldOfViewMm;
}

double PlateSize(const sim::StereoRig& rig) {
  // The 120 mm plate covers the paper's 74 mm field with room; grown only where a field (with 5%
  // to spare) is wider than it, so the paper's rig keeps it as it is.
  return std::max(1.0, FieldRatio(rig) * kPaperFieldOfViewMm * 1.05 / 120);
}

double TargetScale(const sim::StereoRig& rig, double fill) {
  // Powers of two, never larger relative to the field than the paper's targets; smaller only
  // where they stop fitting, so the paper's rig keeps exactly 1.
  const double ratio = FieldRatio(rig);
  return std::exp2(std::floor(std::log2(ratio >= 1 ? ratio : ratio / fill)));
}

namespace {

std::string BoardYaml(const Eigen::Vector3d& t, const Eigen::Vector3d& r_deg, int cols = kBoardCols,
                      int rows = kBoardRows, double square_mm = kBoardSquareMm) {
  return fmt::format(
      "  - {{name: board, type: checkerboard, squares: [{}, {}], square_mm: {}, margin_mm: {}, "
      "pose: {{translation_mm: [{}, {}, {}], rotation_deg: [{}, {}, {}]}}}}\n",
      cols, rows, square_mm, square_mm, t.x(), t.y(), t.z(), r_deg.x(), r_deg.y(), r_deg.z());
}

// The pinhole calibration needs boards that fill the view, or its distortion terms extrapolate
// wildly beyond them: 15 x 8 squares of 4 mm (60 x 32 mm of a 74 x 42 mm field).
constexpr int kWideCols = 15, kWideRows = 8;
constexpr double kWideSquareMm = 4.0;
// The stage's steps for the absolute scale: 11 heights, 30 mm of travel.
constexpr double kStageStepMm = 3.0;

}  // namespace

Pair RenderPair(const sim::Scene& scene, int frame, sim::Frame* gt) {
  auto renderer = sim::MakeRenderer(scene);
  sim::Frame f = renderer->Render(frame);
  Pair p{f.left().rgb, f.right().rgb};
  if (gt != nullptr) *gt = std::move(f);
  return p;
}

// Renders the calibration targets with the scene's rig and calibrates both models from the
// images alone, as a user would with the real microscope.
Calibrations Calibrate(const sim::Scene& base, const pipeline::SgbmOptions& sgbm,
                       const fs::path& out_dir, Pinhole pinhole, const Log& log) {
  const sim::StereoRig rig(base.rig);
  const double zc = rig.convergence_distance_mm();
  // The P_rho board (30 x 22.5 mm) fits fields down to 60% of the paper's; the tilted pinhole
  // boards (60 x 32 mm) and the plates' speckle down to 85%.
  const double kb = TargetScale(rig, 0.6), k = TargetScale(rig, kWideFill);
  const pipeline::BoardSpec board{{kBoardCols - 1, kBoardRows - 1}, kBoardSquareMm * kb};
  sim::Scene board_base = base;
  board_base.render.samples_per_pixel = std::max(board_base.render.samples_per_pixel, 4);
  Calibrations c;
  // P_rho: boards in the convergence plane, turned in plane.
  std::vector<cv::Mat> boards;
  std::vector<std::string> names;
  for (int i = 0; i < 3; ++i) {
    const sim::Scene s = WithObjects(
        board_base, BoardYaml({(2.0 * i - 2) * kb, (1.0 - i) * kb, zc}, {180, 0, 6.0 * i - 6},
                              kBoardCols, kBoardRows, kBoardSquareMm * kb));
    boards.push_back(RenderPair(s, kCalibrationFrameBase + i).left);
    names.push_back(fmt::format("board_{}", i));
  }
  pipeline::LinearCalibrationInputs in;
  in.board = board;
  for (size_t i = 0; i < boards.size(); ++i) in.boards.push_back({boards[i], names[i]});
  // Vertical parallax and compensation: a flat textured plate in the convergence plane.
  const Pair flat =
      RenderPair(WithObjects(base, PlateYaml(zc, k, PlateSize(rig))), kCalibrationFrameBase + 30);
  in.flat_left = {flat.left, "flat_left"};
  in.flat_right = {flat.right, "flat_right"};
  // h_rho: the plate on the stage, 0..10 mm in 1 mm steps around the convergence plane.
  for (int i = 0; i <= 10; ++i) {
    const Pair p = RenderPair(WithObjects(base, PlateYaml(zc + 5 - i, k, PlateSize(rig))),
                              kCalibrationFrameBase + 10 + i);
    in.step_left.push_back({p.left, fmt::format("step_{}_left", i)});
    in.step_right.push_back({p.right, fmt::format("step_{}_right", i)});
    in.heights_mm.push_back(i);
  }
  pipeline::LinearCalibrationOptions options;
  options.sgbm = sgbm;
  const pipeline::LinearCalibration lc = pipeline::CalibrateLinear(in, options);
  c.linear = lc.model;
  const pipeline::LinearModel& m = c.linear;
  if (!out_dir.empty()) pipeline::WriteLinearModel(out_dir / "calib_linear.yaml", m);
  c.report["linear"] = pipeline::CalibrationReport(lc);
  log(fmt::format("calibrated linear model: P_rho = ({:.6f}, {:.6f}) mm/px, h_rho = {:.4f} px/mm",
                  m.p_rho_x_mm_per_px, m.p_rho_y_mm_per_px, m.h_rho_px_per_mm));
  if (pinhole != Pinhole::kNone) {
    std::vector<cv::Mat> left, right;
    std::vector<std::string> pair_names;
    int n = 0;
    for (double rx : {-15.0, 0.0, 15.0}) {
      for (double ry : {-15.0, 0.0, 15.0}) {
        const sim::Scene s = WithObjects(
            board_base,
            BoardYaml({(0.3 * n - 1.2) * k, (0.2 * n - 0.8) * k, zc + (n % 3) - 1},
                      {180 + rx, ry, n - 4.0}, kWideCols, kWideRows, kWideSquareMm * k));
        const Pair p = RenderPair(s, kCalibrationFrameBase + 40 + n);
        left.push_back(p.left);
        right.push_back(p.right);
        pair_names.push_back(fmt::format("tilted_board_{}", n++));
      }
    }
    // The absolute scale: the speckled plate on the stage again, over 30 mm (3 mm steps) around
    // the convergence plane: the distance's error falls with the travel (20 mm gave 0.15-0.24
    // mm, 30 mm 0.01-0.05 mm on the plate alone; docs/stereo.md, "Absolute depth"). The plate at
    // height 0 is stage_z0 from the perspective centres (rig z = 0).
    pipeline::StageImages stage;
    stage.sgbm = sgbm;
    const double stage_z0 = zc + 5 * kStageStepMm * k;
    if (pinhole == Pinhole::kBoardsAndStage) {
      for (int i = 0; i <= 10; ++i) {
        const double h = kStageStepMm * i * k;
        const Pair p = RenderPair(WithObjects(base, PlateYaml(stage_z0 - h, k, PlateSize(rig))),
                                  kCalibrationFrameBase + 60 + i);
        stage.left.push_back(p.left);
        stage.right.push_back(p.right);
        stage.heights_mm.push_back(h);
      }
    }
    c.pinhole = pipeline::CalibratePinhole(
        left, right, pair_names,
        pipeline::BoardSpec{{kWideCols - 1, kWideRows - 1}, kWideSquareMm * k},
        stage.left.empty() ? nullptr : &stage);
    if (!out_dir.empty()) pipeline::WritePinholeStereo(out_dir / "calib_pinhole.yaml", c.pinhole);
    c.report["pinhole"] = {
        {"rms_px", c.pinhole.rms},
        {"pairs_used", c.pinhole.used.size()},
        {"principal_point_source",
         {c.pinhole.principal_point_source_left, c.pinhole.principal_point_source_right}},
        {"f_std_px", {c.pinhole.f_std_left_px, c.pinhole.f_std_right_px}}};
    log(fmt::format("calibrated pinhole model from {} pairs: RMS {:.4f} px, f {:.2f} +- {:.2f} px",
                    c.pinhole.used.size(), c.pinhole.rms, c.pinhole.K1.at<double>(0, 0),
                    c.pinhole.f_std_left_px));
    if (!stage.left.empty()) {
      c.report["pinhole"]["stage"] = {
          {"scale", c.pinhole.stage_scale},
          {"distance_mm", {c.pinhole.stage_distance_left_mm, c.pinhole.stage_distance_right_mm}},
          {"board_distance_mm",
           {c.pinhole.board_distance_left_mm, c.pinhole.board_distance_right_mm}},
          {"true_distance_mm", stage_z0}};
      log(fmt::format(
          "absolute scale from the stage: the plate at height 0 is {:.3f} / {:.3f} mm from the "
          "cameras (exact {:.3f}; the boards alone put it at {:.3f} / {:.3f}): f and T scaled by "
          "{:.6f}",
          c.pinhole.stage_distance_left_mm, c.pinhole.stage_distance_right_mm, stage_z0,
          c.pinhole.board_distance_left_mm, c.pinhole.board_distance_right_mm,
          c.pinhole.stage_scale));
    }
  }
  return c;
}

}  // namespace twin::validation
