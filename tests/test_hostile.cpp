// Hostile and broken input (docs/robustness.md, "Hostile input, limits and interrupted runs"):
// every case gives one line on stderr naming the input, a non-zero exit below 128 (no crash), no
// hang, no output of the failed command, and earlier results left as they were.
#include <fcntl.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "cli_runner.hpp"
#include "fmt/format.h"
#include "test_util.hpp"

namespace twin {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using testing::Q;
using testing::RenderMesh;
using testing::Result;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
using testing::WriteText;

std::string Head(const fs::path& p, size_t bytes) { return Slurp(p).substr(0, bytes); }

// One frame of the default scene and a one-frame registration experiment (calibration files and
// clouds), made once per build of the CLI in the build tree's test cache and shared by the suite's
// tests (ctest runs each in its own process; the experiment takes half a minute). An exclusive
// lock on the cache's hostile.lock: the first test makes them while the others wait, then each
// copies them into a folder of its own.
void CopySharedFixtures(const fs::path& to) {
  const fs::path root = TWIN_TEST_CACHE_DIR, dir = root / "hostile";
  fs::create_directories(root);
  const int fd = ::open((root / "hostile.lock").c_str(), O_CREAT | O_RDWR, 0644);
  ASSERT_GE(fd, 0) << root / "hostile.lock";
  ASSERT_EQ(::flock(fd, LOCK_EX), 0);
  std::error_code ec;
  const bool fresh = fs::exists(dir / "complete", ec) && fs::last_write_time(dir / "complete", ec) >
                                                             fs::last_write_time(TWIN_CLI_PATH, ec);
  if (!fresh) {
    fs::remove_all(dir, ec);
    fs::create_directories(dir);
    TempDir log;
    const Result render = RunCli(log, "render --frames 1 --out " + Q(dir / "render"));
    EXPECT_EQ(render.exit_code, 0) << render.err;
    const Result exp = RunCli(log, "experiment registration --frames 1 --methods R --out " +
                                       Q(dir / "exp") + " --json " + Q(dir / "exp.json"));
    EXPECT_EQ(exp.exit_code, 0) << exp.err;
    if (render.exit_code == 0 && exp.exit_code == 0) WriteText(dir / "complete", "ok\n");
  }
  if (fs::exists(dir / "complete")) {
    for (const char* f : {"render", "exp", "exp.json"})
      fs::copy(dir / f, to / f, fs::copy_options::recursive);
  }
  ::flock(fd, LOCK_UN);
  ::close(fd);
}

class Hostile : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir;
    CopySharedFixtures(dir_->path());
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static fs::path Render() { return *dir_ / "render"; }
  static fs::path Frame() { return Render() / "frame_0000"; }
  static fs::path Exp() { return *dir_ / "exp"; }
  static fs::path Calib() { return Exp() / "calib_linear.yaml"; }

  // Runs `args` (a command that is given no --out, or whose --out is `out`): one line naming
  // `names`, a clean non-zero exit, and `out` (when given) not created.
  void ExpectRefused(const std::string& args, const std::string& names, const fs::path& out = {}) {
    const Result r = RunCli(tmp_, args);
    EXPECT_NE(r.exit_code, 0) << args;
    EXPECT_LT(r.exit_code, 128) << "crashed: " << args;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr(names)) << args;
    if (!out.empty()) {
      EXPECT_FALSE(fs::exists(out)) << "output written for " << args;
    }
  }
  std::string Pair(const fs::path& left, const fs::path& right) {
    return "--left " + Q(left) + " --right " + Q(right);
  }

  TempDir tmp_;
  static TempDir* dir_;
};
TempDir* Hostile::dir_ = nullptr;

TEST_F(Hostile, BrokenImageFilesAreNamedWithWhatIsWrong) {
  const fs::path left = Frame() / "left.png", out = tmp_ / "d.tiff";
  WriteText(tmp_ / "zero.png", "");
  ExpectRefused("disparity " + Pair(tmp_ / "zero.png", left) + " --out " + Q(out),
                "'" + (tmp_ / "zero.png").string() + "': the file is empty", out);
  WriteText(tmp_ / "cut.png", Head(left, 3000));
  ExpectRefused("disparity " + Pair(left, tmp_ / "cut.png") + " --out " + Q(out), "truncated PNG",
                out);
  const std::string png = Slurp(left);
  WriteText(tmp_ / "noend.png", png.substr(0, png.size() - 12));  // all but IEND
  ExpectRefused("disparity " + Pair(tmp_ / "noend.png", left) + " --out " + Q(out),
                "truncated PNG (no IEND chunk)", out);
  WriteText(tmp_ / "text.png", "not an image at all\n");
  ExpectRefused("disparity " + Pair(tmp_ / "text.png", left) + " --out " + Q(out),
                "not a readable image", out);
  ExpectRefused("disparity " + Pair(tmp_.path(), left) + " --out " + Q(out), "it is a folder", out);
  ExpectRefused("disparity " + Pair(tmp_ / "none.png", left) + " --out " + Q(out),
                "'" + (tmp_ / "none.png").string() + "': no such file", out);
  // A truncated JPEG.
  std::vector<uchar> jpeg;
  cv::imencode(".jpg", cv::imread(left.string()), jpeg);
  WriteText(tmp_ / "cut.jpg", std::string(jpeg.begin(), jpeg.begin() + jpeg.size() / 2));
  ExpectRefused("disparity " + Pair(tmp_ / "cut.jpg", left) + " --out " + Q(out), "truncated JPEG",
                out);
}

TEST_F(Hostile, ImagesOfOtherSizesOrDepthsAreRefused) {
  const fs::path left = Frame() / "left.png", out = tmp_ / "d.tiff";
  cv::imwrite((tmp_ / "small.png").string(), cv::Mat(480, 640, CV_8UC3, cv::Scalar(90, 90, 90)));
  ExpectRefused("disparity " + Pair(left, tmp_ / "small.png") + " --out " + Q(out),
                "is 960x540 but", out);
  cv::imwrite((tmp_ / "g16.png").string(), cv::Mat(540, 960, CV_16U, cv::Scalar(900)));
  ExpectRefused("disparity " + Pair(tmp_ / "g16.png", tmp_ / "g16.png") + " --out " + Q(out),
                "is not 8-bit", out);
  // A float TIFF where an 8-bit image is expected.
  ExpectRefused("disparity " + Pair(Frame() / "depth_left.tiff", left) + " --out " + Q(out),
                "is not 8-bit", out);
  // The calibration is for another image size.
  std::string calib = Slurp(Calib());
  calib.replace(calib.find("width_px: 960"), 13, "width_px: 640");
  WriteText(tmp_ / "w640.yaml", calib);
  ExpectRefused("reconstruct " + Pair(left, Frame() / "right.png") + " --calib " +
                    Q(tmp_ / "w640.yaml") + " --out " + Q(tmp_ / "rec"),
                "is for 640x540 images", tmp_ / "rec");
}

TEST_F(Hostile, BrokenDepthTiffsAreRefusedByScore) {
  const std::string tiff = Slurp(Frame() / "depth_left.tiff");
  WriteText(tmp_ / "half.tiff", tiff.substr(0, tiff.size() / 2));
  ExpectRefused("score depth --frame " + Q(Frame()) + " --estimate " + Q(tmp_ / "half.tiff"),
                "half.tiff");
  WriteText(tmp_ / "zero.tiff", "");
  ExpectRefused("score depth --frame " + Q(Frame()) + " --estimate " + Q(tmp_ / "zero.tiff"),
                "the file is empty");
}

TEST_F(Hostile, BrokenCalibrationFilesAreRefusedAndEarlierResultsKept) {
  const std::string calib = Slurp(Calib());
  const fs::path rec = tmp_ / "rec";
  fs::create_directories(rec);
  WriteText(rec / "cloud.ply", "an earlier result\n");
  const std::string pair = Pair(Frame() / "left.png", Frame() / "right.png");
  auto refused = [&](const std::string& text, const std::string& names) {
    WriteText(tmp_ / "calib.yaml", text);
    ExpectRefused("reconstruct " + pair + " --calib " + Q(tmp_ / "calib.yaml") + " --out " + Q(rec),
                  names);
    EXPECT_EQ(Slurp(rec / "cloud.ply"), "an earlier result\n");
  };
  refused("", "is not OpenCV YAML");
  refused(calib.substr(0, 100), "has no field");
  std::string nan = calib;
  const size_t h = nan.find("h_rho_px_per_mm:");
  nan.replace(h, nan.find('\n', h) - h, "h_rho_px_per_mm: .nan");
  refused(nan, "h_rho is");
  std::string inf = calib;
  const size_t p = inf.find("P_rho_x_mm_per_px:");
  inf.replace(p, inf.find('\n', p) - p, "P_rho_x_mm_per_px: .inf");
  refused(inf, "P_rho_x is inf");
}

TEST_F(Hostile, BrokenOrDegenerateCloudsAreRefusedByRegister) {
  const fs::path cloud = Exp() / "cloud_b_frame0.ply", model = Exp() / "cloud_a_same_skull.ply";
  const std::string ply = Slurp(model);
  const size_t body = ply.find("end_header\n") + 11;
  auto refused = [&](const std::string& text, const std::string& names) {
    WriteText(tmp_ / "m.ply", text);
    ExpectRefused("register --cloud " + Q(cloud) + " --model " + Q(tmp_ / "m.ply") + " --json " +
                      Q(tmp_ / "r.json"),
                  names, tmp_ / "r.json");
  };
  refused("", "not a PLY file");
  refused(ply.substr(0, body - 20), "no vertex element or end_header");
  refused(ply.substr(0, body + (ply.size() - body) / 2), "truncated PLY");
  refused(ply.substr(0, body), "truncated PLY");
  const std::string ascii =
      "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\n"
      "property float z\nend_header\n";
  refused(fmt::format(fmt::runtime(ascii), 0), "has 0 points");
  refused(fmt::format(fmt::runtime(ascii), 1) + "0 0 0\n", "has 1 points");
  refused(fmt::format(fmt::runtime(ascii), 3) + "0 0 0\n1 2\n", "truncated PLY");
  // NaN and Inf coordinates are no points (PCL's convention): too few are left.
  refused(fmt::format(fmt::runtime(ascii), 3) + "nan 0 0\n1 inf 0\n0 0 1\n", "has 1 points");
}

// Options at extremes that once crashed (SIGSEGV in the renderer's teardown, an abort from
// inside SGBM's parallel loop, bad_alloc from RANSAC's draws): one line and exit 2 each, and
// nothing written.
TEST_F(Hostile, OptionsAtTheirExtremesAreRefusedWithOneLine) {
  const std::string pair = Pair(Frame() / "left.png", Frame() / "right.png");
  ExpectRefused("render --frames 1 --out " + Q(tmp_ / "r") + " --threads 100000",
                "--threads: 100000 is outside [0, 1024]", tmp_ / "r");
  ExpectRefused("disparity " + pair + " --out " + Q(tmp_ / "d.tiff") + " --threads 100000",
                "--threads", tmp_ / "d.tiff");
  // Outside the stated range at parse time; inside it, checked against the image.
  ExpectRefused("disparity " + pair + " --out " + Q(tmp_ / "d.tiff") + " --num-disparities 1000000",
                "--num-disparities: 1000000 is outside [16, 4096]", tmp_ / "d.tiff");
  ExpectRefused("disparity " + pair + " --out " + Q(tmp_ / "d.tiff") + " --num-disparities 4096",
                "do not fit the image's 960 px rows", tmp_ / "d.tiff");
  ExpectRefused("disparity " + pair + " --out " + Q(tmp_ / "d.tiff") + " --min-disparity -4000",
                "do not fit the image's", tmp_ / "d.tiff");
  ExpectRefused("disparity " + pair + " --out " + Q(tmp_ / "d.tiff") + " --highpass nan",
                "--highpass: nan is not a finite number in [0, 100]", tmp_ / "d.tiff");
  ExpectRefused("register --cloud " + Q(Exp() / "cloud_b_frame0.ply") + " --model " +
                    Q(Exp() / "cloud_a_same_skull.ply") + " --json " + Q(tmp_ / "r.json") +
                    " --ransac-iterations 1000000000",
                "--ransac-iterations: 1000000000 is outside [1, 10000000]", tmp_ / "r.json");
  // Inside it, RANSAC's draws against the memory limit: here 100 MB from the environment.
  ::setenv("MSCS_TWIN_MAX_MEMORY_MB", "100", 1);
  ExpectRefused("register --cloud " + Q(Exp() / "cloud_b_frame0.ply") + " --model " +
                    Q(Exp() / "cloud_a_same_skull.ply") + " --json " + Q(tmp_ / "r.json") +
                    " --ransac-iterations 10000000",
                "above the memory limit of 100 MB", tmp_ / "r.json");
  ::setenv("MSCS_TWIN_MAX_MEMORY_MB", "lots", 1);
  ExpectRefused("render --frames 1 --out " + Q(tmp_ / "r"), "MSCS_TWIN_MAX_MEMORY_MB='lots'",
                tmp_ / "r");
  ::unsetenv("MSCS_TWIN_MAX_MEMORY_MB");
  // Work too large for the disk, before anything is written.
  ExpectRefused("render --frames 10000000 --out " + Q(tmp_ / "r"),
                "render: 10000000 frames of 960x540 need about 269.6 TB (27.0 MB a frame)",
                tmp_ / "r");
  const std::string dataset = "dataset --config " +
                              Q(fs::path(TWIN_SOURCE_DIR) / "scenes" / "dataset.yaml") +
                              " --count 10000000 --out " + Q(tmp_ / "ds");
  ExpectRefused(dataset, "dataset: 10000000 samples of", tmp_ / "ds");
  // At --slurm too, before the folder, the specimens or any task (every task writes there).
  ExpectRefused(dataset + " --slurm --dry-run", "dataset: 10000000 samples of", tmp_ / "ds");
  // A file output that names a folder, before any work.
  ExpectRefused("register --cloud " + Q(Exp() / "cloud_b_frame0.ply") + " --model " +
                    Q(Exp() / "cloud_a_same_skull.ply") + " --json " + Q(tmp_.path()),
                "' is a folder: give a file name");
}

TEST_F(Hostile, BrokenMeshesAndVolumesAreRefused) {
  auto refused = [&](const std::string& name, const std::string& bytes, const std::string& names) {
    WriteText(tmp_ / name, bytes);
    ExpectRefused(RenderMesh(tmp_ / name) + " --out " + Q(tmp_ / "out"), names, tmp_ / "out");
  };
  refused("zero.stl", "", "zero.stl");
  refused("cut.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 ", "cut.obj");
  refused("nan.obj", "v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "nan.obj");
  refused("text.ply", "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n", "text.ply");
  // A micro-CT volume that is empty or cut short.
  WriteText(tmp_ / "zero.nii.gz", "");
  const std::string lm = " --landmarks " TWIN_SOURCE_DIR
                         "/assets/mouse_ct/strains/A_J_.mrk.json --bregma 13 --lambda 16";
  ExpectRefused("skull --ct " + Q(tmp_ / "zero.nii.gz") + lm + " --out " + Q(tmp_ / "sk"),
                "zero.nii", tmp_ / "sk");
  const std::string nii = Slurp(fs::path(TWIN_SOURCE_DIR) / "assets/mouse_ct/strains/A_J_.nii.gz");
  WriteText(tmp_ / "cut.nii.gz", nii.substr(0, nii.size() / 3));
  ExpectRefused("skull --ct " + Q(tmp_ / "cut.nii.gz") + lm + " --out " + Q(tmp_ / "sk"), "cut.nii",
                tmp_ / "sk");
}

// The inputs fuzzing found (tests/fuzz/corpus/*/regress_*), through the commands: files that
// crashed or hung the third-party readers (assimp, PCL, VTK, OpenCV) or our own code.
TEST_F(Hostile, FilesFoundByFuzzingAreRefusedWithOneLine) {
  const fs::path corpus = fs::path(TWIN_SOURCE_DIR) / "tests/fuzz/corpus";
  // The mesh and volume targets' inputs start with a byte that picks the file's extension.
  auto body = [&](const std::string& file) { return Slurp(corpus / file).substr(1); };
  WriteText(tmp_ / "crash.off", body("mesh/regress_assimp_off_segv"));
  WriteText(tmp_ / "hang.ply", body("mesh/regress_assimp_ply_hang"));
  for (const std::string mesh : {"crash.off", "hang.ply"}) {
    ExpectRefused(RenderMesh(tmp_ / mesh) + " --out " + Q(tmp_ / "out"), mesh, tmp_ / "out");
  }
  const std::string model =
      " --model " + Q(Exp() / "cloud_a_same_skull.ply") + " --json " + Q(tmp_ / "r.json");
  for (const std::string cloud :
       {"regress_pcl_assert_green_without_red", "regress_pcl_assert_bad_header_line"}) {
    ExpectRefused("register --cloud " + Q(corpus / "cloud" / cloud) + model, cloud,
                  tmp_ / "r.json");
  }
  const std::string pair = Pair(Frame() / "left.png", Frame() / "right.png");
  for (const std::string calib :
       {"regress_root_is_a_list", "regress_opencv_matrix_rows_oom", "regress_opencv_length_error",
        "regress_opencv_yaml_dashes_hang"}) {
    ExpectRefused("reconstruct " + pair + " --calib " + Q(corpus / "calibration" / calib) +
                      " --out " + Q(tmp_ / "rec"),
                  calib, tmp_ / "rec");
  }
  const std::string lm = " --landmarks " TWIN_SOURCE_DIR
                         "/assets/mouse_ct/strains/A_J_.mrk.json --bregma 13 --lambda 16";
  WriteText(tmp_ / "dims.nii", body("volume/regress_nifti_dims_oom"));
  WriteText(tmp_ / "nul.nrrd", body("volume/regress_vtk_nrrd_nul_hang"));
  WriteText(tmp_ / "segv.nii", body("volume/regress_vtk_nifti_header_segv"));
  for (const std::string volume : {"dims.nii", "nul.nrrd", "segv.nii"}) {
    ExpectRefused("skull --ct " + Q(tmp_ / volume) + lm + " --out " + Q(tmp_ / "sk"), volume,
                  tmp_ / "sk");
  }
  for (const std::string sweep : {"regress_json_non_utf8", "regress_yaml_map_as_key"}) {
    ExpectRefused(
        "sweep --config " + Q(corpus / "sweep_config" / sweep) + " --out " + Q(tmp_ / "sw"), sweep,
        tmp_ / "sw");
  }
}

TEST_F(Hostile, HostileYamlIsRefusedQuickly) {
  // An alias bomb: 2^29 lights if expanded.
  std::string bomb = "a0: &a0 [{type: ring, count: 8, radius_mm: 70, z_mm: 0}]\n";
  for (int i = 1; i < 30; ++i) bomb += fmt::format("a{}: &a{} [*a{}, *a{}]\n", i, i, i - 1, i - 1);
  WriteText(tmp_ / "bomb.yaml",
            bomb + "rig: {baseline_mm: 120}\nlights: *a29\n" + "objects: [{type: plate}]\n");
  ExpectRefused("render " + Q(tmp_ / "bomb.yaml") + " --out " + Q(tmp_ / "out"), "bomb.yaml",
                tmp_ / "out");
  WriteText(tmp_ / "deep.yaml", "seed: " + std::string(100000, '[') + std::string(100000, ']'));
  ExpectRefused("render " + Q(tmp_ / "deep.yaml") + " --out " + Q(tmp_ / "out"), "deep.yaml",
                tmp_ / "out");
  ExpectRefused("render " + Q(tmp_.path()) + " --out " + Q(tmp_ / "out"), "", tmp_ / "out");
  ExpectRefused("sweep --config " + Q(tmp_ / "none.yaml") + " --out " + Q(tmp_ / "out"),
                "none.yaml", tmp_ / "out");
  std::string dataset = Slurp(fs::path(TWIN_SOURCE_DIR) / "scenes" / "dataset.yaml");
  dataset.insert(dataset.find("base_scene: ") + 12, TWIN_SOURCE_DIR "/scenes/");
  dataset.insert(dataset.find("ct_dir: ") + 8, TWIN_SOURCE_DIR "/scenes/");
  WriteText(tmp_ / "ds.yaml", dataset + "unknown_key: 1\n");
  ExpectRefused("dataset --config " + Q(tmp_ / "ds.yaml") + " --count 1 --out " + Q(tmp_ / "out"),
                "unknown_key", tmp_ / "out");
}

TEST_F(Hostile, AHugeRenderIsRefusedUpFront) {
  // The limit given, so that a machine with more than 50 GB refuses it too.
  ExpectRefused(
      "render --set rig.sensor.width_px=20000 --set rig.sensor.height_px=20000 "
      "--set rig.sensor.binning=1 --set render.max_memory_mb=16000 --out " +
          Q(tmp_ / "out"),
      "a 20000x20000 frame needs about", tmp_ / "out");
  ExpectRefused("render --set render.max_memory_mb=100 --out " + Q(tmp_ / "out"),
                "above the limit of 100 MB (render.max_memory_mb)", tmp_ / "out");
}

TEST_F(Hostile, AFolderHoldingARenderOrExperimentIsRefusedUnlessResumedOrOverwritten) {
  const std::string before = Slurp(Frame() / "left.png");
  ExpectRefused("render --frames 1 --out " + Q(Render()),
                "holds a render (run.json): --resume finishes it, --overwrite replaces it");
  ExpectRefused("render --frames 2 --resume --out " + Q(Render()),
                "holds a render of other settings");
  ExpectRefused("render --frames 1 --resume --overwrite --out " + Q(Render()),
                "exclude each other");
  EXPECT_EQ(Slurp(Frame() / "left.png"), before);
  EXPECT_FALSE(fs::exists(Render() / "frame_0001"));
  const std::string result = Slurp(Exp() / "result.json");
  ExpectRefused("experiment registration --frames 1 --methods R --out " + Q(Exp()) + " --json " +
                    Q(tmp_ / "e.json"),
                "holds an experiment's results (result.json): --overwrite replaces them",
                tmp_ / "e.json");
  EXPECT_EQ(Slurp(Exp() / "result.json"), result);
  // Overwriting a longer render leaves only this run's frames.
  const fs::path out = tmp_ / "render";
  ASSERT_EQ(RunCli(tmp_, "render --frames 2 --out " + Q(out)).exit_code, 0);
  const Result r = RunCli(tmp_, "render --frames 1 --overwrite --out " + Q(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(Slurp(out / "frame_0000" / "left.png"), before);
  EXPECT_FALSE(fs::exists(out / "frame_0001"));
  // Overwriting an experiment's folder leaves only this run's files (a longer run's frame is
  // gone) and the same figures.
  const fs::path exp = tmp_ / "exp";
  fs::copy(Exp(), exp, fs::copy_options::recursive);
  WriteText(exp / "cloud_b_frame7.ply", "a longer run's frame");
  const Result e =
      RunCli(tmp_, "experiment registration --frames 1 --methods R --overwrite --out " + Q(exp) +
                       " --json " + Q(tmp_ / "e.json"));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  EXPECT_FALSE(fs::exists(exp / "cloud_b_frame7.ply"));
  EXPECT_EQ(Slurp(exp / "cloud_b_frame0.ply"), Slurp(Exp() / "cloud_b_frame0.ply"));
  EXPECT_TRUE(fs::exists(exp / "result.json"));
}

TEST_F(Hostile, OutputsThatCannotBeWrittenAreNamed) {
  // Under a file: no folder can be made there (root in CI writes anywhere else).
  ExpectRefused("render --out " + Q(Frame() / "left.png" / "out"), "cannot create output folder");
  ExpectRefused("reconstruct " + Pair(Frame() / "left.png", Frame() / "right.png") + " --calib " +
                    Q(Calib()) + " --out " + Q(Frame() / "left.png"),
                "cannot create output folder");
}

}  // namespace
}  // namespace twin
