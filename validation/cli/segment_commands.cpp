// `mscs-twin train-seg` and `mscs-twin segment`: the cranial-feature segmenter's training on a
// dataset folder and its use on one image.
#include <cmath>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/cli/cli.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation::cli {
namespace fs = std::filesystem;
namespace {

struct SegmentArgs {
  fs::path image, model, out;
  int threads = 0;
};

// The training record beside the model: <model>.csv (one row per epoch) and <model>_training.png.
void WriteTrainingRecord(const fs::path& model, const std::vector<pipeline::SegmenterEpoch>& h) {
  std::vector<std::string> header = {"epoch", "loss", "miou", "seconds"};
  for (const io::LabelClass& c : io::LabelTable()) header.push_back("iou_" + c.name);
  std::vector<std::vector<std::string>> rows;
  auto num = [](double v) { return std::isfinite(v) ? fmt::format("{:.5f}", v) : std::string(); };
  report::LinePlot plot;
  plot.title = "Segmenter training: loss and mean IoU on the eval images per epoch";
  plot.x_label = "epoch";
  plot.y_label = "loss (weighted cross-entropy) / mIoU";
  report::Series loss{"loss", {}, {}, report::Series::Style::kLinesPoints},
      miou{"mIoU", {}, {}, report::Series::Style::kLinesPoints};
  for (const pipeline::SegmenterEpoch& e : h) {
    std::vector<std::string> r = {fmt::format("{}", e.epoch), num(e.loss), num(e.miou),
                                  fmt::format("{:.1f}", e.seconds)};
    for (size_t c = 0; c < io::LabelTable().size(); ++c)
      r.push_back(c < e.iou.size() ? num(e.iou[c]) : "");
    rows.push_back(r);
    loss.x.push_back(e.epoch);
    loss.y.push_back(e.loss);
    miou.x.push_back(e.epoch);
    miou.y.push_back(e.miou);
  }
  report::WriteCsv(fs::path(model.string() + ".csv"), header, rows);
  plot.series = {loss, miou};
  fs::path png = model;
  png.replace_extension();
  report::WriteLinePlot(fs::path(png.string() + "_training.png"), plot);
}

}  // namespace

void AddSegmentCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto t = std::make_shared<pipeline::SegmenterTrainOptions>();
  CLI::App* train = app.add_subcommand(
      "train-seg", "Train the cranial-feature segmenter (U-Net, VGG encoder) on a dataset folder");
  train->add_option("--data", t->data_dir, "Folder written by `mscs-twin dataset`")
      ->required()
      ->check(CLI::ExistingDirectory);
  train->add_option("--out", t->out, "Model file (architecture in <out>.json beside it)")
      ->required();
  train->add_option("--epochs", t->epochs, "Epochs");
  train->add_option("--iterations", t->iterations_per_epoch, "Batches per epoch");
  train->add_option("--batch", t->batch, "Crops per batch");
  train->add_option("--crop", t->crop, "Crop size (px, a multiple of 2^levels)");
  train->add_option("--learning-rate", t->learning_rate, "Adam's learning rate (cosine decay)");
  train->add_option("--seed", t->seed, "Seed of the crops, augmentation and initial weights");
  train->add_option("--threads", t->threads, "Threads, 0 = all cores");
  train->add_option("--base-channels", t->net.base_channels, "Channels of the first level");
  train->add_option("--levels", t->net.levels, "Pooling levels");
  train->add_option("--max-channels", t->net.max_channels, "Cap on a level's channels (0: none)");
  train->add_flag("--half-resolution", t->net.half_resolution,
                  "Strided stem, U-Net at half resolution, one full-resolution block");
  train->add_option("--first-level-convs", t->net.first_level_convs,
                    "Convolutions per block at full resolution (1 or 2)");
  train->add_option("--eval-images", t->eval_images, "Test-split images scored per epoch");
  train->add_flag("--resume", t->resume, "Continue from the checkpoint beside --out");
  out->push_back({train, [t, sinks] {
                    pipeline::TrainSegmenter(
                        *t,
                        [&](const std::vector<pipeline::SegmenterEpoch>& h) {
                          WriteTrainingRecord(t->out, h);
                        },
                        sinks.log);
                  }});

  auto s = std::make_shared<SegmentArgs>();
  CLI::App* seg = app.add_subcommand("segment", "Class-id labels of an image by the segmenter");
  seg->add_option("--image", s->image, "Image (8-bit colour)")->required();
  seg->add_option("--model", s->model, "Model file written by train-seg")->required();
  seg->add_option("--out", s->out, "Label image (8-bit PNG of class ids)")->required();
  seg->add_option("--threads", s->threads, "Threads, 0 = all cores");
  out->push_back({seg, [s, sinks] {
                    const cv::Mat image = io::ReadImage(s->image);
                    if (image.type() != CV_8UC3)
                      throw InputError(s->image.string() + ": not an 8-bit colour image");
                    if (s->threads < 0) throw InputError("--threads must be >= 0");
                    const pipeline::Segmenter m = pipeline::Segmenter::Load(s->model, s->threads);
                    io::WritePng(s->out, m.Segment(image));
                    sinks.log(fmt::format("segment: {} -> {}", s->image.string(), s->out.string()));
                  }});
}

}  // namespace twin::validation::cli
