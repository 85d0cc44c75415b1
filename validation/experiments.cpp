// Ground truth meets estimates only here (DESIGN.md rule 2): the twin renders, the pipeline
// sees the images alone, and the scores use the twin's exact geometry.
#include "validation/experiments.hpp"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/stereo/calibration.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/report.hpp"
#include "validation/stats.hpp"
#include "validation/twin_calibration.hpp"

namespace twin::validation {

sim::Scene LoadSceneArgs(const SceneArgs& a);

namespace fs = std::filesystem;
namespace {

// Board for calibration: 12 x 9 squares of 2.5 mm (11 x 8 inner corners).
constexpr int kBoardCols = 12, kBoardRows = 9;
constexpr double kBoardSquareMm = 2.5;
// Frame indices key the noise: calibration captures never share noise with measurements.
constexpr int kCalibrationFrameBase = 100000;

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

namespace {

std::string PlateYaml(double z_mm) {
  return fmt::format(
      "  - {{name: plate, type: plate, size_mm: [120, 80], pose: {{translation_mm: [0, 0, {:.6f}], "
      "rotation_deg: [180, 0, 0]}}, material: {{texture: speckle, speckle_size_mm: 0.2}}}}\n",
      z_mm);
}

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

}  // namespace

Pair RenderPair(const sim::Scene& scene, int frame, sim::Frame* gt) {
  auto renderer = sim::MakeEmbreeRenderer(scene);
  sim::Frame f = renderer->Render(frame);
  Pair p{f.left().rgb, f.right().rgb};
  if (gt != nullptr) *gt = std::move(f);
  return p;
}

// Renders the calibration targets with the scene's rig and calibrates both models from the
// images alone, as a user would with the real microscope.
Calibrations Calibrate(const sim::Scene& base, const pipeline::SgbmOptions& sgbm,
                       const fs::path& out_dir, bool with_pinhole, const Log& log) {
  const sim::StereoRig rig(base.rig);
  const double zc = rig.convergence_distance_mm();
  const pipeline::BoardSpec board{{kBoardCols - 1, kBoardRows - 1}, kBoardSquareMm};
  sim::Scene board_base = base;
  board_base.render.samples_per_pixel = std::max(board_base.render.samples_per_pixel, 4);
  Calibrations c;
  // P_rho: boards in the convergence plane, turned in plane.
  std::vector<cv::Mat> boards;
  std::vector<std::string> names;
  for (int i = 0; i < 3; ++i) {
    const sim::Scene s =
        WithObjects(board_base, BoardYaml({2.0 * i - 2, 1.0 - i, zc}, {180, 0, 6.0 * i - 6}));
    boards.push_back(RenderPair(s, kCalibrationFrameBase + i).left);
    names.push_back(fmt::format("board_{}", i));
  }
  const pipeline::PixelSize px = pipeline::EstimatePixelSize(boards, names, board);
  pipeline::LinearModel& m = c.linear;
  m.p_rho_x_mm_per_px = px.p_rho_x_mm_per_px;
  m.p_rho_y_mm_per_px = px.p_rho_y_mm_per_px;
  m.cx_px = px.cx_px;
  m.cy_px = px.cy_px;
  m.width_px = boards[0].cols;
  m.height_px = boards[0].rows;
  // Vertical parallax of the raw pair, from a flat textured plate in the convergence plane.
  const Pair flat = RenderPair(WithObjects(base, PlateYaml(zc)), kCalibrationFrameBase + 30);
  m.vertical_parallax = pipeline::FitVerticalParallax(flat.left, flat.right, 3);
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(m);
  // h_rho: the plate on the stage, 0..10 mm in 1 mm steps around the convergence plane.
  std::vector<double> heights, disparities;
  for (int i = 0; i <= 10; ++i) {
    heights.push_back(i);
    const Pair p =
        RenderPair(WithObjects(base, PlateYaml(zc + 5 - i)), kCalibrationFrameBase + 10 + i);
    disparities.push_back(
        pipeline::MedianDisparity(pipeline::ComputeDisparity(p.left, align.Apply(p.right), sgbm),
                                  pipeline::CentralRoi(p.left.size())));
  }
  const pipeline::DepthResponse resp = pipeline::FitDepthResponse(disparities, heights);
  m.h_rho_px_per_mm = resp.h_rho_px_per_mm;
  // Compensation: the same flat plate, row-aligned.
  {
    const cv::Mat z = pipeline::DepthMap(
        m, pipeline::ComputeDisparity(flat.left, align.Apply(flat.right), sgbm), false);
    m.compensation = pipeline::FitCompensation(z, 4, m.cx_px, m.cy_px);
  }
  pipeline::WriteLinearModel(out_dir / "calib_linear.yaml", m);
  c.report["linear"] = {{"P_rho_x_mm_per_px", m.p_rho_x_mm_per_px},
                        {"P_rho_y_mm_per_px", m.p_rho_y_mm_per_px},
                        {"h_rho_px_per_mm", m.h_rho_px_per_mm},
                        {"principal_point_px", {m.cx_px, m.cy_px}},
                        {"principal_point_source", px.principal_point_source},
                        {"step_fit_r2", resp.fit.r2},
                        {"step_fit_rmse_mm", resp.rmse_mm}};
  log(fmt::format("calibrated linear model: P_rho = ({:.6f}, {:.6f}) mm/px, h_rho = {:.4f} px/mm",
                  m.p_rho_x_mm_per_px, m.p_rho_y_mm_per_px, m.h_rho_px_per_mm));
  if (with_pinhole) {
    std::vector<cv::Mat> left, right;
    std::vector<std::string> pair_names;
    int k = 0;
    for (double rx : {-15.0, 0.0, 15.0}) {
      for (double ry : {-15.0, 0.0, 15.0}) {
        const sim::Scene s = WithObjects(
            board_base, BoardYaml({0.3 * k - 1.2, 0.2 * k - 0.8, zc + (k % 3) - 1},
                                  {180 + rx, ry, k - 4.0}, kWideCols, kWideRows, kWideSquareMm));
        const Pair p = RenderPair(s, kCalibrationFrameBase + 40 + k);
        left.push_back(p.left);
        right.push_back(p.right);
        pair_names.push_back(fmt::format("tilted_board_{}", k++));
      }
    }
    c.pinhole = pipeline::CalibratePinhole(
        left, right, pair_names,
        pipeline::BoardSpec{{kWideCols - 1, kWideRows - 1}, kWideSquareMm});
    pipeline::WritePinholeStereo(out_dir / "calib_pinhole.yaml", c.pinhole);
    c.report["pinhole"] = {
        {"rms_px", c.pinhole.rms},
        {"pairs_used", c.pinhole.used.size()},
        {"principal_point_source",
         {c.pinhole.principal_point_source_left, c.pinhole.principal_point_source_right}}};
    log(fmt::format("calibrated pinhole model from {} pairs: RMS {:.4f} px", c.pinhole.used.size(),
                    c.pinhole.rms));
  }
  return c;
}

namespace {

// Sample windows of the paper's figure: top-left, top-right, bottom-left, centre.
struct Position {
  const char* name;
  double fx, fy;
};
constexpr Position kPositions[] = {{"top_left", 0.2, 0.2},
                                   {"top_right", 0.8, 0.2},
                                   {"bottom_left", 0.2, 0.8},
                                   {"centre", 0.5, 0.5}};
constexpr int kWindowPx = 31;

cv::Rect Window(cv::Size s, const Position& p) {
  return {static_cast<int>(p.fx * s.width) - kWindowPx / 2,
          static_cast<int>(p.fy * s.height) - kWindowPx / 2, kWindowPx, kWindowPx};
}

// L.M. height (towards the camera, mm) at a window: minus the compensated lm depth.
double LinearHeight(const pipeline::LinearModel& m, const cv::Mat& disparity, const cv::Rect& w) {
  const double d = pipeline::MedianDisparity(disparity, w);
  const double cx = w.x + w.width / 2.0, cy = w.y + w.height / 2.0;
  return -m.Point(cx, cy, d, true).z();
}

// P.M.: the median 3-D point (rectified left frame) at a window of the rectified pair.
cv::Vec3d PinholePoint(const pipeline::PinholeStereo& s, const cv::Mat& disparity,
                       const cv::Rect& w) {
  const double d = pipeline::MedianDisparity(disparity, w);
  const double x = w.x + w.width / 2.0, y = w.y + w.height / 2.0;
  const cv::Matx44d q(s.Q);
  const cv::Vec4d h = q * cv::Vec4d(x, y, d, 1);
  return {h[0] / h[3], h[1] / h[3], h[2] / h[3]};
}

struct HeightScore {
  double r2 = 0, rmse = 0, mae = 0, slope = 0, intercept = 0;
};
HeightScore Score(const std::vector<double>& truth, const std::vector<double>& measured) {
  const pipeline::LineFit f = pipeline::FitLine(truth, measured);
  HeightScore s{f.r2, 0, 0, f.slope, f.intercept};
  for (size_t i = 0; i < truth.size(); ++i) {
    s.rmse += (measured[i] - truth[i]) * (measured[i] - truth[i]);
    s.mae += std::abs(measured[i] - truth[i]);
  }
  s.rmse = std::sqrt(s.rmse / truth.size());
  s.mae /= truth.size();
  return s;
}

// Step-height sequences: `heights` above the lowest plate position (deepest at zc + start).
struct StepRun {
  std::vector<double> truth;   // per sample
  std::vector<double> lm, pm;  // measured heights, relative to the first step's mean
  std::vector<std::vector<std::string>> rows;
};

StepRun RunSteps(const sim::Scene& base, const Calibrations& cal, const pipeline::SgbmOptions& sgbm,
                 const std::vector<double>& heights, double start_offset_mm, int captures,
                 bool with_pinhole, const Log& log) {
  const sim::StereoRig rig(base.rig);
  const double zc = rig.convergence_distance_mm();
  pipeline::RectifyMaps maps;
  if (with_pinhole) maps = pipeline::MakeRectifyMaps(cal.pinhole);
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const size_t np = std::size(kPositions);
  // raw[step][capture][position]
  std::vector<std::vector<std::vector<double>>> lm_raw(heights.size()), pm_raw(heights.size());
  cv::Vec3d normal(0, 0, -1);
  std::vector<cv::Vec3d> pm_ref(np, cv::Vec3d(0, 0, 0));
  for (size_t s = 0; s < heights.size(); ++s) {
    const sim::Scene scene = WithObjects(base, PlateYaml(zc + start_offset_mm - heights[s]));
    auto renderer = sim::MakeEmbreeRenderer(scene);
    for (int c = 0; c < captures; ++c) {
      const sim::Frame f = renderer->Render(static_cast<int>(s) * captures + c);
      const cv::Mat d = pipeline::ComputeDisparity(f.left().rgb, align.Apply(f.right().rgb), sgbm);
      std::vector<double> lm(np), pm(np);
      for (size_t k = 0; k < np; ++k)
        lm[k] = LinearHeight(cal.linear, d, Window(d.size(), kPositions[k]));
      if (with_pinhole) {
        cv::Mat rl, rr;
        cv::remap(f.left().rgb, rl, maps.left_x, maps.left_y, cv::INTER_LINEAR);
        cv::remap(f.right().rgb, rr, maps.right_x, maps.right_y, cv::INTER_LINEAR);
        const cv::Mat dr = pipeline::ComputeDisparity(rl, rr, sgbm);
        if (s == 0 && c == 0) {
          // The reference plane's normal, from the whole first capture.
          cv::Mat xyz;
          cv::reprojectImageTo3D(dr, xyz, cal.pinhole.Q, false, CV_32F);
          std::vector<cv::Point3f> pts;
          for (int y = 0; y < xyz.rows; y += 4) {
            for (int x = 0; x < xyz.cols; x += 4) {
              const cv::Vec3f p = xyz.at<cv::Vec3f>(y, x);
              if (std::isfinite(dr.at<float>(y, x)) && std::isfinite(p[2])) pts.emplace_back(p);
            }
          }
          cv::PCA pca(cv::Mat(pts).reshape(1), cv::noArray(), cv::PCA::DATA_AS_ROW);
          cv::Mat ev;
          pca.eigenvectors.row(2).convertTo(ev, CV_64F);
          normal = cv::Vec3d(ev.at<double>(0), ev.at<double>(1), ev.at<double>(2));
          if (normal[2] > 0) normal = -normal;  // towards the camera
        }
        for (size_t k = 0; k < np; ++k) {
          const cv::Vec3d p = PinholePoint(cal.pinhole, dr, Window(dr.size(), kPositions[k]));
          pm[k] = normal.dot(p);
        }
      }
      lm_raw[s].push_back(lm);
      pm_raw[s].push_back(pm);
    }
    log(fmt::format("step {}/{}: height {:.2f} mm", s + 1, heights.size(), heights[s]));
  }
  StepRun run;
  std::vector<double> lm0(np, 0), pm0(np, 0);
  for (int c = 0; c < captures; ++c) {
    for (size_t k = 0; k < np; ++k) {
      lm0[k] += lm_raw[0][c][k] / captures;
      pm0[k] += pm_raw[0][c][k] / captures;
    }
  }
  for (size_t s = 0; s < heights.size(); ++s) {
    for (int c = 0; c < captures; ++c) {
      for (size_t k = 0; k < np; ++k) {
        const double lm = lm_raw[s][c][k] - lm0[k], pm = pm_raw[s][c][k] - pm0[k];
        run.truth.push_back(heights[s] - heights[0]);
        run.lm.push_back(lm);
        run.pm.push_back(pm);
        run.rows.push_back({fmt::format("{}", s), fmt::format("{:.4f}", heights[s] - heights[0]),
                            kPositions[k].name, fmt::format("{}", c), fmt::format("{:.5f}", lm),
                            with_pinhole ? fmt::format("{:.5f}", pm) : std::string("")});
      }
    }
  }
  return run;
}

std::vector<double> Range(double lo, double step, int n) {
  std::vector<double> v;
  for (int i = 0; i < n; ++i) v.push_back(lo + step * i);
  return v;
}

void StepHeight(const sim::Scene& base, const ExperimentArgs& a, const Log& log) {
  const Calibrations cal = Calibrate(base, a.sgbm, a.out_dir, true, log);
  const std::vector<double> heights = Range(0, 0.5, 21);
  const StepRun run = RunSteps(base, cal, a.sgbm, heights, 5.0, a.captures, true, log);
  const HeightScore lm = Score(run.truth, run.lm), pm = Score(run.truth, run.pm);
  nlohmann::json j;
  j["linear"] = {{"r2", lm.r2}, {"rmse_mm", lm.rmse}, {"mae_mm", lm.mae}, {"slope", lm.slope}};
  j["pinhole"] = {{"r2", pm.r2}, {"rmse_mm", pm.rmse}, {"mae_mm", pm.mae}, {"slope", pm.slope}};
  j["calibration"] = cal.report;
  j["steps"] = heights.size();
  j["captures_per_step"] = a.captures;
  io::WriteJsonAtomic(a.json, j);
  WriteCsv(a.out_dir / "step_height.csv",
           {"step", "true_height_mm", "position", "capture", "lm_height_mm", "pm_height_mm"},
           run.rows);
  WritePlot(a.out_dir / "step_height.png", "Step height: measured vs stage height",
            "stage height (mm)", "measured height (mm)",
            {{"L.M. measurements", run.truth, run.lm, cv::Scalar(0, 0, 0), false},
             {"P.M. measurements", run.truth, run.pm, cv::Scalar(120, 120, 120), false},
             {fmt::format("L.M. fit (R2 {:.4f}, RMSE {:.3f} mm)", lm.r2, lm.rmse),
              {0, 10},
              {lm.intercept, lm.intercept + 10 * lm.slope},
              cv::Scalar(0, 0, 220),
              true},
             {fmt::format("P.M. fit (R2 {:.4f}, RMSE {:.3f} mm)", pm.r2, pm.rmse),
              {0, 10},
              {pm.intercept, pm.intercept + 10 * pm.slope},
              cv::Scalar(220, 0, 0),
              true}});
  log(
      fmt::format("step-height: L.M. R2 {:.5f} RMSE {:.4f} MAE {:.4f} mm; P.M. R2 {:.5f} RMSE "
                  "{:.4f} MAE {:.4f} mm",
                  lm.r2, lm.rmse, lm.mae, pm.r2, pm.rmse, pm.mae));
}

void Resolution(const sim::Scene& base, const ExperimentArgs& a, const Log& log) {
  const Calibrations cal = Calibrate(base, a.sgbm, a.out_dir, false, log);
  const std::vector<double> heights = Range(0, 0.05, 21);
  const StepRun run = RunSteps(base, cal, a.sgbm, heights, 0.5, a.captures, false, log);
  const HeightScore s = Score(run.truth, run.lm);
  // Adjacent steps are told apart when their means differ by more than twice the standard
  // error of the difference, in the right direction, at every position.
  const size_t np = std::size(kPositions);
  int told_apart = 0, pairs = 0;
  std::vector<double> step_mean(heights.size());
  for (size_t k = 0; k < np; ++k) {
    std::vector<double> mean(heights.size(), 0), var(heights.size(), 0);
    for (size_t i = 0; i < run.truth.size(); ++i) {
      const size_t step = i / (a.captures * np);
      if (i % np == k) mean[step] += run.lm[i] / a.captures;
    }
    for (size_t i = 0; i < run.truth.size(); ++i) {
      const size_t step = i / (a.captures * np);
      if (i % np == k)
        var[step] +=
            (run.lm[i] - mean[step]) * (run.lm[i] - mean[step]) / std::max(1, a.captures - 1);
    }
    for (size_t st = 0; st + 1 < heights.size(); ++st) {
      const double se = std::sqrt((var[st] + var[st + 1]) / a.captures);
      ++pairs;
      told_apart += (mean[st + 1] - mean[st]) > 2 * se;
    }
    if (kPositions[k].fx == 0.5) step_mean = mean;
  }
  nlohmann::json j;
  j["resolution"] = {{"r2", s.r2},
                     {"rmse_mm", s.rmse},
                     {"mae_mm", s.mae},
                     {"step_mm", 0.05},
                     {"adjacent_pairs", pairs},
                     {"adjacent_distinguished", told_apart},
                     {"distinguishable", told_apart == pairs}};
  j["calibration"] = cal.report;
  io::WriteJsonAtomic(a.json, j);
  WriteCsv(a.out_dir / "resolution.csv",
           {"step", "true_height_mm", "position", "capture", "lm_height_mm", "pm_height_mm"},
           run.rows);
  WritePlot(a.out_dir / "resolution.png", "Depth resolution: 0.05 mm steps", "stage height (mm)",
            "measured height (mm)",
            {{"L.M. measurements", run.truth, run.lm, cv::Scalar(0, 0, 0), false},
             {"centre, mean of captures", heights, step_mean, cv::Scalar(0, 150, 0), true},
             {fmt::format("fit (R2 {:.4f}, RMSE {:.4f} mm)", s.r2, s.rmse),
              {0, 1},
              {s.intercept, s.intercept + s.slope},
              cv::Scalar(0, 0, 220),
              true}});
  log(fmt::format("resolution: R2 {:.5f} RMSE {:.4f} mm; adjacent 0.05 mm steps told apart {}/{}",
                  s.r2, s.rmse, told_apart, pairs));
}

struct DepthScore {
  double rmse = 0, p95 = 0, valid_fraction = 0, offset = 0;
  size_t surface = 0, valid = 0;
};

// Per-pixel error of the lm depth against the ground-truth depth along rig z, over every pixel
// the right camera also sees; the constant d_e (unknown to the pipeline) is the median offset.
DepthScore ScoreDepth(const cv::Mat& z_lm, const cv::Mat& gt_rig_z, const cv::Mat& gt_disparity,
                      double zc, cv::Mat* error_map) {
  std::vector<double> diff;
  DepthScore s;
  for (int y = 0; y < z_lm.rows; ++y) {
    for (int x = 0; x < z_lm.cols; ++x) {
      if (!std::isfinite(gt_disparity.at<float>(y, x))) continue;
      ++s.surface;
      const float z = z_lm.at<float>(y, x);
      if (std::isfinite(z)) diff.push_back(z - (gt_rig_z.at<double>(y, x) - zc));
    }
  }
  s.valid = diff.size();
  s.valid_fraction = s.surface ? static_cast<double>(s.valid) / s.surface : 0;
  s.offset = Percentile(diff, 0.5);
  std::vector<double> abs_err;
  double sum2 = 0;
  for (double d : diff) {
    sum2 += (d - s.offset) * (d - s.offset);
    abs_err.push_back(std::abs(d - s.offset));
  }
  s.rmse = diff.empty() ? std::numeric_limits<double>::quiet_NaN() : std::sqrt(sum2 / diff.size());
  s.p95 = Percentile(abs_err, 0.95);
  if (error_map != nullptr) {
    *error_map = cv::Mat(z_lm.size(), CV_32F, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
    for (int y = 0; y < z_lm.rows; ++y) {
      for (int x = 0; x < z_lm.cols; ++x) {
        const float z = z_lm.at<float>(y, x);
        if (std::isfinite(z) && std::isfinite(gt_disparity.at<float>(y, x))) {
          error_map->at<float>(y, x) =
              static_cast<float>(z - (gt_rig_z.at<double>(y, x) - zc) - s.offset);
        }
      }
    }
  }
  return s;
}

// RMS of (estimate - truth) over pixels valid in both.
double DisparityRms(const cv::Mat& est, const cv::Mat& truth) {
  double s2 = 0;
  size_t n = 0;
  for (int y = 0; y < est.rows; ++y) {
    for (int x = 0; x < est.cols; ++x) {
      const float e = est.at<float>(y, x), t = truth.at<float>(y, x);
      if (std::isfinite(e) && std::isfinite(t)) {
        s2 += (e - t) * (e - t);
        ++n;
      }
    }
  }
  return n ? std::sqrt(s2 / n) : std::numeric_limits<double>::quiet_NaN();
}

void DepthMapExperiment(const sim::Scene& base, const ExperimentArgs& a, const Log& log) {
  const Calibrations cal = Calibrate(base, a.sgbm, a.out_dir, false, log);
  sim::Frame gt;
  const Pair p = RenderPair(base, 0, &gt);
  const sim::StereoRig rig(base.rig);
  // Ground truth along rig z for each left pixel.
  const sim::Intrinsics& in = rig.intrinsics(sim::Side::kLeft);
  cv::Mat rig_z(gt.left().depth_mm.size(), CV_64F,
                cv::Scalar(std::numeric_limits<double>::quiet_NaN()));
  for (int y = 0; y < rig_z.rows; ++y) {
    for (int x = 0; x < rig_z.cols; ++x) {
      const float z = gt.left().depth_mm.at<float>(y, x);
      Eigen::Vector3d ray;
      if (std::isfinite(z) && sim::PixelToRay(in, {x, y}, &ray)) {
        rig_z.at<double>(y, x) = (rig.rig_from_cam(sim::Side::kLeft) * (ray * z)).z();
      }
    }
  }
  const double zc = rig.convergence_distance_mm();
  pipeline::SgbmOptions plain = a.sgbm;
  plain.refine = false;
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const cv::Mat right_aligned = align.Apply(p.right);
  const cv::Mat d = pipeline::ComputeDisparity(p.left, right_aligned, a.sgbm);
  const cv::Mat d_plain = pipeline::ComputeDisparity(p.left, right_aligned, plain);
  const cv::Mat d_raw = pipeline::ComputeDisparity(p.left, p.right, a.sgbm);
  cv::Mat err;
  const DepthScore comp =
      ScoreDepth(pipeline::DepthMap(cal.linear, d, true), rig_z, gt.disparity_left, zc, &err);
  const DepthScore uncomp =
      ScoreDepth(pipeline::DepthMap(cal.linear, d, false), rig_z, gt.disparity_left, zc, nullptr);
  const DepthScore unrefined = ScoreDepth(pipeline::DepthMap(cal.linear, d_plain, true), rig_z,
                                          gt.disparity_left, zc, nullptr);
  const DepthScore unaligned = ScoreDepth(pipeline::DepthMap(cal.linear, d_raw, true), rig_z,
                                          gt.disparity_left, zc, nullptr);
  nlohmann::json j;
  j["depth"] = {{"rmse_mm", comp.rmse},
                {"p95_abs_mm", comp.p95},
                {"valid_fraction", comp.valid_fraction},
                {"rmse_uncompensated_mm", uncomp.rmse},
                {"p95_abs_uncompensated_mm", uncomp.p95},
                {"rmse_without_refinement_mm", unrefined.rmse},
                {"rmse_without_row_alignment_mm", unaligned.rmse},
                {"valid_fraction_without_row_alignment", unaligned.valid_fraction},
                {"offset_mm", comp.offset},
                {"surface_pixels", comp.surface}};
  j["disparity"] = {{"rmse_px", DisparityRms(d, gt.disparity_left)},
                    {"rmse_px_without_refinement", DisparityRms(d_plain, gt.disparity_left)},
                    {"rmse_px_without_row_alignment", DisparityRms(d_raw, gt.disparity_left)}};
  j["calibration"] = cal.report;
  io::WriteJsonAtomic(a.json, j);
  io::WriteFloatTiff(a.out_dir / "depth_error_mm.tiff", err);
  // Table and plot: error along the middle row, with and without compensation.
  const cv::Mat zc_map = pipeline::DepthMap(cal.linear, d, true),
                zu_map = pipeline::DepthMap(cal.linear, d, false);
  std::vector<double> xs, ec, eu;
  std::vector<std::vector<std::string>> rows;
  const int y = rig_z.rows / 2;
  for (int x = 0; x < rig_z.cols; x += 4) {
    if (!std::isfinite(gt.disparity_left.at<float>(y, x))) continue;
    const double truth = rig_z.at<double>(y, x) - zc;
    const double c = zc_map.at<float>(y, x) - comp.offset - truth,
                 u = zu_map.at<float>(y, x) - uncomp.offset - truth;
    xs.push_back(x);
    ec.push_back(c);
    eu.push_back(u);
    rows.push_back({fmt::format("{}", x), fmt::format("{}", y), fmt::format("{:.5f}", truth),
                    fmt::format("{:.5f}", c), fmt::format("{:.5f}", u)});
  }
  WriteCsv(a.out_dir / "depth_map.csv",
           {"x_px", "y_px", "true_depth_mm", "error_mm", "error_uncompensated_mm"}, rows);
  WritePlot(a.out_dir / "depth_map.png", "Depth error along the middle row", "x (px)", "error (mm)",
            {{"uncompensated", xs, eu, cv::Scalar(220, 0, 0), false},
             {"compensated", xs, ec, cv::Scalar(0, 0, 220), false}});
  log(fmt::format(
      "depth-map: RMSE {:.4f} mm (uncompensated {:.4f}, without refinement {:.4f}), p95 {:.4f} mm, "
      "valid {:.1f}%",
      comp.rmse, uncomp.rmse, unrefined.rmse, comp.p95, 100 * comp.valid_fraction));
}

}  // namespace

void RunBenchReconstruct(const BenchReconstructArgs& a, const Log& log) {
  if (a.repeats < 1) throw InputError(fmt::format("--repeats must be >= 1, got {}", a.repeats));
  const sim::Scene base = LoadSceneArgs(a.scene);
  pipeline::SgbmOptions o;  // defaults: 48 disparities from -24
  o.refine = false;         // the paper's pipeline; the refined figure is reported beside it
  const fs::path tmp = fs::temp_directory_path() / fmt::format("mscs_bench_{}", ::getpid());
  fs::create_directories(tmp);
  const Calibrations cal = Calibrate(base, o, tmp, false, [](const std::string&) {});
  fs::remove_all(tmp);
  const Pair p = RenderPair(base, 0);
  const cv::Mat gl = pipeline::ToGray8(p.left, "left"), gr = pipeline::ToGray8(p.right, "right");
  const int area = o.block_size * o.block_size;
  auto bare = cv::StereoSGBM::create(
      o.min_disparity, o.num_disparities, o.block_size, 8 * area, 32 * area, o.disp12_max_diff, 0,
      o.uniqueness_ratio, o.speckle_window, o.speckle_range, cv::StereoSGBM::MODE_SGBM_3WAY);
  pipeline::SgbmOptions refined = o;
  refined.refine = true;
  cv::Mat fixed;
  size_t points = 0;
  const pipeline::RowAlignment align =
      pipeline::MakeRowAlignment(cal.linear);  // once, as a live system would
  auto ours = [&](const pipeline::SgbmOptions& opt) {
    // Grey first, so that the row alignment resamples one channel, not three.
    const cv::Mat left_gray = pipeline::ToGray8(p.left, "left");
    const cv::Mat d = pipeline::ComputeDisparity(
        left_gray, align.Apply(pipeline::ToGray8(p.right, "right")), opt);
    points = pipeline::ReconstructCloud(cal.linear, d, p.left, true).points_mm.size();
  };
  bare->compute(gl, gr, fixed);  // warm-up
  ours(o);
  std::vector<double> t_bare, t_ours, t_refined;
  for (int i = 0; i < a.repeats; ++i) {
    t_bare.push_back(Seconds([&] { bare->compute(gl, gr, fixed); }));
    t_ours.push_back(Seconds([&] { ours(o); }));
    t_refined.push_back(Seconds([&] { ours(refined); }));
  }
  const double b = Median(t_bare), ou = Median(t_ours), r = Median(t_refined);
  nlohmann::json j;
  j["reconstruct"] = {{"fps", 1 / ou},
                      {"ratio_to_raw_sgbm", ou / b},
                      {"median_ms", ou * 1e3},
                      {"raw_sgbm_fps", 1 / b},
                      {"raw_sgbm_median_ms", b * 1e3},
                      {"fps_refined", 1 / r},
                      {"ratio_to_raw_sgbm_refined", r / b},
                      {"points", points},
                      {"width", p.left.cols},
                      {"height", p.left.rows},
                      {"num_disparities", o.num_disparities},
                      {"block_size", o.block_size},
                      {"mode", o.mode},
                      {"repeats", a.repeats},
                      {"threads", cv::getNumThreads()}};
  io::WriteJsonAtomic(a.json, j);
  log(
      fmt::format("reconstruct: {:.1f} fps ({:.1f} ms), bare SGBM {:.1f} ms, ratio {:.3f}; with "
                  "refinement {:.1f} fps "
                  "(ratio {:.3f})",
                  1 / ou, ou * 1e3, b * 1e3, ou / b, 1 / r, r / b));
}

void RunExperiment(const std::string& name, const ExperimentArgs& a, const Log& log) {
  if (name != "step-height" && name != "resolution" && name != "depth-map") {
    throw InputError(
        fmt::format("unknown experiment '{}': step-height, resolution or depth-map", name));
  }
  a.sgbm.Check();
  if (a.captures < 2) throw InputError(fmt::format("--captures must be >= 2, got {}", a.captures));
  if (a.json.empty()) throw InputError("--json is required");
  const sim::Scene base = LoadSceneArgs(a.scene);
  std::error_code ec;
  fs::create_directories(a.out_dir, ec);
  if (ec)
    throw InputError(
        fmt::format("cannot create output folder '{}': {}", a.out_dir.string(), ec.message()));
  if (name == "step-height") StepHeight(base, a, log);
  if (name == "resolution") Resolution(base, a, log);
  if (name == "depth-map") DepthMapExperiment(base, a, log);
}

}  // namespace twin::validation
