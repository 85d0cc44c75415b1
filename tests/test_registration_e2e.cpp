// Registration end to end: the register command on files, and the paper's registration experiment
// on the rendered sequence, scored against the exact ground-truth pose.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <Eigen/Geometry>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/register.hpp"
#include "pose_matchers.hpp"
#include "sim/scene.hpp"
#include "test_util.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/report/stats.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::TempDir;

// The issue's minimums for the same-skull case with rendered labels (R+Cs+Co) and for the
// template-to-individual case at bregma.
constexpr double kMaxMeanETMm = 0.10;
constexpr double kMaxMeanERDeg = 0.5;
constexpr double kMaxTemplateBregmaMm = 0.30;
constexpr double kMaxCameraETMm = 0.10;  // issue 14; the pinhole scale from the stage
// Issue 14's same-skull minimums over the sequence (0.035 mm / 0.24 deg with the ICP target's
// local colour gradients; 0.074 / 0.43 with gradients over the whole normal neighbourhood).
constexpr double kIssue14ETMm = 0.05, kIssue14ERDeg = 0.25;
constexpr double kCliPoseTolMm = 0.02;  // a noise-free view of the model itself
constexpr double kCliPoseTolDeg = 0.002 * 180 / std::numbers::pi;

int RunCli(const std::string& args, std::string* out, std::string* err, const TempDir& dir) {
  const std::string cmd = std::string("'") + TWIN_CLI_PATH + "' " + args + " >'" +
                          (dir / "o.txt").string() + "' 2>'" + (dir / "e.txt").string() + "'";
  const int status = std::system(cmd.c_str());
  auto slurp = [](const std::filesystem::path& p) {
    std::ifstream in(p);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  };
  *out = slurp(dir / "o.txt");
  *err = slurp(dir / "e.txt");
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

nlohmann::json ReadJson(const std::filesystem::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

TEST(RegisterCli, RegistersTheModelToAMovedViewOfItself) {
  TempDir dir;
  std::string out, err;
  ASSERT_EQ(
      RunCli("skull --seed 3 --grid 60 --texture-rows 128 --out '" + (dir / "skull").string() + "'",
             &out, &err, dir),
      0)
      << err;
  const io::ColoredCloud a = pipeline::ReadPly(dir / "skull" / "cloud_a.ply");
  ASSERT_GT(a.points_mm.size(), 10000u);
  Eigen::Isometry3d truth = Eigen::Isometry3d::Identity();
  truth.linear() = (Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitZ()) *
                    Eigen::AngleAxisd(std::numbers::pi, Eigen::Vector3d::UnitX()))
                       .toRotationMatrix();
  truth.translation() = Eigen::Vector3d(1, 2, -3);
  io::ColoredCloud b;
  for (size_t i = 0; i < a.points_mm.size(); ++i) {
    const Eigen::Vector3f& p = a.points_mm[i];
    if (a.labels[i] == 0 || p.y() < -6 || p.y() > 5) continue;  // the exposed part
    b.points_mm.push_back((truth * p.cast<double>()).cast<float>());
    b.rgb.push_back(a.rgb[i]);
    b.labels.push_back(a.labels[i]);
  }
  io::WritePly(dir / "b.ply", b);
  ASSERT_EQ(RunCli("register --method R+Cs+Co --cloud '" + (dir / "b.ply").string() +
                       "' --model '" + (dir / "skull" / "cloud_a.ply").string() + "' --json '" +
                       (dir / "r.json").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  const nlohmann::json j = ReadJson(dir / "r.json");
  ASSERT_TRUE(j.at("success").get<bool>()) << j.dump(2);
  Eigen::Isometry3d est = Eigen::Isometry3d::Identity();
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) est.matrix()(r, c) = j.at("target_from_source").at(r).at(c);
  }
  EXPECT_THAT(est, testing::PoseNear(truth, kCliPoseTolDeg, kCliPoseTolMm));
  EXPECT_THAT(out, HasSubstr("\"target_from_source\""));
  EXPECT_EQ(j.at("used").at("icp_gradient_neighbours").get<int>(), 16) << j.dump(2);
  // The gradients over every point of the normal's neighbourhood: the JSON says -1 (all), as the
  // flag does (one meaning for each value), and the pose is found too.
  ASSERT_EQ(RunCli("register --method R+Cs+Co --icp-gradient-neighbours -1 --cloud '" +
                       (dir / "b.ply").string() + "' --model '" +
                       (dir / "skull" / "cloud_a.ply").string() + "' --json '" +
                       (dir / "r_all.json").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  const nlohmann::json all = ReadJson(dir / "r_all.json");
  EXPECT_EQ(all.at("used").at("icp_gradient_neighbours").get<int>(), -1) << all.dump(2);
  ASSERT_TRUE(all.at("success").get<bool>()) << all.dump(2);

  // A tiny cloud is a result with a reason, not a crash; a missing file is one error line.
  io::ColoredCloud tiny;
  tiny.points_mm = {{0, 0, 0}, {1, 0, 0}};
  tiny.rgb = {{255, 0, 0}, {255, 0, 0}};
  io::WritePly(dir / "tiny.ply", tiny);
  ASSERT_EQ(RunCli("register --cloud '" + (dir / "tiny.ply").string() + "' --model '" +
                       (dir / "skull" / "cloud_a.ply").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  EXPECT_THAT(out, HasSubstr("\"success\": false"));
  EXPECT_THAT(out, HasSubstr("too few points"));
  EXPECT_EQ(RunCli("register --cloud '" + (dir / "nope.ply").string() + "' --model '" +
                       (dir / "tiny.ply").string() + "'",
                   &out, &err, dir),
            2);
  EXPECT_THAT(err, HasSubstr("nope.ply"));
  EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
  // A model too small to prepare is bad input (the pipeline's minimum), named by its file.
  EXPECT_EQ(RunCli("register --cloud '" + (dir / "b.ply").string() + "' --model '" +
                       (dir / "tiny.ply").string() + "'",
                   &out, &err, dir),
            2);
  EXPECT_THAT(err, HasSubstr("tiny.ply"));
  EXPECT_THAT(err, HasSubstr("at least 10"));
  EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
}

// With labels (R+Co, R+Cs+Co) both cases register every frame; a failure of any method carries
// one of the documented reasons.
void CheckMethods(const nlohmann::json& j) {
  const int frames = j.at("frames").get<int>();
  for (const nlohmann::json* c : {&j, &j.at("template")}) {
    for (const char* m : {"R", "R+Cs", "R+Co", "R+Cs+Co"}) {
      const nlohmann::json& t = c->at("methods").at(m);
      for (const nlohmann::json& f : t.at("failures")) {
        EXPECT_THAT(f.get<std::string>(),
                    ::testing::ContainsRegex("^frame [0-9]+: (too few points|no consensus|"
                                             "divergence|out of the orientation bounds|ambiguous|"
                                             "not verified)"))
            << m;
      }
    }
    for (const char* m : {"R+Co", "R+Cs+Co"}) {
      EXPECT_EQ(c->at("methods").at(m).at("successes").get<int>(), frames) << m;
      EXPECT_TRUE(c->at("methods").at(m).at("failures").empty()) << m;
    }
  }
}

TEST(RegistrationExperiment, SameSkullMeetsTheMinimumsOnTheFirstFrames) {
  TempDir dir;
  std::string out, err;
  ASSERT_EQ(RunCli("experiment registration --frames 4 --out '" + (dir / "reg").string() +
                       "' --json '" + (dir / "reg.json").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  const nlohmann::json j = ReadJson(dir / "reg.json");
  const nlohmann::json& best = j.at("methods").at("R+Cs+Co");
  EXPECT_EQ(best.at("successes").get<int>(), 4) << best.dump(2);
  EXPECT_LE(best.at("e_t_mm").at("mean").get<double>(), kMaxMeanETMm) << best.dump(2);
  EXPECT_LE(best.at("e_r_deg").at("mean").get<double>(), kMaxMeanERDeg) << best.dump(2);
  CheckMethods(j);
  for (const char* f : {"registration.csv", "registration_box_e_t_same_skull.png",
                        "registration_frames_template.png", "calib_linear.yaml"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / "reg" / f)) << f;
  }
  EXPECT_THAT(err, HasSubstr("R+Cs+Co"));

  // reconstruct --labels on the rendered files gives the experiment's Cloud B, point for point.
  const std::string frame = (dir / "render" / "frame_0000").string();
  ASSERT_EQ(RunCli("render '" TWIN_SOURCE_DIR "/scenes/skull_sequence.yaml' --frames 1 --out '" +
                       (dir / "render").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  ASSERT_EQ(RunCli("reconstruct --left '" + frame + "/left.png' --right '" + frame +
                       "/right.png' --calib '" + (dir / "reg" / "calib_linear.yaml").string() +
                       "' --labels '" + frame + "/labels_left.png' --out '" +
                       (dir / "rec").string() + "'",
                   &out, &err, dir),
            0)
      << err;
  const io::ColoredCloud from_files = pipeline::ReadPly(dir / "rec" / "cloud_b.ply");
  const io::ColoredCloud in_process = pipeline::ReadPly(dir / "reg" / "cloud_b_frame0.ply");
  EXPECT_GT(from_files.points_mm.size(), 3000u);  // the exposed parietals and sutures
  EXPECT_EQ(from_files.points_mm, in_process.points_mm);
  EXPECT_EQ(from_files.labels, in_process.labels);
  // A label image of another size, or not of class ids, is one clear error.
  cv::imwrite((dir / "small.png").string(), cv::Mat(10, 10, CV_8U, cv::Scalar(5)));
  for (const auto& [file, says] : {std::pair<std::string, std::string>{"small.png", "is 10x10 but"},
                                   {"reg/registration_box_e_t_same_skull.png", "single-channel"}}) {
    EXPECT_EQ(RunCli("reconstruct --left '" + frame + "/left.png' --right '" + frame +
                         "/right.png' --calib '" + (dir / "reg" / "calib_linear.yaml").string() +
                         "' --labels '" + (dir / file).string() + "' --out '" +
                         (dir / "rec2").string() + "'",
                     &out, &err, dir),
              2);
    EXPECT_THAT(err, HasSubstr(says)) << err;
    EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "rec2" / "cloud.ply"));
}

// The issue's figures are over the whole 105-frame sequence (about 4 minutes on 2 cores), asserted
// on the experiment's typed result.
TEST(RegistrationExperiment, FullSequenceMeetsTheMinimums) {
  TempDir dir;
  validation::RegistrationExperimentOptions o;
  o.out_dir = dir / "reg";
  const validation::RegistrationExperimentResult r = validation::RunRegistrationExperiment(
      sim::LoadSequenceScene({}), o, [](const std::string&) {});
  EXPECT_EQ(r.frames, 105);
  const validation::RegistrationTrack& best = r.Track("same_skull", "R+Cs+Co");
  EXPECT_EQ(best.successes(), 105u) << ::testing::PrintToString(best.failures);
  EXPECT_LE(validation::report::Summarise(best.e_t_mm).mean, kMaxMeanETMm);
  EXPECT_LE(validation::report::Summarise(best.e_r_deg).mean, kMaxMeanERDeg);
  EXPECT_LE(validation::report::Summarise(best.e_t_mm).mean, kIssue14ETMm);
  EXPECT_LE(validation::report::Summarise(best.e_r_deg).mean, kIssue14ERDeg);
  const validation::RegistrationTrack& templ = r.Track("template", "R+Cs+Co");
  EXPECT_EQ(templ.successes(), 105u) << ::testing::PrintToString(templ.failures);
  EXPECT_LE(validation::report::Summarise(templ.bregma_mm).mean, kMaxTemplateBregmaMm);
  // Removing the shear is a gain: the lm frame is 5x further from rigid than the desheared one.
  EXPECT_LT(r.lm_desheared_rigid_fit_rms_mm, 0.5 * r.lm_rigid_fit_rms_mm);
  EXPECT_LT(validation::report::Summarise(best.e_r_deg).mean,
            validation::report::Summarise(r.Track("same_skull", "R+Cs+Co sheared").e_r_deg).mean);
  // End to end in the left camera frame, through the calibrated lm-to-camera map (README: 0.26 mm
  // of depth offset before the pinhole model took its scale from the stage, 2.4 mm before its
  // principal point was fixed).
  EXPECT_LT(validation::report::Summarise(best.cam_e_t_mm).mean, kMaxCameraETMm);
  CheckMethods(validation::ToJson(r));
}

}  // namespace
}  // namespace twin
