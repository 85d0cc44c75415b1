// The score commands against the experiments' own figures on the same estimates, and the CI
// runner failing on exactly the metric that a broken external command breaks.
#include <expat.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>

#include "cli_runner.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/ci/ci_runner.hpp"
#include "validation/score/score.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::Q;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
namespace fs = std::filesystem;

TEST(Score, DisparityAndDepthEqualTheDepthMapExperimentsFigures) {
  TempDir dir;
  const fs::path e = dir / "exp";
  ASSERT_EQ(
      RunCli(dir, "experiment depth-map --out " + Q(e) + " --json " + Q(dir / "e.json")).exit_code,
      0);
  const nlohmann::json ex = io::ReadJson(dir / "e.json");
  const fs::path frame = e / "frame_0000";
  testing::Result r = RunCli(dir, "score disparity --frame " + Q(frame) + " --estimate " +
                                      Q(e / "disparity.tiff") + " --json " + Q(dir / "d.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json d = io::ReadJson(dir / "d.json");
  EXPECT_EQ(d["disparity"]["rmse"].get<double>(), ex["disparity"]["rmse_px"].get<double>());
  r = RunCli(dir, "score depth --frame " + Q(frame) + " --estimate " + Q(e / "depth_lm.tiff") +
                      " --frame-of lm --json " + Q(dir / "z.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json z = io::ReadJson(dir / "z.json");
  EXPECT_EQ(z["depth"]["rmse"].get<double>(), ex["depth"]["rmse_mm"].get<double>());
  EXPECT_EQ(z["depth"]["p95_abs"].get<double>(), ex["depth"]["p95_abs_mm"].get<double>());
  EXPECT_EQ(z["depth"]["offset"].get<double>(), ex["depth"]["offset_mm"].get<double>());
  EXPECT_EQ(z["depth"]["valid_fraction"].get<double>(),
            ex["depth"]["valid_fraction"].get<double>());
  // The right-minus-left convention of the same map is the same figure; the exact disparity
  // scores zero; a map of another size is one clear error.
  cv::Mat est = io::ReadImage(e / "disparity.tiff");
  io::WriteFloatTiff(dir / "neg.tiff", -est);
  r = RunCli(dir, "score disparity --frame " + Q(frame) + " --estimate " + Q(dir / "neg.tiff") +
                      " --sign right-minus-left --json " + Q(dir / "n.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(io::ReadJson(dir / "n.json")["disparity"]["rmse"], d["disparity"]["rmse"]);
  r = RunCli(dir, "score disparity --frame " + Q(frame) + " --estimate " +
                      Q(frame / "disparity_left.tiff") + " --json " + Q(dir / "x.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(io::ReadJson(dir / "x.json")["disparity"]["rmse"].get<double>(), 0.0);
  io::WriteFloatTiff(dir / "small.tiff", cv::Mat(10, 10, CV_32F, cv::Scalar(1)));
  r = RunCli(dir, "score disparity --frame " + Q(frame) + " --estimate " + Q(dir / "small.tiff"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("small.tiff"));
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

TEST(Score, RegistrationEqualsTheRegistrationExperimentsFigures) {
  TempDir dir;
  const fs::path skull = dir / "skull5";
  ASSERT_EQ(RunCli(dir, "skull --seed 5 --out " + Q(skull)).exit_code, 0);
  // The built-in sequence with that folder as its specimen.
  std::string scene = Slurp(fs::path(TWIN_SOURCE_DIR) / "scenes" / "skull_sequence.yaml");
  const size_t at = scene.find("    seed: 5\n");
  ASSERT_NE(at, std::string::npos);
  scene.replace(at, 12, "    folder: " + skull.string() + "\n");
  std::ofstream(dir / "seq.yaml") << scene;
  const std::string s = " --scene " + Q(dir / "seq.yaml");
  ASSERT_EQ(RunCli(dir, "render " + Q(dir / "seq.yaml") + " --frames 2 --out " + Q(dir / "seq"))
                .exit_code,
            0);
  const fs::path e = dir / "exp";
  testing::Result r =
      RunCli(dir, "experiment registration" + s + " --frames 2 --methods R+Cs+Co --out " + Q(e) +
                      " --json " + Q(dir / "e.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json ex = io::ReadJson(dir / "e.json");
  r = RunCli(dir, "score registration --sequence " + Q(dir / "seq") + " --estimates " +
                      Q(e / "estimates" / "same_skull_R+Cs+Co.json") + " --model-dir " + Q(skull) +
                      " --frame-of lm_desheared --calib " + Q(e / "calib_linear.yaml") +
                      " --json " + Q(dir / "s.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json sc = io::ReadJson(dir / "s.json")["registration"];
  const nlohmann::json& m = ex["methods"]["R+Cs+Co"];
  for (const char* k : {"e_t_mm", "e_r_deg", "bregma_mm", "lambda_mm", "rim_mm"}) {
    EXPECT_EQ(sc[k]["mean"].get<double>(), m[k]["mean"].get<double>()) << k;
    EXPECT_EQ(sc[k]["max"].get<double>(), m[k]["max"].get<double>()) << k;
  }
  EXPECT_EQ(sc["successes"].get<int>(), 2);
  // An estimate for a frame the sequence does not have is an error naming the file.
  std::ofstream(dir / "bad.csv") << "frame,m\n7,1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1\n";
  r = RunCli(dir, "score registration --sequence " + Q(dir / "seq") + " --estimates " +
                      Q(dir / "bad.csv") + " --model-dir " + Q(skull));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("bad.csv: frame 7"));
}

TEST(Score, SegmentationIsTheConfusionMatrixIou) {
  TempDir dir;
  ASSERT_EQ(RunCli(dir, "render " + Q(fs::path(TWIN_SOURCE_DIR) / "scenes" / "skull.yaml") +
                            " --out " + Q(dir / "r"))
                .exit_code,
            0);
  const fs::path frame = dir / "r" / "frame_0000";
  const cv::Mat truth = io::ReadImage(frame / "labels_left.png");
  cv::Mat est = truth.clone();
  est(cv::Rect(0, 0, est.cols / 2, est.rows)).setTo(0);  // half the features missed
  io::WritePng(dir / "est.png", est);
  const testing::Result r = RunCli(dir, "score segmentation --frame " + Q(frame) + " --estimate " +
                                            Q(dir / "est.png") + " --json " + Q(dir / "s.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  pipeline::SegmentationScores expected;
  expected.Add(truth, est);
  const nlohmann::json j = io::ReadJson(dir / "s.json")["segmentation"];
  EXPECT_EQ(j["miou"].get<double>(), expected.MeanIou());
  EXPECT_EQ(j["iou"]["left_parietal_surface"].get<double>(), expected.Iou(5));
  EXPECT_LT(expected.MeanIou(), 0.9);
}

// What a standard XML parser (expat) makes of the JUnit file: test cases and failures.
struct Junit {
  int testcases = 0, failures = 0, errors = 0;
  std::set<std::string> failed;  // classname/name of failed or errored cases
  std::string current;
};

Junit ParseJunit(const std::string& xml) {
  Junit j;
  XML_Parser p = XML_ParserCreate("UTF-8");
  XML_SetUserData(p, &j);
  XML_SetStartElementHandler(p, [](void* data, const XML_Char* name, const XML_Char** attrs) {
    auto* j = static_cast<Junit*>(data);
    const std::string n = name;
    if (n == "testcase") {
      ++j->testcases;
      std::string cls, test;
      for (int i = 0; attrs[i]; i += 2) {
        if (std::string(attrs[i]) == "classname") cls = attrs[i + 1];
        if (std::string(attrs[i]) == "name") test = attrs[i + 1];
      }
      j->current = cls + "/" + test;
    }
    if (n == "failure" || n == "error") {
      (n == "failure" ? j->failures : j->errors)++;
      j->failed.insert(j->current);
    }
  });
  EXPECT_EQ(XML_Parse(p, xml.data(), static_cast<int>(xml.size()), 1), XML_STATUS_OK)
      << XML_ErrorString(XML_GetErrorCode(p)) << " at line " << XML_GetCurrentLineNumber(p);
  XML_ParserFree(p);
  return j;
}

TEST(Ci, BrokenExternalCommandsFailOnExactlyTheMetricTheyBreak) {
  TempDir dir;
  const std::string lab = TWIN_FAKE_LAB_PATH;
  const std::string scenes = fs::path(TWIN_SOURCE_DIR).string() + "/scenes/";
  const std::string recon =
      "{mscs_twin} reconstruct --left {left} --right {right} --calib {calib} --out {out}";
  std::ofstream(dir / "suite.yaml")
      << "cache_dir: cache\n"
         "scenarios:\n"
         "  - name: good_disparity\n"
         "    command: \""
      << recon
      << "\"\n"
         "    score: {type: disparity, estimate: \"{out}/disparity.tiff\"}\n"
         "    thresholds: [{metric: disparity.rmse, max: 0.25}, {metric: disparity.valid_fraction, "
         "min: 0.9}]\n"
         "  - name: wrong_sign\n"
         "    command: \""
      << recon << " && " << lab
      << " negate {out}/disparity.tiff {out}/d.tiff\"\n"
         "    score: {type: disparity, estimate: \"{out}/d.tiff\"}\n"
         "    thresholds: [{metric: disparity.rmse, max: 0.25}, {metric: disparity.valid_fraction, "
         "min: 0.9}]\n"
         "  - name: identity_registration\n"
         "    scene: "
      << scenes
      << "skull_sequence.yaml\n"
         "    frames: 2\n"
         "    skull_seed: 5\n"
         "    per_frame: true\n"
         "    command: \"printf '{\\\"success\\\": true, \\\"target_from_source\\\": "
         "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}' > {out}/pose.json\"\n"
         "    score: {type: registration, estimate: \"{out}/pose.json\", frame_of: cam_left}\n"
         "    thresholds: [{metric: registration.success_fraction, min: 1}, {metric: "
         "registration.e_t_mm.mean, max: 0.15}]\n"
         "  - name: shifted_labels\n"
         "    scene: "
      << scenes
      << "skull.yaml\n"
         "    command: \""
      << lab
      << " shift-labels {labels} {out}/labels.png\"\n"
         "    score: {type: segmentation, estimate: \"{out}/labels.png\"}\n"
         "    thresholds: [{metric: segmentation.miou, min: 0.5}]\n"
         "  - name: hangs\n"
         "    command: \"sleep 60\"\n"
         "    timeout_s: 1\n"
         "    score: {type: disparity, estimate: \"{out}/d.tiff\"}\n"
         "    thresholds: [{metric: disparity.rmse, max: 1}]\n";
  const testing::Result r =
      RunCli(dir, "ci --suite " + Q(dir / "suite.yaml") + " --out " + Q(dir / "out") + " --junit " +
                      Q(dir / "report.xml") + " --markdown " + Q(dir / "summary.md"));
  EXPECT_EQ(r.exit_code, 1) << r.err;
  const Junit j = ParseJunit(Slurp(dir / "report.xml"));
  EXPECT_EQ(j.testcases, 8);
  EXPECT_EQ(j.failures, 3);
  EXPECT_EQ(j.errors, 1);
  const std::set<std::string> expected = {
      "wrong_sign/disparity.rmse", "identity_registration/registration.e_t_mm.mean",
      "shifted_labels/segmentation.miou", "hangs/disparity.rmse"};
  EXPECT_EQ(j.failed, expected) << r.err;
  EXPECT_THAT(r.out, HasSubstr("FAIL wrong_sign: disparity.rmse = "));
  EXPECT_THAT(r.out, HasSubstr("threshold <= 0.25: FAILED"));
  EXPECT_THAT(r.out, HasSubstr("hangs: disparity.rmse: not measured: the command timed out"));
  EXPECT_THAT(Slurp(dir / "summary.md"), HasSubstr("| wrong_sign | `disparity.rmse` |"));
  // The second run renders nothing: every scenario comes from the cache.
  const testing::Result again = RunCli(dir, "ci --suite " + Q(dir / "suite.yaml") + " --out " +
                                                Q(dir / "out2") + " --only good_disparity");
  EXPECT_EQ(again.exit_code, 0) << again.err;
  EXPECT_THAT(again.err, HasSubstr("frames from the cache"));
}

TEST(Ci, SuiteIsReadStrictly) {
  TempDir dir;
  std::ofstream(dir / "suite.yaml") << "scenarios:\n  - name: a\n    comand: x\n";
  const testing::Result r = RunCli(dir, "ci --suite " + Q(dir / "suite.yaml"));
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_THAT(r.err, HasSubstr("suite.yaml"));
}

}  // namespace
}  // namespace twin

namespace twin {
namespace {

// A NumPy .npy file (version 1.0) of a little-endian float32 rows x cols array.
void WriteNpy(const std::filesystem::path& f, const std::string& shape,
              const std::vector<float>& v) {
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': " + shape + ", }";
  while ((10 + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::ofstream out(f, std::ios::binary);
  out.write("\x93NUMPY\x01\x00", 8);
  const auto len = static_cast<uint16_t>(header.size());
  out.put(static_cast<char>(len & 0xff));
  out.put(static_cast<char>(len >> 8));
  out << header;
  out.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(4 * v.size()));
}

TEST(ScoreInputs, NpyCsvAndPngEstimatesAreReadOrRejectedByName) {
  TempDir dir;
  WriteNpy(dir / "a.npy", "(2, 3)", {1, 2, 3, 4, 5, NAN});
  const cv::Mat a = validation::ReadFloatEstimate(dir / "a.npy", 0);
  ASSERT_EQ(a.rows, 2);
  ASSERT_EQ(a.cols, 3);
  EXPECT_EQ(a.at<float>(1, 1), 5.0f);
  EXPECT_TRUE(std::isnan(a.at<float>(1, 2)));
  // A 3-D array, a shape too big for its data, and a truncated file are errors naming the file.
  WriteNpy(dir / "b.npy", "(2, 3, 1)", {1, 2, 3, 4, 5, 6});
  WriteNpy(dir / "c.npy", "(4000000000, 4000000000)", {1, 2});
  WriteNpy(dir / "d.npy", "(2, 3)", {1, 2});
  for (const char* f : {"b.npy", "c.npy", "d.npy"}) {
    try {
      validation::ReadFloatEstimate(dir / f, 0);
      ADD_FAILURE() << f << " was read";
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(f));
    }
  }
  // 16-bit PNG with a scale: 0 is no estimate (KITTI's convention).
  cv::Mat png(1, 2, CV_16U);
  png.at<uint16_t>(0, 0) = 0;
  png.at<uint16_t>(0, 1) = 512;
  cv::imwrite((dir / "p.png").string(), png);
  const cv::Mat p = validation::ReadFloatEstimate(dir / "p.png", 256);
  EXPECT_TRUE(std::isnan(p.at<float>(0, 0)));
  EXPECT_EQ(p.at<float>(0, 1), 2.0f);
  EXPECT_THROW(validation::ReadFloatEstimate(dir / "p.png", 0), InputError);
  // Poses: a CSV with a failed frame, and one whose rotation is not a rotation.
  std::ofstream(dir / "p.csv") << "frame,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,"
                                  "m32,m33\n0,1,0,0,5,0,1,0,0,0,0,1,0,0,0,0,1\n1,,,,,,,,,,,,,,,,\n";
  const auto poses = validation::ReadPoseEstimates(dir / "p.csv");
  ASSERT_EQ(poses.size(), 2u);
  ASSERT_TRUE(poses.at(0).has_value());
  EXPECT_EQ(poses.at(0)->translation().x(), 5.0);
  EXPECT_FALSE(poses.at(1).has_value());
  std::ofstream(dir / "q.csv") << "0,2,0,0,5,0,1,0,0,0,0,1,0,0,0,0,1\n";
  try {
    validation::ReadPoseEstimates(dir / "q.csv");
    ADD_FAILURE() << "a scaled pose was read";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("q.csv: line 1"));
  }
}

TEST(CiReport, JunitStaysWellFormedWithMarkupAndInvalidUtf8InMessages) {
  validation::CiCheck c;
  c.scenario = "a<b>&\"c\"";
  c.metric = "disparity.rmse";
  c.value = NAN;
  c.message = "parse error at '\xff\xfe' <tag> & more";
  const Junit j = ParseJunit(validation::JunitXml({c}, "suite 'x'"));
  EXPECT_EQ(j.testcases, 1);
  EXPECT_EQ(j.errors, 1);
}

}  // namespace
}  // namespace twin
