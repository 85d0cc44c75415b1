// The command line on bad input: one clear line on stderr, a non-zero exit, no output written.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "cli_runner.hpp"
#include "test_util.hpp"

namespace twin {
namespace {

using testing::ExpectCleanFailure;
using ::testing::HasSubstr;
using testing::Q;
using testing::RenderMesh;
using testing::Result;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
using testing::TestData;
using testing::WriteText;

// `render` of the plate scene, the plate at 490 mm.
std::string RenderPlate() {
  return "render " + Q(TestData("scenes/plate.yaml")) +
         " --set 'objects.0.pose.translation_mm=[0, 0, 490]'";
}

TEST(Cli, UnknownKey) {
  TempDir dir;
  WriteText(dir / "s.yaml", "rig: {baseline_mm: 120, focal_mm: 75}\nobjects: [{type: plate}]\n");
  ExpectCleanFailure(dir, "render '" + (dir / "s.yaml").string() + "'",
                     "unknown key 'rig.focal_mm'");
  ExpectCleanFailure(dir, RenderPlate() + " --set rig.lens.fnumber=4",
                     "unknown key 'rig.lens.fnumber'");
}

TEST(Cli, MissingMeshFile) {
  TempDir dir;
  ExpectCleanFailure(dir, RenderMesh(dir / "skull.stl"), "skull.stl");
}

TEST(Cli, MeshWithNanVertices) {
  TempDir dir;
  WriteText(dir / "bad.obj", "v 0 0 0\nv 1 nan 0\nv 0 1 0\nf 1 2 3\n");
  ExpectCleanFailure(dir, RenderMesh(dir / "bad.obj"), "NaN");
}

TEST(Cli, MeshWithoutFaces) {
  TempDir dir;
  WriteText(
      dir / "empty.ply",
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float "
      "z\n"
      "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n");
  ExpectCleanFailure(dir, RenderMesh(dir / "empty.ply"), "empty.ply");
}

TEST(Cli, ZeroOrNegativeResolution) {
  TempDir dir;
  const std::string scene = RenderPlate();
  ExpectCleanFailure(dir, scene + " --set rig.sensor.width_px=0", "rig.sensor.width_px");
  ExpectCleanFailure(dir, scene + " --set rig.sensor.height_px=-1080", "rig.sensor.height_px");
  ExpectCleanFailure(dir, scene + " --set rig.sensor.binning=0", "rig.sensor.binning");
}

TEST(Cli, MissingSceneFileAndBadArguments) {
  TempDir dir;
  ExpectCleanFailure(dir, "render '" + (dir / "nope.yaml").string() + "'", "nope.yaml");
  ExpectCleanFailure(dir, "render --frames 0", "--frames");
}

TEST(Cli, RendersTheDefaultSceneWithProgress) {
  TempDir dir;
  const Result r = RunCli(dir, "render --out '" + (dir / "out").string() + "' --frames 2");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("frame 2/2"));
  for (const char* f :
       {"left.png", "right.png", "depth_left.tiff", "depth_right.tiff", "labels_left.png",
        "labels_right.png", "disparity_left.tiff", "vparallax_left.tiff", "normals_left.tiff",
        "gt_cloud_left.ply", "cameras.json", "poses.json"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / "out" / "frame_0001" / f)) << f;
  }
  // No temporary files or folders are left behind.
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir / "out")) {
    EXPECT_THAT(e.path().filename().string(), ::testing::Not(HasSubstr(".tmp"))) << e.path();
    EXPECT_THAT(e.path().filename().string(), ::testing::Not(HasSubstr(".partial"))) << e.path();
  }
  // --resume keeps finished frames.
  const Result again =
      RunCli(dir, "render --out '" + (dir / "out").string() + "' --frames 2 --resume");
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_THAT(again.err, HasSubstr("kept from an earlier run"));
}

// libtorch is a module of its own (pipeline/segmentation/torch_module.hpp), loaded by the
// commands that segment and by no other: the dynamic loader's own log (LD_DEBUG=files) says which
// files a process opened.
TEST(Cli, OnlyTheSegmentingCommandsLoadLibtorch) {
  TempDir dir;
  const std::string image = (dir / "i.png").string();
  cv::Mat bgr(64, 64, CV_8UC3);
  cv::randu(bgr, 0, 255);
  ASSERT_TRUE(cv::imwrite(image, bgr));
  const std::string model = std::string(TWIN_SOURCE_DIR) + "/assets/segmenter/model.pt";

  const Result help = RunCli(dir, "disparity --help", "LD_DEBUG=files");
  const std::string& help_log = help.err;
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_THAT(help_log, HasSubstr("libopencv_core"));  // the log is there
#if TWIN_LIBTORCH_AT_START
  // The sanitizer build runs these with libtorch preloaded (pipeline/CMakeLists.txt says why).
  EXPECT_THAT(help_log, HasSubstr("libtorch"));
#else
  EXPECT_THAT(help_log, ::testing::Not(HasSubstr("libtorch")));
#endif
  const std::string seg = "segment --model '" + model + "' --image '" + image + "' --out '" +
                          (dir / "labels.png").string() + "'";
  const Result seg_run = RunCli(dir, seg, "LD_DEBUG=files");
  const std::string& seg_log = seg_run.err;
  EXPECT_EQ(seg_run.exit_code, 0) << seg_log.substr(seg_log.size() -
                                                    std::min<size_t>(seg_log.size(), 2000));
  EXPECT_THAT(seg_log, HasSubstr("libtwin_segmenter_torch.so"));
  EXPECT_THAT(seg_log, HasSubstr("libtorch_cpu"));
  EXPECT_EQ(cv::imread((dir / "labels.png").string(), cv::IMREAD_UNCHANGED).size(), bgr.size());
  // A module path that is not there is one line naming it, and nothing is written.
  const Result bad = RunCli(dir,
                            "segment --model '" + model + "' --image '" + image + "' --out '" +
                                (dir / "labels2.png").string() + "'",
                            "MSCS_TWIN_TORCH_MODULE=/nonexistent/libtwin_segmenter_torch.so");
  const std::string& bad_err = bad.err;
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_EQ(std::count(bad_err.begin(), bad_err.end(), '\n'), 1) << bad_err;
  EXPECT_THAT(bad_err, HasSubstr("MSCS_TWIN_TORCH_MODULE '/nonexistent/"));
  EXPECT_FALSE(std::filesystem::exists(dir / "labels2.png"));
}

// pbrt's unused-parameter rule: a flag the chosen command does not read is an error, not ignored.
TEST(Cli, FlagsTheChosenCommandDoesNotReadAreErrors) {
  TempDir dir;
  const std::string json = " --json '" + (dir / "r.json").string() + "'";
  ExpectCleanFailure(dir, "experiment registration --captures 3" + json, "--captures");
  ExpectCleanFailure(dir, "experiment step-height --frames 3" + json, "--frames");
  ExpectCleanFailure(dir, "experiment depth-map --template-seed 1" + json, "--template-seed");
  ExpectCleanFailure(dir, "experiment depth-map --captures 4" + json, "--captures");
  ExpectCleanFailure(dir, "experiment no-such-thing" + json, "no-such-thing");
  ExpectCleanFailure(dir, "experiment step-height --captures 1" + json, "captures");
  ExpectCleanFailure(dir, "experiment registration --icp-gradient-neighbours 2" + json,
                     "--icp-gradient-neighbours must be -1 (all), 0 (the default) or >= 4, got 2");
  EXPECT_FALSE(std::filesystem::exists(dir / "r.json"));
}

}  // namespace
}  // namespace twin
