// The segmentation dataset: strict config, draws keyed by (seed, index), unseen test specimens,
// the keras layout with exact labels, shards that merge byte for byte, resume after a kill.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>

#include "cli_runner.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/dataset.hpp"
#include "sim/scene.hpp"
#include "sim/specimen.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
namespace fs = std::filesystem;

const fs::path kConfig = fs::path(TWIN_SOURCE_DIR) / "scenes" / "dataset.yaml";

// A copy of scenes/dataset.yaml with `edit` applied (one line replaced or appended), in dir.
fs::path EditedConfig(const TempDir& dir, const std::string& from, const std::string& to) {
  std::string text = Slurp(kConfig);
  const size_t at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  const std::string base = fs::path(TWIN_SOURCE_DIR).string() + "/scenes/";
  // Paths relative to scenes/.
  for (const std::string key : {"base_scene: ", "ct_dir: "}) {
    const size_t k = text.find(key);
    if (k != std::string::npos) text.insert(k + key.size(), base);
  }
  const fs::path p = dir / "dataset.yaml";
  std::ofstream(p) << text;
  return p;
}

sim::DatasetConfig ProceduralOnly(const TempDir& dir) {
  return sim::LoadDatasetConfig(EditedConfig(dir, "ct_fraction: 0.4", "ct_fraction: 0.0"));
}

TEST(Dataset, ConfigIsReadStrictly) {
  TempDir dir;
  EXPECT_NO_THROW(sim::LoadDatasetConfig(kConfig));
  auto fails = [&](const std::string& from, const std::string& to, const std::string& says) {
    try {
      sim::LoadDatasetConfig(EditedConfig(dir, from, to));
      ADD_FAILURE() << "no error for " << to;
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr(says)) << e.what();
    }
  };
  fails("view: left", "view: left\nviews: 2", "views");
  fails("pinkness: [0.6, 1.0]", "pinkness: [0.9, 0.1]", "pinkness");
  fails("pinkness: [0.6, 1.0]", "pinkness: [0.1, 2.0]", "pinkness");
  fails("test: {seeds: [1000000, 2000000]", "test: {seeds: [500, 2000000]", "overlaps");
  fails("strains: [C57BL6_J_, FVB_NJ_]", "strains: [C57BL6_J_, A_J_]", "A_J_");
  fails("strains: [C57BL6_J_, FVB_NJ_]", "strains: [NO_SUCH_STRAIN]", "NO_SUCH_STRAIN");
  fails("base_scene: surgical_field.yaml", "base_scene: missing.yaml", "missing.yaml");
  fails("image_format: png", "image_format: gif", "image_format");
}

TEST(Dataset, DrawsAreKeyedBySeedAndIndexAndTestSpecimensAreUnseen) {
  const sim::DatasetConfig c = sim::LoadDatasetConfig(kConfig);
  auto folder = [](const std::string& s) { return fs::path("/specimens") / s; };
  const sim::DatasetSample a = sim::DrawDatasetSample(c, 17, folder);
  EXPECT_EQ(a.scene_yaml, sim::DrawDatasetSample(c, 17, folder).scene_yaml);
  EXPECT_NE(a.scene_yaml, sim::DrawDatasetSample(c, 18, folder).scene_yaml);
  sim::DatasetConfig other = c;
  other.seed = 2;
  EXPECT_NE(a.scene_yaml, sim::DrawDatasetSample(other, 17, folder).scene_yaml);

  const std::set<std::string> train_strains(c.train.strains.begin(), c.train.strains.end()),
      test_strains(c.test.strains.begin(), c.test.strains.end());
  int tests = 0, ct = 0;
  constexpr int kDraws = 400;
  for (int i = 0; i < kDraws; ++i) {
    const sim::DatasetSample s = sim::DrawDatasetSample(c, i, folder);
    const sim::DatasetSplit& split = s.test ? c.test : c.train;
    tests += s.test;
    if (s.strain.empty()) {
      EXPECT_GE(s.procedural_seed, split.seed_lo);
      EXPECT_LT(s.procedural_seed, split.seed_hi);
    } else {
      ++ct;
      EXPECT_EQ((s.test ? test_strains : train_strains).count(s.strain), 1u) << s.strain;
    }
  }
  // Binomial: 400 draws at 0.15 and 0.4 stay within 5 sigma.
  EXPECT_NEAR(tests, kDraws * c.test_fraction, 5 * std::sqrt(kDraws * 0.15 * 0.85));
  EXPECT_NEAR(ct, kDraws * c.ct_fraction, 5 * std::sqrt(kDraws * 0.4 * 0.6));
}

TEST(Dataset, EverySampleIsAValidScene) {
  TempDir dir;
  const sim::DatasetConfig c = ProceduralOnly(dir);
  for (int i = 0; i < 8; ++i) {
    const sim::DatasetSample s = sim::DrawDatasetSample(c, i, {});
    const sim::Scene scene =
        sim::ParseScene(s.scene_yaml, "sample", c.base_scene.parent_path(), {});
    EXPECT_EQ(scene.frames, 1);
    EXPECT_EQ(scene.objects[0].name, "skull");
    EXPECT_EQ(scene.objects[0].specimen->seed, s.procedural_seed);
  }
}

// Every file of a dataset folder and its bytes, dataset.json's listing aside.
std::map<std::string, std::string> Files(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (const fs::directory_entry& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) out[fs::relative(e.path(), dir).string()] = Slurp(e.path());
  }
  return out;
}

TEST(DatasetCommand, ShardsMergeByteForByteAndAKilledRunResumes) {
  TempDir dir;
  const fs::path config = EditedConfig(dir, "ct_fraction: 0.4", "ct_fraction: 0.0");
  const std::string base = "dataset --config '" + config.string() + "' --count 5 ";
  const testing::Result whole =
      RunCli(dir, base + "--threads 2 --out '" + (dir / "whole").string() + "'");
  ASSERT_EQ(whole.exit_code, 0) << whole.err;
  EXPECT_THAT(whole.err, HasSubstr("5 of 5 samples"));
  for (const char* shard : {"0/2", "1/2"}) {
    const testing::Result r =
        RunCli(dir, base + "--threads 1 --shard " + std::string(shard) + " --out '" +
                        (dir / "merged").string() + "' --resume");
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  EXPECT_EQ(Files(dir / "whole"), Files(dir / "merged"));

  // The layout: keras pairs by stem, RGB images and class ids 0-6 of the same size.
  const nlohmann::json index = io::ReadJson(dir / "whole" / "dataset.json");
  ASSERT_EQ(index.at("samples").size(), 5u);
  EXPECT_EQ(index.at("classes").size(), 7u);
  std::set<int> classes;
  for (const nlohmann::json& s : index.at("samples")) {
    const std::string split = s.at("split"), stem = s.at("stem");
    const cv::Mat image =
        cv::imread((dir / "whole" / ("images_prepped_" + split) / (stem + ".png")).string(),
                   cv::IMREAD_UNCHANGED);
    const cv::Mat labels =
        cv::imread((dir / "whole" / ("annotations_prepped_" + split) / (stem + ".png")).string(),
                   cv::IMREAD_UNCHANGED);
    const cv::Mat depth =
        cv::imread((dir / "whole" / ("images_prepped_" + split) / (stem + "_depth.tiff")).string(),
                   cv::IMREAD_UNCHANGED);
    ASSERT_EQ(image.type(), CV_8UC3);
    ASSERT_EQ(labels.type(), CV_8UC1);
    ASSERT_EQ(depth.type(), CV_32FC1);
    EXPECT_EQ(image.size(), labels.size());
    EXPECT_EQ(image.size(), depth.size());
    for (int y = 0; y < labels.rows; ++y)
      for (int x = 0; x < labels.cols; ++x) classes.insert(labels.at<uint8_t>(y, x));
    EXPECT_EQ(s.at("views").at(0).at("camera").at("width").get<int>(), image.cols);
  }
  EXPECT_EQ(*classes.rbegin(), 6);
  EXPECT_EQ(classes.size(), 7u) << "every class appears in 5 samples";

  // A run killed after its atomic writes: a sample's meta gone, a temporary file left behind.
  fs::remove(dir / "merged" / "meta" / "000003.json");
  std::ofstream(dir / "merged" / "images_prepped_train" / "000009.png.tmp.1.0") << "partial";
  const testing::Result again = RunCli(dir, base + "--out '" + (dir / "merged").string() + "'");
  EXPECT_EQ(again.exit_code, 2);
  EXPECT_THAT(again.err, HasSubstr("--resume"));
  const testing::Result resumed =
      RunCli(dir, base + "--resume --out '" + (dir / "merged").string() + "'");
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;
  EXPECT_THAT(resumed.err, HasSubstr("1 made"));
  EXPECT_EQ(Files(dir / "whole"), Files(dir / "merged"));
}

TEST(DatasetCommand, BadInputFailsWithOneLine) {
  TempDir dir;
  testing::ExpectCleanFailure(dir, "dataset --config '" + kConfig.string() + "' --count 0",
                              "--count");
  testing::ExpectCleanFailure(
      dir, "dataset --config '" + kConfig.string() + "' --count 3 --shard 2/2", "--shard");
  const fs::path bad = EditedConfig(dir, "seed: 1", "seed: 1\nsede: 2");
  testing::ExpectCleanFailure(dir, "dataset --config '" + bad.string() + "' --count 3", "sede");
}

}  // namespace
}  // namespace twin
