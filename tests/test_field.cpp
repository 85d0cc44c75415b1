// The surgical field (issue: sim-to-real): the head around the skull, the dataset's landmark
// pixels against its exact labels, the colour measurement on images of known colour, and the
// locate command's refusals.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "cli_runner.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/landmarks/locate.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "sim/dataset.hpp"
#include "sim/head.hpp"
#include "sim/scene.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
namespace fs = std::filesystem;

const fs::path kScenes = fs::path(TWIN_SOURCE_DIR) / "scenes";

TEST(Head, IsReadStrictlyAndMadeAlikeFromItsSeed) {
  const std::string base = Slurp(kScenes / "surgical_field.yaml");
  const sim::Scene s = sim::ParseScene(base, "surgical_field.yaml", kScenes, {});
  const auto head = std::find_if(s.objects.begin(), s.objects.end(),
                                 [](const sim::SceneObject& o) { return o.name == "head"; });
  ASSERT_NE(head, s.objects.end());
  EXPECT_EQ(head->kind, sim::ObjectKind::kHead);
  ASSERT_TRUE(head->landmarks.count("fur"));
  EXPECT_FALSE(head->mesh.material.image.empty());
  // The fur point lies caudal of the opening (y below its centre minus its semi-axis).
  EXPECT_LT(head->landmarks.at("fur").y(), -2.0 - 8.0);
  auto fails = [&](const std::string& from, const std::string& to, const std::string& says) {
    std::string text = base;
    const size_t at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
    try {
      sim::ParseScene(text, "field.yaml", kScenes, {});
      ADD_FAILURE() << "no error for " << to;
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(says)) << e.what();
    }
  };
  fails("coat: black", "coat: tabby", "objects[1].coat");
  fails("opening_mm: [5.5, 8.0]", "opening_mm: [0.1, 8.0]", "objects[1].opening_mm");
  fails("coat: black", "coat: black\n    hair_colour: 3", "hair_colour");
  // The same parameters give the same head; another seed another coat.
  sim::HeadParams p;
  p.seed = 5;
  p.texel_mm = 0.05;
  const sim::TriangleMesh a = sim::MakeHead(p), b = sim::MakeHead(p);
  ASSERT_EQ(a.vertices_mm.size(), b.vertices_mm.size());
  EXPECT_EQ(cv::norm(a.material.image, b.material.image, cv::NORM_INF), 0);
  p.seed = 6;
  const cv::Mat other = sim::MakeHead(p).material.image;
  EXPECT_TRUE(other.size() != a.material.image.size() ||
              cv::norm(a.material.image, other, cv::NORM_L1) > 0);
}

// A procedural-only, small copy of scenes/dataset.yaml in `dir`.
fs::path SmallConfig(const TempDir& dir) {
  std::string text = Slurp(kScenes / "dataset.yaml");
  auto replace = [&](const std::string& from, const std::string& to) {
    const size_t at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
  };
  replace("ct_fraction: 0.4", "ct_fraction: 0.0");
  replace("base_scene: ", "base_scene: " + kScenes.string() + "/");
  replace("ct_dir: ", "ct_dir: " + kScenes.string() + "/");
  replace("test_fraction: 0.15", "test_fraction: 1.0");
  const fs::path p = dir / "dataset.yaml";
  std::ofstream(p) << text;
  return p;
}

TEST(FieldDataset, ConfigIsReadStrictly) {
  TempDir dir;
  auto fails = [&](const std::string& from, const std::string& to, const std::string& says) {
    std::string text = Slurp(SmallConfig(dir));
    const size_t at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
    std::ofstream(dir / "bad.yaml") << text;
    try {
      sim::LoadDatasetConfig(dir / "bad.yaml");
      ADD_FAILURE() << "no error for " << to;
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(says)) << e.what();
    }
  };
  fails("coats: [0.55, 0.35, 0.04, 0.06]", "coats: [0, 0, 0, 0]", "field.head.coats");
  fails("pixel_um: [15, 80]", "pixel_um: [80, 15]", "camera.pixel_um");
  fails("in_plane_deg: [-45, 45]", "in_plane_deg: [-200, 45]", "field.in_plane_deg");
  fails("parietal_pallor: [0.2, 0.9]", "parietal_pallor: [0.2, 1.9]", "bone.parietal_pallor");
  fails("whiskers: [0, 30]", "whiskers: [0, 30]\n    beard: 1", "beard");
}

TEST(FieldDataset, LandmarkPixelsAreTheJunctionsOfItsExactLabels) {
  TempDir dir;
  const testing::Result gen = RunCli(dir, "dataset --config '" + SmallConfig(dir).string() +
                                              "' --count 6 --out '" + (dir / "d").string() + "'");
  ASSERT_EQ(gen.exit_code, 0) << gen.err;
  int checked = 0;
  for (const fs::directory_entry& e : fs::directory_iterator(dir / "d" / "meta")) {
    const nlohmann::json m = io::ReadJson(e.path());
    const nlohmann::json& v = m.at("views")[0];
    ASSERT_TRUE(v.contains("bregma_px") && v.contains("lambda_px") && v.contains("pixel_um"));
    const double um = v.at("pixel_um").get<double>();
    // The pixel sizes the config draws from.
    EXPECT_GE(um, 15 * 0.97);
    EXPECT_LE(um, 80 * 1.03);
    if (!v.at("bregma_visible").get<bool>() || !v.at("lambda_visible").get<bool>()) continue;
    const cv::Mat labels = cv::imread(
        (dir / "d" / "annotations_prepped_test" / v.at("annotation").get<std::string>()).string(),
        cv::IMREAD_GRAYSCALE);
    const pipeline::LocateResult r =
        pipeline::LocateFromLabels(labels, um, pipeline::LocateOptions());
    ASSERT_TRUE(r.success) << e.path() << ": " << r.reason;
    // The projection of the specimen's landmark and the junction of its rendered sutures agree
    // to a tenth of a millimetre (the sutures' meander and the label pixels).
    constexpr double kAgreeMm = 0.1;
    const Eigen::Vector2d b(v["bregma_px"][0].get<double>(), v["bregma_px"][1].get<double>());
    const Eigen::Vector2d l(v["lambda_px"][0].get<double>(), v["lambda_px"][1].get<double>());
    EXPECT_LT((r.bregma.px - b).norm() * um / 1000, kAgreeMm) << e.path();
    EXPECT_LT((r.lambda.px - l).norm() * um / 1000, 1.5 * kAgreeMm) << e.path();
    ++checked;
  }
  EXPECT_GE(checked, 3);
  // The same through the experiment, and the colour measurement on the same images.
  const testing::Result lm = RunCli(dir, "experiment landmarks --data '" + (dir / "d").string() +
                                             "' --exact-labels --out '" + (dir / "lm").string() +
                                             "' --json '" + (dir / "lm.json").string() + "'");
  ASSERT_EQ(lm.exit_code, 0) << lm.err;
  const nlohmann::json j = io::ReadJson(dir / "lm.json");
  EXPECT_EQ(j.at("landmarks").at("found_fraction").get<double>(), 1.0) << j.dump(2);
  EXPECT_LT(j.at("landmarks").at("median_2d_mm").get<double>(), 0.1);
  EXPECT_TRUE(fs::exists(dir / "lm" / "overlays.png"));
  EXPECT_TRUE(fs::exists(dir / "lm" / "report.md"));
}

TEST(FieldColour, MeasuresKnownColoursInTheRegionsOfTheLandmarks) {
  TempDir dir;
  // A photograph-like image: bone colour everywhere, a dark line along the midline, a black
  // patch where the fur point is. 25 µm a pixel; bregma (200, 150), lambda (200, 318): 4.2 mm.
  cv::Mat img(500, 400, CV_8UC3, cv::Scalar(85, 82, 117));  // BGR
  cv::line(img, {200, 0}, {200, 499}, cv::Scalar(50, 44, 83), 1);
  cv::rectangle(img, {40, 400}, {160, 480}, cv::Scalar(20, 20, 20), -1);
  ASSERT_TRUE(cv::imwrite((dir / "a.png").string(), img));
  std::ofstream(dir / "truth.csv")
      << "image,bregma_x,bregma_y,lambda_x,lambda_y,pixel_um\na.png,200,150,200,318,25\n";
  std::ofstream(dir / "fur.csv") << "image,fur_x,fur_y\na.png,100,440\n";
  const testing::Result r =
      RunCli(dir, "experiment colour --truth '" + (dir / "truth.csv").string() +
                      "' --fur-points '" + (dir / "fur.csv").string() + "' --out '" +
                      (dir / "c").string() + "' --json '" + (dir / "c.json").string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json j = io::ReadJson(dir / "c.json");
  auto lab = [](const cv::Scalar& bgr) {
    cv::Mat f(1, 1, CV_32FC3, cv::Scalar(bgr[0] / 255, bgr[1] / 255, bgr[2] / 255)), out;
    cv::cvtColor(f, out, cv::COLOR_BGR2Lab);
    return out.at<cv::Vec3f>(0, 0);
  };
  constexpr double kExact = 1e-3;  // the same conversion, float sums
  const cv::Vec3f bone = lab({85, 82, 117}), suture = lab({50, 44, 83}), fur = lab({20, 20, 20});
  const char* keys[3] = {"L", "a", "b"};
  for (int c = 0; c < 3; ++c) {
    EXPECT_NEAR(j["colour"]["bone"][keys[c]].get<double>(), bone[c], kExact);
    EXPECT_NEAR(j["colour"]["suture"][keys[c]].get<double>(), suture[c], kExact);
    EXPECT_NEAR(j["colour"]["fur"][keys[c]].get<double>(), fur[c], kExact);
  }
  EXPECT_NEAR(j["colour"]["bone"]["spread_a"].get<double>(), 0, kExact);
  // Compared with itself: no difference.
  const testing::Result again =
      RunCli(dir, "experiment colour --truth '" + (dir / "truth.csv").string() +
                      "' --fur-points '" + (dir / "fur.csv").string() + "' --reference '" +
                      (dir / "c.json").string() + "' --out '" + (dir / "c2").string() +
                      "' --json '" + (dir / "c2.json").string() + "'");
  ASSERT_EQ(again.exit_code, 0) << again.err;
  EXPECT_NEAR(io::ReadJson(dir / "c2.json")["colour"]["bone"]["delta_e"].get<double>(), 0, kExact);
  // Bad input: one line naming it.
  std::ofstream(dir / "bad.csv") << "image,bregma_x\na.png,1\n";
  const testing::Result bad =
      RunCli(dir, "experiment colour --truth '" + (dir / "bad.csv").string() + "' --out '" +
                      (dir / "c3").string() + "' --json '" + (dir / "c3.json").string() + "'");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_THAT(bad.err, HasSubstr("no column 'bregma_y'"));
}

TEST(LocateCommand, SaysWhatItDidNotFindAndNeverGuesses) {
  TempDir dir;
  const fs::path model = fs::path(TWIN_SOURCE_DIR) / "assets" / "segmenter" / "model.pt";
  // A plain grey image: no sutures to find.
  ASSERT_TRUE(cv::imwrite((dir / "grey.png").string(),
                          cv::Mat(300, 300, CV_8UC3, cv::Scalar(128, 128, 128))));
  const testing::Result r =
      RunCli(dir, "locate --image '" + (dir / "grey.png").string() + "' --pixel-um 30 --model '" +
                      model.string() + "' --json '" + (dir / "l.json").string() + "'");
  EXPECT_EQ(r.exit_code, 3) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_THAT(r.err, HasSubstr("not found"));
  const nlohmann::json j = io::ReadJson(dir / "l.json");
  EXPECT_FALSE(j.at("success").get<bool>());
  EXPECT_FALSE(j.contains("bregma_px"));
  const testing::Result bad =
      RunCli(dir, "locate --image '" + (dir / "grey.png").string() + "' --pixel-um -4 --model '" +
                      model.string() + "' --json '" + (dir / "m.json").string() + "'");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_THAT(bad.err, HasSubstr("--pixel-um"));
  EXPECT_FALSE(fs::exists(dir / "m.json"));
}

// On the surgical sequence (the pinhole model calibrated on the twin's targets and stage), both
// points are found on each frame and bregma's 3D point from the stereo depth lies within the
// issue's 0.1 mm of the exact landmark on average (105 frames: 0.097 mm mean, 0.107 max;
// docs/segmentation.md; these four frames 0.096 mm).
TEST(LocateCommand, GivesBregmaIn3DFromTheStereoDepth) {
  TempDir dir;
  const testing::Result r =
      RunCli(dir, "experiment landmarks --scene '" + (kScenes / "surgical_sequence.yaml").string() +
                      "' --frames 4 --model '" +
                      (fs::path(TWIN_SOURCE_DIR) / "assets" / "locate" / "model.pt").string() +
                      "' --out '" + (dir / "seq").string() + "' --json '" +
                      (dir / "seq.json").string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json j = io::ReadJson(dir / "seq.json").at("landmarks");
  constexpr double kMeanBregma3dMm = 0.1, kMaxBregma3dMm = 0.12, kMax2dMm = 0.1;
  EXPECT_EQ(j.at("found").get<int>(), 4) << j.dump(2);
  EXPECT_EQ(j.at("with_depth").get<int>(), 4) << j.dump(2);
  EXPECT_LE(j.at("bregma_3d_mean_mm").get<double>(), kMeanBregma3dMm) << j.dump(2);
  EXPECT_LE(j.at("bregma_3d_max_mm").get<double>(), kMaxBregma3dMm) << j.dump(2);
  EXPECT_LE(j.at("bregma_max_mm").get<double>(), kMax2dMm) << j.dump(2);
}

// Locate tries the image upside down as well; the caller's image stays as it was, at the working
// scale (used as it is) and finer (shrunk first). A turned left view once reached the stereo
// depth that followed, and bregma's depth came out 1 mm off.
TEST(Locate, LeavesTheCallersImageAsItWas) {
  const pipeline::Segmenter model =
      pipeline::Segmenter::Load(fs::path(TWIN_SOURCE_DIR) / "assets" / "segmenter" / "model.pt", 1);
  cv::Mat image(96, 128, CV_8UC3);
  cv::randu(image, cv::Scalar::all(0), cv::Scalar::all(255));
  cv::line(image, {0, 10}, {127, 90}, cv::Scalar(20, 40, 200), 3);  // no symmetry under a turn
  const cv::Mat before = image.clone();
  const pipeline::LocateOptions o;
  for (const double um : {o.working_pixel_um, 2 * o.working_pixel_um, o.working_pixel_um / 2}) {
    (void)pipeline::Locate(image, um, model, o);
    EXPECT_EQ(cv::norm(image, before, cv::NORM_INF), 0) << "at " << um << " um a pixel";
  }
}

}  // namespace
}  // namespace twin

namespace twin {
namespace {

const fs::path kLocateModel = fs::path(TWIN_SOURCE_DIR) / "assets" / "locate" / "model.pt";

// The committed locate model (docs/segmentation.md, "Sim-to-real"): on freshly drawn twin images of
// unseen specimens it finds both points near the exact projections, and on the real photographs a
// point it reports is never a wrong one.
TEST(DefaultLocateModel, FindsTheTwinsPointsAndMarksNoWrongPointOnThePhotographs) {
  TempDir dir;
  ASSERT_TRUE(fs::exists(kLocateModel)) << "the locate model is committed under assets/locate";
  std::string text = Slurp(kScenes / "dataset.yaml");
  for (const auto& [from, to] : {std::pair<std::string, std::string>{"seed: 1\n", "seed: 77\n"},
                                 {"ct_fraction: 0.4", "ct_fraction: 0.0"},
                                 {"test_fraction: 0.15", "test_fraction: 1.0"},
                                 {"base_scene: ", "base_scene: " + kScenes.string() + "/"},
                                 {"ct_dir: ", "ct_dir: " + kScenes.string() + "/"}}) {
    const size_t at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
  }
  std::ofstream(dir / "dataset.yaml") << text;
  const testing::Result gen = RunCli(dir, "dataset --config '" + (dir / "dataset.yaml").string() +
                                              "' --count 8 --out '" + (dir / "d").string() + "'");
  ASSERT_EQ(gen.exit_code, 0) << gen.err;
  const testing::Result twin =
      RunCli(dir, "experiment landmarks --data '" + (dir / "d").string() + "' --model '" +
                      kLocateModel.string() + "' --out '" + (dir / "lt").string() + "' --json '" +
                      (dir / "lt.json").string() + "'");
  ASSERT_EQ(twin.exit_code, 0) << twin.err;
  const nlohmann::json t = io::ReadJson(dir / "lt.json").at("landmarks");
  // README: the test split's figures; 8 fresh images scatter around them.
  constexpr double kMinFound = 0.6, kMaxMedianMm = 0.15;
  EXPECT_GE(t.at("found_fraction").get<double>(), kMinFound) << t.dump(2);
  EXPECT_LE(t.at("median_2d_mm").get<double>(), kMaxMedianMm) << t.dump(2);
  // A found pair was read the right way up (the twin's heads point up within 45 degrees).
  for (const nlohmann::json& c : io::ReadJson(dir / "lt.json").at("cases")) {
    if (c.at("found").get<bool>()) {
      EXPECT_FALSE(c.at("upside_down").get<bool>()) << c.dump();
    }
  }
  // The photographs: whatever is reported as found lies within a millimetre of the hand marks
  // (a point further off is a wrong point, the worst output the command can give).
  const testing::Result photos = RunCli(
      dir, "experiment landmarks --truth '" +
               (fs::path(TWIN_SOURCE_DIR) / "assets" / "real_skull_photos" / "truth.csv").string() +
               "' --model '" + kLocateModel.string() + "' --out '" + (dir / "lp").string() +
               "' --json '" + (dir / "lp.json").string() + "'");
  ASSERT_EQ(photos.exit_code, 0) << photos.err;
  constexpr double kWrongMm = 1.0;
  for (const nlohmann::json& c : io::ReadJson(dir / "lp.json").at("cases")) {
    if (!c.at("found").get<bool>()) continue;
    EXPECT_LT(c.at("bregma_error_mm").get<double>(), kWrongMm) << c.dump();
    EXPECT_LT(c.at("lambda_error_mm").get<double>(), kWrongMm) << c.dump();
    EXPECT_EQ(c.at("upside_down"), c.at("truth_upside_down")) << c.dump();
  }
  // --limit takes the truth's first rows, as for a dataset.
  const testing::Result two = RunCli(
      dir, "experiment landmarks --truth '" +
               (fs::path(TWIN_SOURCE_DIR) / "assets" / "real_skull_photos" / "truth.csv").string() +
               "' --limit 2 --model '" + kLocateModel.string() + "' --out '" +
               (dir / "l2").string() + "' --json '" + (dir / "l2.json").string() + "'");
  ASSERT_EQ(two.exit_code, 0) << two.err;
  nlohmann::json first_two = io::ReadJson(dir / "l2.json").at("cases"),
                 all = io::ReadJson(dir / "lp.json").at("cases");
  ASSERT_EQ(first_two.size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    first_two[i].erase("ms");  // the time it took
    all[i].erase("ms");
    EXPECT_EQ(first_two[i].dump(), all[i].dump());
  }
  // Without the scale: found at a scale within the search's 20 % of the truth's and near the
  // marks, or refused saying that the scale was not found; never a wrong pair.
  const fs::path photo =
      fs::path(TWIN_SOURCE_DIR) / "assets" / "real_skull_photos" / "IMG_3024.png";
  const testing::Result scale =
      RunCli(dir, "locate --image '" + photo.string() + "' --model '" + kLocateModel.string() +
                      "' --json '" + (dir / "s.json").string() + "'");
  const nlohmann::json sj = io::ReadJson(dir / "s.json");
  if (scale.exit_code == 0) {
    constexpr double kTruthUm = 22.21;  // truth.csv
    EXPECT_TRUE(sj.at("pixel_um_found").get<bool>());
    EXPECT_NEAR(sj.at("pixel_um").get<double>(), kTruthUm, 0.2 * kTruthUm) << sj.dump(2);
    const Eigen::Vector2d b(sj["bregma_px"][0].get<double>(), sj["bregma_px"][1].get<double>());
    EXPECT_LT((b - Eigen::Vector2d(454, 434)).norm() * kTruthUm / 1000, kWrongMm) << sj.dump(2);
  } else {
    EXPECT_EQ(scale.exit_code, 3) << scale.err;
    EXPECT_THAT(scale.err, HasSubstr("scale was not found"));
  }
}

}  // namespace
}  // namespace twin
