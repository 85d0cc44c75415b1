// The committed default segmenter (assets/segmenter/model.pt, trained by the README's commands)
// on freshly generated images of specimens it never saw: its figures hold, and the pipeline's
// commands run on its labels.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "cli_runner.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/ply.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
namespace fs = std::filesystem;

const fs::path kModel = fs::path(TWIN_SOURCE_DIR) / "assets" / "segmenter" / "model.pt";
// The dataset config the default model was trained on.
constexpr const char* kModelConfig = "dataset_bench.yaml";

// A test-split-only copy of scenes/dataset.yaml: seeds and strains never trained on.
fs::path TestOnlyConfig(const TempDir& dir) {
  std::string text = Slurp(fs::path(TWIN_SOURCE_DIR) / "scenes" / kModelConfig);
  auto replace = [&](const std::string& from, const std::string& to) {
    const size_t at = text.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    text.replace(at, from.size(), to);
  };
  replace("test_fraction: 0.15", "test_fraction: 1.0");
  replace("seed: 1\n", "seed: 77\n");  // other draws than the dataset the figures came from
  const std::string scenes = fs::path(TWIN_SOURCE_DIR).string() + "/scenes/";
  replace("base_scene: ", "base_scene: " + scenes);
  replace("ct_dir: ", "ct_dir: " + scenes);
  const fs::path p = dir / "dataset.yaml";
  std::ofstream(p) << text;
  return p;
}

TEST(DefaultSegmenter, HoldsItsFiguresOnUnseenSpecimensAndFeedsThePipeline) {
  TempDir dir;
  ASSERT_TRUE(fs::exists(kModel)) << "the default model is committed under assets/segmenter";
  const testing::Result gen =
      RunCli(dir, "dataset --config '" + TestOnlyConfig(dir).string() + "' --count 8 --out '" +
                      (dir / "data").string() + "'");
  ASSERT_EQ(gen.exit_code, 0) << gen.err;
  const testing::Result seg =
      RunCli(dir, "experiment segmentation --model '" + kModel.string() + "' --data '" +
                      (dir / "data").string() + "' --json '" + (dir / "seg.json").string() + "'");
  ASSERT_EQ(seg.exit_code, 0) << seg.err;
  const nlohmann::json j = io::ReadJson(dir / "seg.json");
  EXPECT_EQ(j.at("images").get<int>(), 8);
  // README: the test split's figures; 8 fresh images scatter around them.
  constexpr double kMinMeanIou = 0.50, kMinParietalIou = 0.60;
  EXPECT_GE(j.at("segmentation").at("miou").get<double>(), kMinMeanIou) << j.dump(2);
  EXPECT_GE(j.at("segmentation").at("iou").at("left_parietal_surface").get<double>(),
            kMinParietalIou)
      << j.dump(2);
  EXPECT_GE(j.at("segmentation").at("iou").at("right_parietal_surface").get<double>(),
            kMinParietalIou)
      << j.dump(2);

  // `segment` writes class ids of the image's size.
  const nlohmann::json index = io::ReadJson(dir / "data" / "dataset.json");
  const std::string stem = index.at("samples").at(0).at("stem");
  const fs::path image = dir / "data" / "images_prepped_test" / (stem + ".png");
  const testing::Result one =
      RunCli(dir, "segment --image '" + image.string() + "' --model '" + kModel.string() +
                      "' --out '" + (dir / "labels.png").string() + "'");
  ASSERT_EQ(one.exit_code, 0) << one.err;
  const cv::Mat labels = cv::imread((dir / "labels.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(labels.type(), CV_8UC1);
  EXPECT_EQ(labels.size(), cv::imread(image.string()).size());
  double lo = 0, hi = 0;
  cv::minMaxLoc(labels, &lo, &hi);
  EXPECT_LE(hi, 6);
  EXPECT_GE(hi, 5) << "the parietals are found";

  // A model without its sidecar is one clear error.
  fs::copy_file(kModel, dir / "bare.pt");
  const testing::Result bare =
      RunCli(dir, "segment --image '" + image.string() + "' --model '" +
                      (dir / "bare.pt").string() + "' --out '" + (dir / "x.png").string() + "'");
  EXPECT_EQ(bare.exit_code, 2);
  EXPECT_THAT(bare.err, HasSubstr("bare.pt.json"));
  EXPECT_FALSE(fs::exists(dir / "x.png"));
}

}  // namespace
}  // namespace twin
