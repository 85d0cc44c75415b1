// The segmenter (pipeline only, rule 1): exact IoU arithmetic; training on a small keras-layout
// folder learns a task a network must get right, saves what a loader rebuilds, and resumes.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "test_util.hpp"

namespace twin::pipeline {
namespace {

namespace fs = std::filesystem;
using testing::TempDir;

TEST(SegmentationScores, IouFromTheConfusionMatrix) {
  cv::Mat truth(4, 4, CV_8U, cv::Scalar(0)), pred(4, 4, CV_8U, cv::Scalar(0));
  truth(cv::Rect(0, 0, 2, 4)).setTo(1);  // 8 pixels of class 1
  pred(cv::Rect(0, 0, 3, 4)).setTo(1);   // 12 predicted: 8 right, 4 wrong
  SegmentationScores s(3);
  s.Add(truth, pred);
  EXPECT_DOUBLE_EQ(s.Iou(1), 8.0 / 12);
  EXPECT_DOUBLE_EQ(s.Iou(0), 4.0 / 8);
  EXPECT_TRUE(std::isnan(s.Iou(2)));  // in neither: left out of the mean
  EXPECT_DOUBLE_EQ(s.MeanIou(), (8.0 / 12 + 4.0 / 8) / 2);
  EXPECT_THROW(s.Add(truth, cv::Mat(3, 4, CV_8U, cv::Scalar(0))), InputError);
  EXPECT_THROW(s.Add(truth, cv::Mat(4, 4, CV_8U, cv::Scalar(7))), InputError);
}

// Images of a bright disc (class 1) and a dark bar (class 2) on a textured background.
void WriteToyDataset(const fs::path& dir, int train, int test) {
  cv::RNG rng(5);
  for (const auto& [split, n] : {std::pair<std::string, int>{"train", train}, {"test", test}}) {
    fs::create_directories(dir / ("images_prepped_" + split));
    fs::create_directories(dir / ("annotations_prepped_" + split));
    for (int i = 0; i < n; ++i) {
      cv::Mat img(64, 96, CV_8UC3), lab(64, 96, CV_8U, cv::Scalar(0));
      rng.fill(img, cv::RNG::UNIFORM, 90, 140);
      const cv::Point c(rng.uniform(16, 80), rng.uniform(16, 48));
      cv::circle(img, c, 10, cv::Scalar(230, 230, 230), -1);
      cv::circle(lab, c, 10, cv::Scalar(1), -1);
      const int x = rng.uniform(4, 88);
      cv::rectangle(img, cv::Rect(x, 0, 4, 64), cv::Scalar(20, 20, 20), -1);
      cv::rectangle(lab, cv::Rect(x, 0, 4, 64), cv::Scalar(2), -1);
      const std::string stem = cv::format("%04d", i);
      cv::imwrite((dir / ("images_prepped_" + split) / (stem + ".png")).string(), img);
      cv::imwrite((dir / ("annotations_prepped_" + split) / (stem + ".png")).string(), lab);
    }
  }
}

SegmenterTrainOptions ToyOptions(const TempDir& dir) {
  SegmenterTrainOptions o;
  o.data_dir = dir / "data";
  o.out = dir / "model.pt";
  o.net.classes = 3;
  o.net.base_channels = 8;
  o.net.levels = 2;
  o.epochs = 3;
  o.iterations_per_epoch = 40;
  o.batch = 4;
  o.crop = 48;
  o.learning_rate = 1e-2;
  o.threads = 1;
  o.eval_images = 4;
  return o;
}

// Trains without a log; every epoch's record.
std::vector<SegmenterEpoch> TrainQuietly(const SegmenterTrainOptions& o) {
  std::vector<SegmenterEpoch> seen;
  TrainSegmenter(
      o, [&](const std::vector<SegmenterEpoch>& h) { seen = h; }, [](const std::string&) {});
  return seen;
}
constexpr double kToyMinIou = 0.8;  // the toy task, learnt in 3 short epochs

// A segmenter that paints a 2 px line 8 px wide (as the class-balanced loss does to sutures):
// the line's logit beats the background's by 1 on the band and by 3 on the line itself.
TEST(LogitBias, FittedBiasTrimsAnOverWideThinClassBackToItsTruth) {
  cv::Mat truth(40, 40, CV_8U, cv::Scalar(0));
  truth.colRange(19, 21).setTo(1);
  std::vector<cv::Mat> logits(2, cv::Mat(40, 40, CV_32F, cv::Scalar(0)));
  logits[1] = cv::Mat(40, 40, CV_32F, cv::Scalar(-5));
  logits[1].colRange(16, 24).setTo(1);
  logits[1].colRange(19, 21).setTo(3);
  SegmentationScores plain(2);
  plain.Add(truth, ArgmaxWithBias(logits, {}));
  EXPECT_NEAR(plain.Iou(1), 2.0 / 8, 1e-12);
  double before = 0, after = 0;
  const std::vector<double> bias = FitLogitBias({logits}, {truth}, &before, &after);
  ASSERT_EQ(bias.size(), 2u);
  EXPECT_EQ(bias[0], 0.0);   // the background stays the reference
  EXPECT_LE(bias[1], -1.0);  // the band's margin or below (a tie goes to the background)...
  EXPECT_GT(bias[1], -3.0);  // ...above the line's
  EXPECT_EQ(before, plain.MeanIou());
  EXPECT_EQ(after, 1.0);
  SegmentationScores tuned(2);
  tuned.Add(truth, ArgmaxWithBias(logits, bias));
  EXPECT_EQ(tuned.MeanIou(), 1.0);
  EXPECT_THROW(FitLogitBias({}, {}, nullptr, nullptr), InputError);
}

// At 0/1 probabilities the Lovász extension is the set function itself: the mean over the
// classes in the truth of 1 - IoU.
TEST(Lovasz, HardProbabilitiesGiveOneMinusTheIouOfEachClassPresent) {
  cv::Mat truth(6, 8, CV_8U, cv::Scalar(0)), pred(6, 8, CV_8U, cv::Scalar(0));
  truth(cv::Rect(1, 1, 3, 4)).setTo(1);  // 12 pixels
  truth(cv::Rect(6, 0, 1, 6)).setTo(2);  // a 1 px line, 6 pixels
  pred(cv::Rect(1, 1, 4, 4)).setTo(1);   // 16: 12 right, 4 wrong
  pred(cv::Rect(5, 0, 1, 6)).setTo(2);   // the line a pixel off: IoU 0
  pred.at<uint8_t>(0, 0) = 3;            // a class absent from the truth: left out of the mean
  std::vector<cv::Mat> probs(4);
  for (int c = 0; c < 4; ++c) {
    cv::Mat m = pred == c;
    m.convertTo(probs[c], CV_32F, 1.0 / 255);
  }
  SegmentationScores s(4);
  s.Add(truth, pred);
  const double expected = ((1 - s.Iou(0)) + (1 - 12.0 / 16) + 1.0) / 3;
  EXPECT_NEAR(s.Iou(1), 12.0 / 16, 1e-12);
  constexpr double kFloatSums = 1e-6;
  EXPECT_NEAR(LovaszSoftmaxLoss(probs, truth), expected, kFloatSums);
  // A perfect prediction costs nothing.
  for (int c = 0; c < 4; ++c) {
    cv::Mat m = truth == c;
    m.convertTo(probs[c], CV_32F, 1.0 / 255);
  }
  EXPECT_NEAR(LovaszSoftmaxLoss(probs, truth), 0.0, kFloatSums);
  EXPECT_THROW(LovaszSoftmaxLoss(probs, cv::Mat(5, 8, CV_8U, cv::Scalar(0))), InputError);
}

// Soft probabilities, worked by hand: truth [1, 0], p_1 = [0.7, 0.4]. Class 1's errors sorted are
// 0.4 (a false positive) then 0.3 (its own pixel); the Jaccard loss of the first and of both is
// 1/2 and 1, so they weigh 1/2 each: 0.35. Class 0's first error, 0.4, is its own pixel (a false
// negative: the loss is 1 at once, the second weighs 0): 0.4. Mean 0.375.
TEST(Lovasz, SoftProbabilitiesWeighTheSortedErrorsByTheJaccardIncrements) {
  cv::Mat truth = (cv::Mat_<uint8_t>(1, 2) << 1, 0);
  std::vector<cv::Mat> probs = {(cv::Mat_<float>(1, 2) << 0.3f, 0.6f),
                                (cv::Mat_<float>(1, 2) << 0.7f, 0.4f)};
  EXPECT_NEAR(LovaszSoftmaxLoss(probs, truth), 0.375, 1e-6);
}

TEST(Segmenter, LearnsAToyTaskSavesWhatALoaderRebuildsAndResumes) {
  TempDir dir;
  WriteToyDataset(dir / "data", 12, 4);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.epochs = 2;
  std::vector<SegmenterEpoch> seen;
  auto record = [&](const std::vector<SegmenterEpoch>& h) { seen = h; };
  TrainSegmenter(o, record, [](const std::string&) {});
  ASSERT_EQ(seen.size(), 2u);
  // Resumed to the third epoch: the first two come from the checkpoint.
  o.epochs = 3;
  o.resume = true;
  const std::vector<SegmenterEpoch> before = seen;
  TrainSegmenter(o, record, [](const std::string&) {});
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_DOUBLE_EQ(seen[1].loss, before[1].loss);
  EXPECT_GT(seen.back().miou, kToyMinIou);
  EXPECT_LT(seen.back().loss, seen.front().loss);

  // The saved model scores the eval images exactly as training's last evaluation did.
  const Segmenter m = Segmenter::Load(o.out, 1);
  EXPECT_EQ(m.config().levels, 2);
  SegmentationScores s(3);
  for (int i = 0; i < 4; ++i) {
    const std::string stem = cv::format("%04d", i);
    const cv::Mat img = cv::imread((dir / "data/images_prepped_test" / (stem + ".png")).string());
    const cv::Mat lab = cv::imread(
        (dir / "data/annotations_prepped_test" / (stem + ".png")).string(), cv::IMREAD_UNCHANGED);
    const cv::Mat pred = m.Segment(img);
    ASSERT_EQ(pred.size(), img.size());
    s.Add(lab, pred);
  }
  EXPECT_NEAR(s.MeanIou(), seen.back().miou, 1e-12);
  EXPECT_THROW(m.Segment(cv::Mat(8, 8, CV_8U)), InputError);
}

// The half-resolution network (strided stem, one full-resolution block) learns the same task.
// Fine-tuning: one epoch from a trained model's weights starts where that model ended, far below
// one epoch from scratch; a model of another shape is refused by name.
TEST(Segmenter, InitStartsFromAModelsWeights) {
  TempDir dir;
  WriteToyDataset(dir / "data", 12, 4);
  SegmenterTrainOptions o = ToyOptions(dir);
  std::vector<SegmenterEpoch> trained, scratch, tuned;
  TrainSegmenter(
      o, [&](const std::vector<SegmenterEpoch>& h) { trained = h; }, [](const std::string&) {});
  SegmenterTrainOptions f = o;
  f.out = dir / "scratch.pt";
  f.epochs = 1;
  TrainSegmenter(
      f, [&](const std::vector<SegmenterEpoch>& h) { scratch = h; }, [](const std::string&) {});
  f.out = dir / "tuned.pt";
  f.init = o.out;
  TrainSegmenter(
      f, [&](const std::vector<SegmenterEpoch>& h) { tuned = h; }, [](const std::string&) {});
  ASSERT_EQ(tuned.size(), 1u);
  EXPECT_LT(tuned[0].loss, 0.5 * scratch[0].loss);
  EXPECT_GT(tuned[0].miou, 0.8);
  f.out = dir / "other.pt";
  f.net.base_channels = 4;
  try {
    TrainSegmenter(
        f, [](const std::vector<SegmenterEpoch>&) {}, [](const std::string&) {});
    ADD_FAILURE() << "a model of another shape was loaded";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("model.pt"));
  }
}

TEST(Segmenter, HalfResolutionNetworkLearnsTheToyTaskToo) {
  TempDir dir;
  WriteToyDataset(dir / "data", 12, 4);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.net.half_resolution = true;
  o.net.max_channels = 16;
  EXPECT_EQ(o.net.Multiple(), 8);
  o.crop = 48;
  const std::vector<SegmenterEpoch> seen = TrainQuietly(o);
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_GT(seen.back().miou, kToyMinIou);
  const Segmenter m = Segmenter::Load(o.out, 1);
  EXPECT_TRUE(m.config().half_resolution);
  EXPECT_EQ(m.config().Width(3), 16);  // 8 << 3 capped
  // An odd size is padded and cropped back.
  EXPECT_EQ(m.Segment(cv::Mat(37, 53, CV_8UC3, cv::Scalar(100, 100, 100))).size(),
            cv::Size(53, 37));
}

TEST(Segmenter, WorkingScaleShrinksFineImagesAndEnlargesCoarseOnesWithinThePixelBudget) {
  constexpr double kTol = 1e-12;
  EXPECT_NEAR(WorkingScale({960, 540}, 77, 35, 3), 2.2, kTol);                      // 77 / 35
  EXPECT_NEAR(WorkingScale({960, 540}, 80, 35, 1), std::sqrt(1e6 / 518400), kTol);  // budget
  EXPECT_NEAR(WorkingScale({1000, 1000}, 10, 35, 3), 10.0 / 35, kTol);
  EXPECT_NEAR(WorkingScale({4000, 3000}, 10, 35, 3), 10.0 / 35, kTol);  // shrinking: no budget
  cv::Mat labels(20, 20, CV_8U, cv::Scalar(0));
  labels(cv::Rect(0, 0, 10, 20)).setTo(3);
  const cv::Mat up = ResampleToWorkingScale(labels, 1.5, true);
  EXPECT_EQ(up.size(), cv::Size(30, 30));
  for (int y = 0; y < up.rows; ++y)
    for (int x = 0; x < up.cols; ++x)
      EXPECT_TRUE(up.at<uint8_t>(y, x) == 0 || up.at<uint8_t>(y, x) == 3);
  EXPECT_EQ(ResampleToWorkingScale(labels, 1, true).data, labels.data);  // no copy at 1
}

TEST(Segmenter, TrainsAtAWorkingScaleFromEachImagesMetaScale) {
  TempDir dir;
  WriteToyDataset(dir / "data", 12, 4);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.pixel_um = 10;  // the toy images are at 15 µm: enlarged 1.5 times
  EXPECT_THROW(
      {
        try {
          TrainQuietly(o);
        } catch (const InputError& e) {
          EXPECT_THAT(e.what(), ::testing::HasSubstr("no meta/"));
          throw;
        }
      },
      InputError);
  fs::create_directories(dir / "data" / "meta");
  for (const auto& [split, n] : {std::pair<std::string, int>{"train", 12}, {"test", 4}}) {
    for (int i = 0; i < n; ++i) {
      const std::string image = cv::format("%04d.png", i);
      nlohmann::json view = {{"image", image}, {"pixel_um", 15}};
      io::WriteJsonAtomic(
          dir / "data" / "meta" / (split + image + ".json"),
          nlohmann::json{{"split", split}, {"views", nlohmann::json::array({view})}});
    }
  }
  const std::vector<SegmenterEpoch> seen = TrainQuietly(o);
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_GT(seen.back().miou, kToyMinIou);  // scored at the working scale
  // An image without its scale is named.
  fs::remove(dir / "data" / "meta" / "train0003.png.json");
  try {
    TrainQuietly(o);
    ADD_FAILURE() << "trained without an image's scale";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("0003.png: no pixel_um"));
  }
}

TEST(Segmenter, LovaszTermTrainsTheToyTaskToo) {
  TempDir dir;
  WriteToyDataset(dir / "data", 12, 4);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.lovasz_weight = 1;
  const std::vector<SegmenterEpoch> seen = TrainQuietly(o);
  ASSERT_EQ(seen.size(), 3u);
  EXPECT_GT(seen.back().miou, kToyMinIou);
  o.lovasz_weight = -1;
  EXPECT_THROW(o.Check(), InputError);
}

TEST(Segmenter, TrainingBeyondTheMemoryLimitIsRefusedUpFront) {
  TempDir dir;
  WriteToyDataset(dir / "data", 4, 1);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.max_memory_mb = 100;  // below the 500 MB base alone
  try {
    TrainQuietly(o);
    ADD_FAILURE() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("above the limit of 100 MB (--max-memory-mb)"));
  }
  EXPECT_FALSE(fs::exists(o.out));
  EXPECT_FALSE(fs::exists(o.out.string() + ".checkpoint"));
}

// Mirror averaging: the logits are the mean of the image's and of the mirror image's, mirrored
// back with the classes permuted (here 1 and 2 swapped).
TEST(Segmenter, MirrorAveragingIsTheMeanOfBothPasses) {
  TempDir dir;
  WriteToyDataset(dir / "data", 4, 1);
  SegmenterTrainOptions o = ToyOptions(dir);
  o.epochs = 1;
  o.iterations_per_epoch = 5;
  TrainQuietly(o);
  Segmenter m = Segmenter::Load(o.out, 1);
  const cv::Mat image = cv::imread((dir / "data" / "images_prepped_test" / "0000.png").string());
  cv::Mat mirror;
  cv::flip(image, mirror, 1);
  const std::vector<cv::Mat> plain = m.Logits(image), flipped = m.Logits(mirror);
  m.set_mirror_classes({0, 2, 1});
  const std::vector<cv::Mat> averaged = m.Logits(image);
  ASSERT_EQ(averaged.size(), 3u);
  constexpr float kFloatPasses = 1e-4f;  // one batched pass against two single ones
  for (int k = 0; k < 3; ++k) {
    cv::Mat back;
    cv::flip(flipped[k == 0 ? 0 : 3 - k], back, 1);
    const cv::Mat expected = (plain[k] + back) * 0.5;
    EXPECT_LT(cv::norm(averaged[k], expected, cv::NORM_INF), kFloatPasses) << k;
  }
  EXPECT_THROW(m.set_mirror_classes({0, 1, 1}), InputError);
  EXPECT_THROW(m.set_mirror_classes({0, 1}), InputError);
}

TEST(Segmenter, BadInputIsAnError) {
  TempDir dir;
  EXPECT_THROW(Segmenter::Load(dir / "none.pt"), InputError);
  std::ofstream(dir / "w.pt") << "not weights";
  EXPECT_THROW(Segmenter::Load(dir / "w.pt"), InputError);  // no sidecar
  std::ofstream(dir / "w.pt.json") << R"({"architecture": "unet-vgg", "classes": 7,
                                        "base_channels": 8, "levels": 4})";
  EXPECT_THROW(Segmenter::Load(dir / "w.pt"), InputError);  // not torch weights
  SegmenterTrainOptions o = ToyOptions(dir);
  o.crop = 50;  // not a multiple of 4
  EXPECT_THROW(o.Check(), InputError);
  o = ToyOptions(dir);
  o.net.max_channels = 4;  // below the base channels
  EXPECT_THROW(o.Check(), InputError);
  o = ToyOptions(dir);
  EXPECT_THROW(TrainSegmenter(o, {}, {}), InputError);  // no data folder
}

}  // namespace
}  // namespace twin::pipeline
