// The stereo pipeline end to end: the paper's experiments on the twin against their minimums, and
// the calibration and reconstruction commands on rendered image files.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/linear_calibration.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/renderer.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"
#include "test_util.hpp"
#include "validation/bench/bench.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/specular.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/stereo/stereo_files.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::ReadTestScene;
using testing::TempDir;

const validation::Log kQuiet = [](const std::string&) {};

validation::ExperimentOptions Options(const TempDir& dir) {
  validation::ExperimentOptions o;
  o.out_dir = dir.path();
  return o;
}

TEST(Experiments, StepHeightMeetsTheMinimums) {
  TempDir dir;
  const validation::StepHeightResult r =
      validation::RunStepHeight(sim::LoadDefaultScene({}), Options(dir), kQuiet);
  const nlohmann::json j = validation::ToJson(r);
  RecordProperty("linear", j.at("linear").dump());
  RecordProperty("pinhole", j.at("pinhole").dump());
  std::printf("step-height: linear %s pinhole %s\n", j.at("linear").dump().c_str(),
              j.at("pinhole").dump().c_str());
  EXPECT_GE(r.linear.r2, 0.999);
  EXPECT_LT(r.linear.rmse_mm, 0.14);  // the paper's accuracy requirement
  EXPECT_GT(r.pinhole.r2, 0.99);      // a well-calibrated pinhole model holds too
  for (const char* f : {"step_height.png", "step_height.gp", "step_height.dat", "step_height.csv",
                        "calib_linear.yaml", "calib_pinhole.yaml"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / f)) << f;
  }
}

TEST(Experiments, ResolutionTellsAdjacentStepsApart) {
  TempDir dir;
  const validation::ResolutionResult r =
      validation::RunResolution(sim::LoadDefaultScene({}), Options(dir), kQuiet);
  std::printf("resolution: %s\n", validation::ToJson(r).at("resolution").dump().c_str());
  EXPECT_LE(r.fit.rmse_mm, 0.02);
  EXPECT_EQ(r.adjacent_pairs, 80);  // 4 positions x 20 adjacent pairs
  EXPECT_TRUE(r.distinguishable());
  EXPECT_TRUE(std::filesystem::exists(dir / "resolution.png"));
}

TEST(Experiments, DepthMapWithCompensationAndRefinement) {
  TempDir dir;
  const validation::DepthMapResult r =
      validation::RunDepthMap(sim::LoadDefaultScene({}), Options(dir), kQuiet);
  const nlohmann::json j = validation::ToJson(r);
  std::printf("depth-map: %s %s\n", j.at("depth").dump().c_str(), j.at("disparity").dump().c_str());
  EXPECT_GE(r.valid_fraction, 0.85);
  EXPECT_LE(r.rmse_mm, 0.10);
  EXPECT_LT(r.rmse_mm, 0.5 * r.rmse_uncompensated_mm);
  // The sub-pixel refinement beats SGBM's own parabola fit against the exact disparity.
  EXPECT_LT(r.disparity_rmse_px, r.disparity_rmse_px_without_refinement);
  EXPECT_TRUE(std::filesystem::exists(dir / "depth_map.png"));
  EXPECT_TRUE(std::filesystem::exists(dir / "depth_error_mm.tiff"));
}

// Wet bone (the specimen's specular weight 0.8, the dataset's wettest): plain matching breaks
// (issue 14's reflections), the sheen options with the left-right consistency check hold the
// depth RMSE within 0.06 mm at 85% valid pixels or more. Dry bone (0) is the reference.
TEST(Experiments, SpecularSweepWetBoneWithTheConsistencyCheck) {
  constexpr double kWetRmseMm = 0.06, kWetValid = 0.85;
  TempDir plain_dir, checked_dir;
  validation::SpecularOptions o;
  o.specular = {0, 0.8};
  o.shininess = {60};
  o.out_dir = plain_dir.path();
  const validation::SpecularResult plain =
      validation::RunSpecularSweep(sim::LoadDefaultScene({}), o, kQuiet);
  o.out_dir = checked_dir.path();
  o.sgbm.highpass_sigma_px = 5;
  o.sgbm.refine_offset = true;
  o.sgbm.consistency_max_dn = 3;
  const validation::SpecularResult checked =
      validation::RunSpecularSweep(sim::LoadDefaultScene({}), o, kQuiet);
  std::printf("specular: plain %s\nchecked %s\n", validation::ToJson(plain)["cells"].dump().c_str(),
              validation::ToJson(checked)["cells"].dump().c_str());
  ASSERT_EQ(plain.cells.size(), 2u);
  ASSERT_EQ(checked.cells.size(), 2u);
  EXPECT_EQ(checked.wettest.specular, 0.8);
  EXPECT_GT(plain.wettest.rmse_mm, kWetRmseMm);  // the case is worth testing
  EXPECT_LE(checked.wettest.rmse_mm, kWetRmseMm);
  EXPECT_GE(checked.wettest.valid_fraction, kWetValid);
  EXPECT_LE(checked.cells[0].rmse_mm, kWetRmseMm);  // and dry bone stays fine
  for (const char* f : {"specular.csv", "specular_rmse.png", "specular_valid.png",
                        "cells/s0.8_n60/depth_map.png"}) {
    EXPECT_TRUE(std::filesystem::exists(checked_dir / f)) << f;
  }
  o.shininess = {};
  EXPECT_THROW(validation::RunSpecularSweep(sim::LoadDefaultScene({}), o, kQuiet), InputError);
  o.shininess = {60};
  o.object = 7;
  EXPECT_THROW(validation::RunSpecularSweep(sim::LoadDefaultScene({}), o, kQuiet), InputError);
}

// The objects of a scene of tests/data/scenes/, placed by overrides.
struct ObjectScene {
  std::string file;
  std::vector<std::string> overrides;
};

// Renders the left and right images of the default scene with the objects of `objects` instead of
// its own to dir/name_{left,right}.png.
std::pair<std::filesystem::path, std::filesystem::path> RenderFiles(const TempDir& dir,
                                                                    const std::string& name,
                                                                    const ObjectScene& objects,
                                                                    int frame) {
  sim::Scene s = sim::LoadDefaultScene();
  s.objects = sim::ParseScene(ReadTestScene(objects.file), "t", ".", objects.overrides).objects;
  s.render.samples_per_pixel = 4;
  const sim::Frame f = sim::MakeEmbreeRenderer(s)->Render(frame);
  const auto l = dir / (name + "_left.png"), r = dir / (name + "_right.png");
  cv::imwrite(l.string(), f.left().rgb);
  cv::imwrite(r.string(), f.right().rgb);
  return {l, r};
}

ObjectScene Board(double x, double y, double z, double rx, double ry, double rz) {
  return {"calibration_board.yaml",
          {fmt::format("objects.0.pose.translation_mm=[{}, {}, {}]", x, y, z),
           fmt::format("objects.0.pose.rotation_deg=[{}, {}, {}]", rx, ry, rz)}};
}

ObjectScene Plate(double z) {
  return {"calibration_plate.yaml", {fmt::format("objects.0.pose.translation_mm=[0, 0, {}]", z)}};
}

TEST(Commands, CalibrateBothModelsAndReconstructFromFiles) {
  TempDir dir;
  const double zc = 499.82;
  validation::CalibratePinholeArgs pin;
  int k = 0;
  for (double rx : {-12.0, 0.0, 12.0}) {
    for (double ry : {-12.0, 12.0}) {
      const auto [l, r] = RenderFiles(dir, fmt::format("board{}", k),
                                      Board(0, 0, zc + k % 2, 180 + rx, ry, k), 10 + k);
      pin.left.push_back(l);
      pin.right.push_back(r);
      ++k;
    }
  }
  // A pair without a board: reported, and calibration goes on with the rest.
  const auto [pl, pr] = RenderFiles(dir, "noboard", Plate(zc), 50);
  pin.left.push_back(pl);
  pin.right.push_back(pr);
  pin.board = "14x7";
  pin.square_mm = 4;
  pin.out = dir / "pinhole.yaml";
  std::vector<std::string> lines;
  validation::RunCalibratePinhole(pin, [&](const std::string& l) { lines.push_back(l); });
  ASSERT_FALSE(lines.empty());
  EXPECT_THAT(lines.front(), HasSubstr("noboard_left.png"));
  // OpenCV's stereo sample names.
  const std::string text = io::ReadFile(pin.out);
  for (const char* key :
       {"K1:", "D1:", "K2:", "D2:", "R:", "T:", "R1:", "R2:", "P1:", "P2:", "Q:", "rms:"}) {
    EXPECT_THAT(text, HasSubstr(key)) << key;
  }
  const pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(pin.out);
  EXPECT_LT(s.rms, 0.5);
  // True baseline of the default rig: 2 * 503.57 * sin(7 deg) = 122.74 mm.
  EXPECT_NEAR(cv::norm(s.T), 122.74, 1.5);

  validation::CalibrateLinearArgs lin;
  lin.board_left = {pin.left[2], pin.left[3], pl};  // the boards not tilted about x
  lin.board = "14x7";
  lin.square_mm = 4;
  for (int i = 0; i <= 4; ++i) {
    const auto [l, r] = RenderFiles(dir, fmt::format("step{}", i), Plate(zc + 2 - i), 60 + i);
    lin.step_left.push_back(l);
    lin.step_right.push_back(r);
    lin.heights_mm.push_back(i);
  }
  std::tie(lin.flat_left, lin.flat_right) = RenderFiles(dir, "flat", Plate(zc), 70);
  lin.out = dir / "linear.yaml";
  lin.json = dir / "linear.json";
  validation::RunCalibrateLinear(lin, kQuiet);
  const nlohmann::json report = io::ReadJson(lin.json);
  EXPECT_EQ(report.at("boards_failed").size(), 1u);
  // P_rho along y: 73.85 mm / 960 px at the working distance (the board plane here).
  EXPECT_NEAR(report.at("P_rho_y_mm_per_px").get<double>(), 73.85 / 960, 0.0005);
  EXPECT_NEAR(report.at("h_rho_px_per_mm").get<double>(), -3.168, 0.03);

  for (const auto& calib : {lin.out, pin.out}) {
    validation::ReconstructArgs rec;
    std::tie(rec.left, rec.right) = RenderFiles(dir, "scene", Plate(zc - 1), 80);
    rec.calib = calib;
    rec.out_dir = dir / ("rec_" + calib.stem().string());
    validation::RunReconstruct(rec, kQuiet);
    EXPECT_TRUE(std::filesystem::exists(rec.out_dir / "cloud.ply"));
    EXPECT_GT(std::filesystem::file_size(rec.out_dir / "cloud.ply"), 100000u);
    EXPECT_TRUE(std::filesystem::exists(rec.out_dir / "disparity.tiff"));
  }
}

TEST(Commands, ClearErrors) {
  TempDir dir;
  cv::imwrite((dir / "a.png").string(), cv::Mat(40, 60, CV_8UC3, cv::Scalar(1, 2, 3)));
  cv::imwrite((dir / "b.png").string(), cv::Mat(40, 64, CV_8UC3, cv::Scalar(1, 2, 3)));
  testing::WriteText(dir / "junk.png", "not an image");
  auto error_of = [](const std::function<void()>& f) -> std::string {
    try {
      f();
    } catch (const InputError& e) {
      return e.what();
    }
    return "";
  };
  validation::DisparityArgs d{dir / "a.png", dir / "b.png", dir / "d.tiff", {}};
  EXPECT_THAT(error_of([&] { validation::RunDisparity(d, kQuiet); }), HasSubstr("b.png' is 64x40"));
  d.right = dir / "junk.png";
  EXPECT_THAT(error_of([&] { validation::RunDisparity(d, kQuiet); }), HasSubstr("junk.png"));
  d.right = dir / "missing.png";
  EXPECT_THAT(error_of([&] { validation::RunDisparity(d, kQuiet); }), HasSubstr("missing.png"));
  testing::WriteText(dir / "calib.yaml", "%YAML:1.0\n---\nmodel: pinhole\nK1: 1\n");
  validation::ReconstructArgs r;
  r.left = r.right = dir / "a.png";
  r.calib = dir / "calib.yaml";
  r.out_dir = dir / "out";
  EXPECT_THAT(error_of([&] { validation::RunReconstruct(r, kQuiet); }), HasSubstr("calib.yaml"));
  validation::CalibratePinholeArgs p{{dir / "a.png", dir / "a.png", dir / "a.png"},
                                     {dir / "a.png", dir / "a.png", dir / "a.png"},
                                     "9x6",
                                     1.0,
                                     dir / "p.yaml",
                                     {},
                                     {},
                                     {},
                                     {}};
  EXPECT_THAT(error_of([&] { validation::RunCalibratePinhole(p, kQuiet); }), HasSubstr("a.png"));
  // Stage images without heights for each pair are refused before anything is read.
  validation::CalibratePinholeArgs q = p;
  q.stage_left = {dir / "a.png", dir / "a.png", dir / "a.png"};
  q.stage_right = q.stage_left;
  q.heights_mm = {0, 3};
  EXPECT_THAT(error_of([&] { validation::RunCalibratePinhole(q, kQuiet); }),
              HasSubstr("3 --stage-left, 3 --stage-right and 2 --heights-mm"));
  EXPECT_FALSE(std::filesystem::exists(dir / "d.tiff"));
  EXPECT_FALSE(std::filesystem::exists(dir / "p.yaml"));
}

// `calibrate pinhole` with stage images, from image files as a user gives them: the boards and
// the speckled plate rendered with the sequence's rig, the plate on 30 mm of travel. The plate's
// distance from the perspective centres at height 0 is exact (rig z of the plate: the
// perspective centres lie at rig z = 0).
TEST(Commands, CalibratePinholeTakesItsScaleFromTheStage) {
  constexpr double kStageDistanceTolMm = 0.10;  // issue 14's end-to-end minimum
  constexpr double kFocalTol = 2e-4;            // the same 0.1 mm at 500 mm, relative
  TempDir dir;
  const sim::Scene base = sim::LoadSequenceScene({});
  const double zc = sim::StereoRig(base.rig).convergence_distance_mm();
  sim::Scene boards = base;
  boards.render.samples_per_pixel = 4;
  validation::CalibratePinholeArgs a;
  auto write = [&](const validation::Pair& p, const std::string& name) {
    const std::filesystem::path l = dir / (name + "_L.png"), r = dir / (name + "_R.png");
    cv::imwrite(l.string(), p.left);
    cv::imwrite(r.string(), p.right);
    return std::pair{l, r};
  };
  int n = 0;
  for (double rx : {-15.0, 0.0, 15.0}) {
    for (double ry : {-15.0, 0.0, 15.0}) {
      const std::string yaml = fmt::format(
          "  - {{name: board, type: checkerboard, squares: [15, 8], square_mm: 4, margin_mm: 4, "
          "pose: {{translation_mm: [{}, {}, {}], rotation_deg: [{}, {}, {}]}}}}\n",
          0.3 * n - 1.2, 0.2 * n - 0.8, zc + (n % 3) - 1, 180 + rx, ry, n - 4.0);
      const auto [l, r] =
          write(validation::RenderPair(validation::WithObjects(boards, yaml), 100040 + n),
                fmt::format("board{}", n));
      a.left.push_back(l);
      a.right.push_back(r);
      ++n;
    }
  }
  for (int i = 0; i <= 10; ++i) {
    const auto [l, r] = write(
        validation::RenderPair(
            validation::WithObjects(base, validation::PlateYaml(zc + 15 - 3 * i)), 100060 + i),
        fmt::format("plate{}", i));
    a.stage_left.push_back(l);
    a.stage_right.push_back(r);
    a.heights_mm.push_back(3 * i);
  }
  a.board = "14x7";
  a.square_mm = 4;
  a.out = dir / "pinhole.yaml";
  a.json = dir / "pinhole.json";
  validation::RunCalibratePinhole(a, kQuiet);
  const nlohmann::json j = io::ReadJson(a.json);
  for (int side = 0; side < 2; ++side) {
    EXPECT_NEAR(j.at("stage_distance_mm").at(side).get<double>(), zc + 15, kStageDistanceTolMm);
  }
  // With the distance right, the focal length is too (the boards fix f/Z): the renderer's
  // f (1 + m) / pitch, which the boards alone missed by 0.06% (README).
  const double f_true = sim::StereoRig(base.rig).intrinsics(sim::Side::kLeft).fx_px;
  const pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(a.out);
  std::printf("stage: %.4f / %.4f mm (exact %.4f), f %.3f / %.3f px (exact %.3f), scale %.6f\n",
              j.at("stage_distance_mm").at(0).get<double>(),
              j.at("stage_distance_mm").at(1).get<double>(), zc + 15, s.K1.at<double>(0, 0),
              s.K2.at<double>(0, 0), f_true, j.at("stage_scale").get<double>());
  EXPECT_NEAR(s.K1.at<double>(0, 0) / f_true, 1, kFocalTol);
  EXPECT_NEAR(s.K2.at<double>(0, 0) / f_true, 1, kFocalTol);
  EXPECT_THAT(io::ReadFile(a.out), HasSubstr("stage_scale"));
}

}  // namespace
}  // namespace twin

namespace twin {
namespace {

// The real Aloe pair (assets/stereo_aloe): bare SGBM gives the figures the data's README states
// (median 0.25 px on the known pixels, about 32% wrong by more than 2 px or invalid), so the
// benchmark scores as the world does; the pipeline's own figures are reported beside them.
TEST(StereoPair, AloeBareSgbmMatchesTheDatasFigures) {
  namespace fs = std::filesystem;
  testing::TempDir dir;
  validation::StereoPairOptions o;
  const fs::path assets = fs::path(TWIN_SOURCE_DIR) / "assets" / "stereo_aloe";
  o.left = assets / "aloeL.jpg";
  o.right = assets / "aloeR.jpg";
  o.truth = assets / "aloeGT.png";
  o.json = dir / "pair.json";
  o.repeats = 1;
  o.sgbm.min_disparity = 0;
  o.sgbm.num_disparities = 256;
  o.sgbm.block_size = 5;
  validation::RunBenchStereoPair(o, [](const std::string&) {});
  const nlohmann::json j = io::ReadJson(o.json).at("stereo_pair");
  constexpr double kMedianTolPx = 0.05, kBadTol = 0.04;  // the README's rounding and JPEG decoding
  EXPECT_NEAR(j.at("bare_median_abs_px").get<double>(), 0.25, kMedianTolPx);
  EXPECT_NEAR(j.at("bare_bad2").get<double>(), 0.32, kBadTol);
  EXPECT_TRUE(std::isfinite(j.at("bad2").get<double>()));
  EXPECT_GT(j.at("ms").get<double>(), 0);
  // Dense output (issue 14's real-pair minimum, the accuracy half; the time is the bench's):
  // filling along rows leaves at most 0.75 of bare SGBM's share wrong or invalid.
  constexpr double kFilledBadRatio = 0.75;
  o.sgbm.fill_invalid = true;
  o.sgbm.refine = false;
  validation::RunBenchStereoPair(o, [](const std::string&) {});
  const nlohmann::json f = io::ReadJson(o.json).at("stereo_pair");
  EXPECT_LE(f.at("bad2").get<double>(), kFilledBadRatio * f.at("bare_bad2").get<double>());
  // Matching the border columns SGBM leaves out (0.21 of bare SGBM's share measured): a fifth of
  // this image is the band the 0..256 search leaves out.
  constexpr double kFullWidthBadRatio = 0.30;
  o.sgbm.full_width = true;
  validation::RunBenchStereoPair(o, [](const std::string&) {});
  const nlohmann::json w = io::ReadJson(o.json).at("stereo_pair");
  EXPECT_LE(w.at("bad2").get<double>(), kFullWidthBadRatio * w.at("bare_bad2").get<double>());
  EXPECT_TRUE(w.at("full_width").get<bool>());
  // Mismatched sizes are one clear error.
  o.truth = assets / "aloeL.jpg";
  EXPECT_THROW(validation::RunBenchStereoPair(o, [](const std::string&) {}), InputError);
}

}  // namespace
}  // namespace twin
