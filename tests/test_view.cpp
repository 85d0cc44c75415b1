// `mscs-twin view`: snapshots of real run folders rendered off-screen through an Xvfb the command
// starts itself (DISPLAY is unset here), the pinhole camera checked against the pinhole equation,
// and the one-line errors. Without Xvfb the snapshot tests fail, unless TWIN_ALLOW_NO_X=1.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <sstream>

#include "cli_runner.hpp"
#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/registration/register.hpp"
#include "test_util.hpp"
#include "validation/bench/register_table.hpp"
#include "validation/score/score.hpp"

namespace twin {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using testing::Q;
using testing::Result;
using testing::RunCli;
using testing::TempDir;

constexpr double kCentroidTolPx = 3;     // the bound for the model's projected centroid
constexpr double kMinSceneShare = 0.25;  // the RGB cloud fills much of the microscope's view
constexpr double kMinModelShare = 0.02;  // the skull is about 120 x 230 px of 960 x 540

bool HaveXvfb() {
  const char* path = std::getenv("PATH");
  std::istringstream dirs(path ? path : "");
  for (std::string d; std::getline(dirs, d, ':');) {
    if (!d.empty() && ::access((d + "/Xvfb").c_str(), X_OK) == 0) return true;
  }
  return false;
}

#define TWIN_REQUIRE_XVFB()                                                                   \
  do {                                                                                        \
    if (!HaveXvfb()) {                                                                        \
      const char* allow = std::getenv("TWIN_ALLOW_NO_X");                                     \
      if (allow != nullptr && std::string(allow) == "1")                                      \
        GTEST_SKIP() << "Xvfb is not installed (TWIN_ALLOW_NO_X=1)";                          \
      FAIL() << "Xvfb is not installed: apt-get install xvfb (or TWIN_ALLOW_NO_X=1 to skip)"; \
    }                                                                                         \
  } while (0)

// Pixels that differ from the background (the colour of the top-left corner, which every
// snapshot here leaves empty): their share and their centroid (px, pixel centres at integers).
struct Foreground {
  double share = 0;
  Eigen::Vector2d centroid = Eigen::Vector2d::Zero();
};
Foreground ForegroundOf(const cv::Mat& bgr) {
  const cv::Vec3b bg = bgr.at<cv::Vec3b>(0, 0);
  double n = 0;
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  for (int y = 0; y < bgr.rows; ++y) {
    for (int x = 0; x < bgr.cols; ++x) {
      const cv::Vec3b p = bgr.at<cv::Vec3b>(y, x);
      int d = 0;
      for (int k = 0; k < 3; ++k) d += std::abs(p[k] - bg[k]);
      if (d > 30) {
        sum += Eigen::Vector2d(x, y);
        ++n;
      }
    }
  }
  Foreground f;
  f.share = n / static_cast<double>(bgr.total());
  if (n > 0) f.centroid = sum / n;
  return f;
}

// Runs a snapshot and checks what every snapshot must be: exit 0, a PNG of the size asked for,
// and the Xvfb the command started gone afterwards (socket removed, process ended).
cv::Mat Snapshot(const TempDir& dir, const std::string& args, const fs::path& png, int width,
                 int height) {
  const Result r = RunCli(dir, "view " + args + " --snapshot " + Q(png));
  EXPECT_EQ(r.exit_code, 0) << args << "\n" << r.err;
  std::smatch m;
  if (std::regex_search(r.err, m, std::regex("started Xvfb :([0-9]+) \\(pid ([0-9]+)\\)"))) {
    EXPECT_FALSE(fs::exists("/tmp/.X11-unix/X" + m[1].str())) << "Xvfb left running: " << r.err;
    EXPECT_NE(::kill(std::stoi(m[2].str()), 0), 0) << "Xvfb process left: " << r.err;
  } else {
    ADD_FAILURE() << "no Xvfb started although DISPLAY is unset: " << r.err;
  }
  const cv::Mat img = cv::imread(png.string(), cv::IMREAD_COLOR);
  EXPECT_FALSE(img.empty()) << png;
  if (!img.empty()) {
    EXPECT_EQ(img.cols, width) << args;
    EXPECT_EQ(img.rows, height) << args;
  }
  return img;
}

// The left camera as the folder's files give it, read here without the viewer's code: K1 of
// calib_pinhole.yaml and the affine cam_left_from_lm' of result.json.
struct Camera {
  Eigen::Matrix3d k;
  Eigen::Affine3d cam_from_view;
  Eigen::Vector2d Project(const Eigen::Vector3d& p_in_view) const {
    const Eigen::Vector3d q = cam_from_view * p_in_view;
    return {k(0, 0) * q.x() / q.z() + k(0, 2), k(1, 1) * q.y() / q.z() + k(1, 2)};
  }
};
Camera ReadCamera(const fs::path& dir) {
  const pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(dir / "calib_pinhole.yaml");
  Camera c;
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) c.k(r, k) = s.K1.at<double>(r, k);
  }
  std::ifstream in(dir / "result.json");
  const nlohmann::json j = nlohmann::json::parse(in);
  const nlohmann::json& a = j.at("lm_to_camera").at("cam_left_from_lm");
  for (int r = 0; r < 4; ++r) {
    for (int k = 0; k < 4; ++k) c.cam_from_view.matrix()(r, k) = a.at(r).at(k).get<double>();
  }
  return c;
}

Eigen::Vector3d Centroid(const io::ColoredCloud& c) {
  Eigen::Vector3d s = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3f& p : c.points_mm) s += p.cast<double>();
  return s / static_cast<double>(c.points_mm.size());
}

TEST(ViewCli, SnapshotsOfARegistrationRunLookLikeTheMicroscopeAndPutTheModelWhereThePosePredicts) {
  TWIN_REQUIRE_XVFB();
  ::unsetenv("DISPLAY");  // the command's own Xvfb, as in CI
  TempDir dir;
  const fs::path exp = dir / "exp", rec = dir / "rec", frame = dir / "render" / "frame_0000";
  // The registration experiment on one frame: calibrations, Cloud B, Cloud A, estimate, truth.
  Result r = RunCli(dir, "experiment registration --frames 1 --methods R+Cs+Co --out " + Q(exp) +
                             " --json " + Q(dir / "exp.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  // The same frame through the separate commands: reconstruct (RGB cloud, Cloud B), register.
  r = RunCli(dir, "render '" TWIN_SOURCE_DIR "/scenes/skull_sequence.yaml' --frames 1 --out " +
                      Q(dir / "render"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = RunCli(dir, "reconstruct --left " + Q(frame / "left.png") + " --right " +
                      Q(frame / "right.png") + " --calib " + Q(exp / "calib_linear.yaml") +
                      " --labels " + Q(frame / "labels_left.png") + " --out " + Q(rec));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = RunCli(dir, "register --method R+Cs+Co --cloud " + Q(rec / "cloud_b.ply") + " --model " +
                      Q(exp / "cloud_a_same_skull.ply") + " --json " + Q(rec / "register.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;

  // Every layer of the reconstruct folder from the left camera: the microscope's image size and
  // most of its field covered.
  const cv::Mat rec_png = Snapshot(dir, Q(rec) + " --calib " + Q(exp), dir / "rec.png", 960, 540);
  EXPECT_GT(ForegroundOf(rec_png).share, kMinSceneShare);
  EXPECT_THAT(testing::Slurp(dir / "stderr"), HasSubstr("desheared into lm'"));
  // The experiment folder from a fitted view at another size, and from the left camera.
  EXPECT_GT(ForegroundOf(Snapshot(dir, Q(exp) + " --camera oblique --size 640x360",
                                  dir / "oblique.png", 640, 360))
                .share,
            5 * kMinModelShare);
  EXPECT_GT(ForegroundOf(Snapshot(dir, Q(exp), dir / "exp.png", 960, 540)).share, kMinModelShare);

  // The report of the experiment folder shows it as the viewer does, from the left camera.
  r = RunCli(dir, "report " + Q(exp) + " --out " + Q(dir / "report"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string md = testing::Slurp(dir / "report" / "report.md");
  EXPECT_THAT(md, HasSubstr("![view](figures_0/view.png)"));
  EXPECT_THAT(md, HasSubstr("left microscope camera"));
  const cv::Mat report_png = cv::imread((dir / "report" / "figures_0" / "view.png").string());
  ASSERT_FALSE(report_png.empty()) << md;
  EXPECT_EQ(report_png.cols, 960);
  EXPECT_GT(ForegroundOf(report_png).share, kMinModelShare);

  // The model layer alone from the left camera: its pixels' centroid lies where the pinhole
  // equation puts the placed model's centroid.
  const Camera cam = ReadCamera(exp);
  const auto est = validation::ReadPoseEstimates(exp / "estimates" / "same_skull_R+Cs+Co.json");
  ASSERT_TRUE(est.at(0).has_value());
  const io::ColoredCloud model = pipeline::ReadPly(exp / "cloud_a_same_skull.ply");
  const Eigen::Vector2d predicted = cam.Project(*est.at(0) * Centroid(model));
  const Foreground fg =
      ForegroundOf(Snapshot(dir, Q(exp) + " --layers estimate", dir / "model.png", 960, 540));
  EXPECT_GT(fg.share, kMinModelShare);
  EXPECT_LT((fg.centroid - predicted).norm(), kCentroidTolPx)
      << "rendered " << fg.centroid.transpose() << ", predicted " << predicted.transpose();

  // A camera of the test's own: the principal point 150 px right and 80 px up of the centre, a
  // flat disc of points (uniform in the image, so that its pixels' centroid is its centroid's
  // projection) placed off the axis by a register result that names it.
  const fs::path own = dir / "own";
  fs::create_directories(own);
  fs::copy_file(exp / "result.json", own / "result.json");
  pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(exp / "calib_pinhole.yaml");
  s.K1.at<double>(0, 2) += 150;
  s.K1.at<double>(1, 2) -= 80;
  pipeline::WritePinholeStereo(own / "calib_pinhole.yaml", s);
  io::ColoredCloud disc;
  for (double x = -2; x <= 2; x += 0.03) {
    for (double y = -2; y <= 2; y += 0.03) {
      if (x * x + y * y > 4) continue;
      disc.points_mm.emplace_back(x, y, 0);
      disc.rgb.push_back({200, 200, 200});
    }
  }
  io::WritePly(own / "disc.ply", disc);
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.translation() = Eigen::Vector3d(5, -3, 0.5);
  pose.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  nlohmann::json rows = nlohmann::json::array();
  for (int i = 0; i < 4; ++i) rows.push_back({pose(i, 0), pose(i, 1), pose(i, 2), pose(i, 3)});
  testing::WriteText(own / "register.json", nlohmann::json({{"target_from_source", rows},
                                                            {"model", (own / "disc.ply").string()},
                                                            {"success", true}})
                                                .dump());
  const Camera own_cam = ReadCamera(own);
  const Eigen::Vector2d own_predicted = own_cam.Project(pose.translation());
  const Foreground own_fg = ForegroundOf(Snapshot(dir, Q(own), dir / "own.png", 960, 540));
  EXPECT_LT((own_fg.centroid - own_predicted).norm(), kCentroidTolPx)
      << "rendered " << own_fg.centroid.transpose() << ", predicted " << own_predicted.transpose();
  // Twice the size: the same view, every pixel edge twice as far from the corner.
  const Foreground big =
      ForegroundOf(Snapshot(dir, Q(own) + " --size 1920x1080", dir / "big.png", 1920, 1080));
  EXPECT_LT((big.centroid - (2 * (own_predicted.array() + 0.5) - 0.5).matrix()).norm(),
            2 * kCentroidTolPx)
      << "rendered " << big.centroid.transpose();

  // An error after Xvfb started (the PNG's name is a folder) is one line, and Xvfb is stopped.
  fs::create_directories(dir / "taken.png");
  r = RunCli(dir, "view " + Q(own) + " --snapshot " + Q(dir / "taken.png"));
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("taken.png"));
  std::smatch m;
  ASSERT_TRUE(std::regex_search(r.err, m, std::regex("started Xvfb :([0-9]+)"))) << r.err;
  EXPECT_FALSE(fs::exists("/tmp/.X11-unix/X" + m[1].str())) << r.err;
}

// A folder without the viewer's files gets its report without a snapshot.
TEST(ViewCli, ReportOfAFolderWithoutViewerLayersHasNoSnapshot) {
  ::unsetenv("DISPLAY");
  TempDir dir;
  fs::create_directories(dir / "exp");
  testing::WriteText(dir / "exp" / "result.json", "{\"depth_map\": {\"rmse_mm\": 0.25}}");
  const Result r = RunCli(dir, "report " + Q(dir / "exp") + " --out " + Q(dir / "report"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string md = testing::Slurp(dir / "report" / "report.md");
  EXPECT_THAT(md, HasSubstr("depth_map.rmse_mm"));
  EXPECT_THAT(md, ::testing::Not(HasSubstr("view.png")));
  EXPECT_THAT(md, ::testing::Not(HasSubstr("snapshot")));
  EXPECT_FALSE(fs::exists(dir / "report" / "figures_0" / "view.png"));
}

// One line on stderr naming the input, and a non-zero exit.
void ExpectOneLineError(const TempDir& dir, const std::string& args, const std::string& names) {
  const Result r = RunCli(dir, args);
  EXPECT_NE(r.exit_code, 0) << args;
  EXPECT_LT(r.exit_code, 128) << "crashed: " << args;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << args << ":\n" << r.err;
  EXPECT_THAT(r.err, HasSubstr(names)) << args;
}

TEST(ViewCli, BadFoldersAndFilesAreOneLineErrors) {
  ::unsetenv("DISPLAY");
  TempDir dir;
  fs::create_directories(dir / "empty");
  ExpectOneLineError(dir, "view " + Q(dir / "empty"), "holds none of");
  ExpectOneLineError(dir, "view " + Q(dir / "empty") + " --snapshot " + Q(dir / "e.png"), "empty");
  EXPECT_FALSE(fs::exists(dir / "e.png"));
  ExpectOneLineError(dir, "view " + Q(dir / "nowhere"), "is not a folder");
  // A cloud that is not a PLY, a truncated one, a register result that is not JSON.
  fs::create_directories(dir / "bad");
  testing::WriteText(dir / "bad" / "cloud_b.ply", "not a cloud\n");
  ExpectOneLineError(dir, "view " + Q(dir / "bad") + " --snapshot " + Q(dir / "b.png"),
                     "cloud_b.ply");
  io::ColoredCloud c;
  for (int i = 0; i < 2000; ++i) {
    c.points_mm.emplace_back(i * 0.01f, 0, 0);
    c.rgb.push_back({1, 2, 3});
  }
  io::WritePly(dir / "whole.ply", c);
  const std::string bytes = testing::Slurp(dir / "whole.ply");
  fs::create_directories(dir / "cut");
  testing::WriteText(dir / "cut" / "cloud.ply", bytes.substr(0, bytes.size() / 2));
  ExpectOneLineError(dir, "view " + Q(dir / "cut") + " --snapshot " + Q(dir / "c.png"),
                     "cloud.ply");
  fs::create_directories(dir / "json");
  fs::copy_file(dir / "whole.ply", dir / "json" / "cloud_a.ply");
  testing::WriteText(dir / "json" / "register.json", "{\"target_from_source\": [[1, 0]");
  ExpectOneLineError(dir, "view " + Q(dir / "json") + " --snapshot " + Q(dir / "j.png"),
                     "register.json");
  testing::WriteText(dir / "json" / "register.json",
                     "{\"target_from_source\": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}");
  ExpectOneLineError(dir, "view " + Q(dir / "json") + " --snapshot " + Q(dir / "j.png"),
                     "target_from_source");
  // The window without a display; a camera the folder cannot give; options out of range.
  fs::create_directories(dir / "ok");
  fs::copy_file(dir / "whole.ply", dir / "ok" / "cloud.ply");
  ExpectOneLineError(dir, "view " + Q(dir / "ok"), "DISPLAY is unset");
  ExpectOneLineError(dir, "view " + Q(dir / "ok") + " --camera left --snapshot x.png",
                     "--camera left");
  ExpectOneLineError(dir, "view " + Q(dir / "ok") + " --size 10x5000 --snapshot x.png", "--size");
  ExpectOneLineError(dir, "view " + Q(dir / "ok") + " --layers rgb,bone --snapshot x.png",
                     "'bone'");
  ExpectOneLineError(dir, "view " + Q(dir / "ok") + " --snapshot " + Q(dir / "x.jpg"), ".png");
}

// Pixels within `tol` (sum over channels) of an RGB colour.
double ShareNear(const cv::Mat& bgr, const cv::Vec3b& rgb, int tol) {
  double n = 0;
  for (int y = 0; y < bgr.rows; ++y) {
    for (int x = 0; x < bgr.cols; ++x) {
      const cv::Vec3b p = bgr.at<cv::Vec3b>(y, x);
      n += std::abs(p[2] - rgb[0]) + std::abs(p[1] - rgb[1]) + std::abs(p[0] - rgb[2]) <= tol;
    }
  }
  return n / static_cast<double>(bgr.total());
}

// A box with random colours is symmetric under a half turn: `register` says so (exit 3, one line)
// and its JSON holds both poses; `view` shows the cloud it registered to, the model at the pose
// (white) and at the other pose (magenta).
TEST(ViewCli, AnAmbiguousRegisterResultShowsBothPosesBesideItsCloud) {
  TWIN_REQUIRE_XVFB();
  ::unsetenv("DISPLAY");
  TempDir dir;
  validation::TableCase c;
  c.shape = validation::TableShape::kBox;
  c.colour = validation::TableColour::kRandom;
  c.size_mm = 5;
  c.seed = 49;  // RegisterTable's case of these
  const validation::TableClouds clouds = validation::MakeTableClouds(c, 20000, {});
  io::WritePly(dir / "target.ply", clouds.target);
  io::WritePly(dir / "model.ply", clouds.model);
  const Result r = RunCli(dir, "register --cloud " + Q(dir / "target.ply") + " --model " +
                                   Q(dir / "model.ply") + " --json " + Q(dir / "register.json"));
  ASSERT_EQ(r.exit_code, 3) << r.err;
  EXPECT_THAT(r.err, HasSubstr("register: ambiguous:"));
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  const nlohmann::json j = nlohmann::json::parse(testing::Slurp(dir / "register.json"));
  EXPECT_TRUE(j.at("ambiguous").get<bool>());
  EXPECT_FALSE(j.at("success").get<bool>());
  const Eigen::Isometry3d a = validation::RigidFromJson(j.at("target_from_source"));
  const Eigen::Isometry3d b =
      validation::RigidFromJson(j.at("verification").at("second_target_from_source"));
  // The two poses: one is the truth, the other its half turn.
  const double to_truth =
      std::min(twin::geom::RotationErrorDeg(a.linear(), clouds.target_from_source.linear()),
               twin::geom::RotationErrorDeg(b.linear(), clouds.target_from_source.linear()));
  EXPECT_LT(to_truth, validation::kRightRotationDeg);
  EXPECT_NEAR(twin::geom::RotationErrorDeg(a.linear(), b.linear()), 180, 5);

  const cv::Mat png = Snapshot(dir, Q(dir.path()), dir / "ambiguous.png", 960, 540);
  EXPECT_THAT(testing::Slurp(dir / "stderr"), HasSubstr("other pose"));
  EXPECT_THAT(testing::Slurp(dir / "stderr"), HasSubstr("target cloud (register --cloud)"));
  EXPECT_GT(ShareNear(png, {255, 51, 230}, 90), 0.005) << "no magenta model";
  const cv::Mat second_only =
      Snapshot(dir, Q(dir.path()) + " --layers second", dir / "second.png", 960, 540);
  EXPECT_GT(ShareNear(second_only, {255, 51, 230}, 90), 0.005);
  EXPECT_EQ(ShareNear(second_only, {255, 255, 255}, 30), 0) << "the white model is hidden";
}

// A render folder: the frame's ground-truth cloud seen by its own left camera. The snapshot is
// the rendered image again where the surface was hit, and the labelled pixels carry their class's
// colour (points splat a little over their neighbours, hence the share and the tolerance).
TEST(ViewCli, RenderFolderShowsTheGroundTruthThroughItsLeftCamera) {
  TWIN_REQUIRE_XVFB();
  ::unsetenv("DISPLAY");
  TempDir dir;
  const fs::path render = dir / "r";
  ASSERT_EQ(RunCli(dir, "render " + Q(fs::path(TWIN_SOURCE_DIR) / "scenes" / "skull.yaml") +
                            " --frames 1 --out " + Q(render))
                .exit_code,
            0);
  const cv::Mat shot = Snapshot(dir, Q(render), dir / "v.png", 960, 540);
  ASSERT_FALSE(shot.empty());
  const cv::Mat labels =
      cv::imread((render / "frame_0000" / "labels_left.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(labels.size(), shot.size());
  constexpr int kColourTolerance = 40;       // sum of |B-G-R differences|
  constexpr double kMinLabelledShare = 0.8;  // of the labelled pixels
  double labelled = 0, matching = 0;
  for (int y = 0; y < labels.rows; ++y) {
    for (int x = 0; x < labels.cols; ++x) {
      const uint8_t l = labels.at<uint8_t>(y, x);
      if (l == 0) continue;
      ++labelled;
      const auto rgb = io::LabelColor8(l);
      const cv::Vec3b p = shot.at<cv::Vec3b>(y, x);
      const int d = std::abs(p[2] - rgb[0]) + std::abs(p[1] - rgb[1]) + std::abs(p[0] - rgb[2]);
      matching += d <= kColourTolerance;
    }
  }
  ASSERT_GT(labelled, 1000);
  EXPECT_GE(matching / labelled, kMinLabelledShare) << matching << " of " << labelled;
  // A frame that is not there is one line.
  ExpectOneLineError(dir, "view " + Q(render) + " --frame 3 --snapshot " + Q(dir / "n.png"),
                     "frame_0003");
}

}  // namespace
}  // namespace twin
