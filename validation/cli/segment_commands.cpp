// `mscs-twin train-seg`, `segment`, `locate` and `tune-seg`: the cranial-feature segmenter's
// options; the work is in validation/segmentation/segment_files.
#include <cstdlib>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/assets.hpp"
#include "validation/cli/cli.hpp"
#include "validation/segmentation/segment_files.hpp"

namespace twin::validation::cli {
namespace fs = std::filesystem;
namespace {

struct SegmentArgs {
  fs::path image, model, out;
  int threads = 0;
};

void AddTrainSeg(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto t = std::make_shared<pipeline::SegmenterTrainOptions>();
  CLI::App* train = app.add_subcommand(
      "train-seg", "Train the cranial-feature segmenter (U-Net, VGG encoder) on a dataset folder");
  train->add_option("--data", t->data_dir, "Folder written by `mscs-twin dataset`")
      ->required()
      ->check(CLI::ExistingDirectory);
  train->add_option("--out", t->out, "Model file (architecture in <out>.json beside it)")
      ->required();
  train->add_option("--epochs", t->epochs, "Epochs")->check(InRange(1, 100000));
  train->add_option("--iterations", t->iterations_per_epoch, "Batches per epoch")
      ->check(InRange(1, 1e7));
  train->add_option("--batch", t->batch, "Crops per batch")->check(InRange(1, 1024));
  train->add_option("--crop", t->crop, "Crop size (px, a multiple of 2^levels)")
      ->check(InRange(16, 8192));
  train->add_option("--learning-rate", t->learning_rate, "Adam's learning rate (cosine decay)")
      ->check(InRange(1e-9, 1));
  train->add_option("--seed", t->seed, "Seed of the crops, augmentation and initial weights")
      ->check(InRange(0, kMaxSeed));
  AddThreadsOption(train, &t->threads);
  train->add_option("--base-channels", t->net.base_channels, "Channels of the first level")
      ->check(InRange(1, 256));
  train->add_option("--levels", t->net.levels, "Pooling levels")->check(InRange(1, 6));
  train->add_option("--max-channels", t->net.max_channels, "Cap on a level's channels (0: none)")
      ->check(InRange(0, 4096));
  train->add_flag("--half-resolution", t->net.half_resolution,
                  "Strided stem, U-Net at half resolution, one full-resolution block");
  train
      ->add_option("--first-level-convs", t->net.first_level_convs,
                   "Convolutions per block at full resolution (1 or 2)")
      ->check(InRange(1, 2));
  train->add_option("--eval-images", t->eval_images, "Test-split images scored per epoch")
      ->check(InRange(0, 1e6));
  train
      ->add_option("--lovasz", t->lovasz_weight,
                   "Weight of a Lovász-softmax (mean IoU) term added to the cross-entropy")
      ->check(InRange(0, 100));
  train
      ->add_option("--pixel-um", t->pixel_um,
                   "Resample every image to this scale first (µm a pixel at the skull, from the "
                   "dataset's meta; locate segments at 35), 0: as they are")
      ->check(InRange(0, 1000));
  train
      ->add_option("--scale-jitter", t->scale_jitter,
                   "With --pixel-um: crops drawn at scales within 1/(1+j) .. 1+j of it")
      ->check(InRange(0, 1));
  train
      ->add_option("--max-memory-mb", t->max_memory_mb,
                   "Refuse up front when the estimated peak memory exceeds this (MB; 0: 80% of "
                   "this machine's)")
      ->check(InRange(0, 1e9));
  train->add_flag("--resume", t->resume, "Continue from the checkpoint beside --out");
  train->add_option("--init", t->init,
                    "Start from this model's weights (same shape; a fresh optimiser): fine-tuning");
  out->push_back({train, [t, sinks] {
                    pipeline::TrainSegmenter(
                        *t,
                        [&](const std::vector<pipeline::SegmenterEpoch>& h) {
                          WriteTrainingRecord(t->out, h);
                        },
                        sinks.log);
                  }});
}

void AddSegment(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto s = std::make_shared<SegmentArgs>();
  CLI::App* seg = app.add_subcommand("segment", "Class-id labels of an image by the segmenter");
  seg->add_option("--image", s->image, "Image (8-bit colour)")->required();
  seg->add_option("--model", s->model, "Model file written by train-seg")->required();
  seg->add_option("--out", s->out, "Label image (8-bit PNG of class ids)")->required();
  AddThreadsOption(seg, &s->threads);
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

void AddLocate(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto l = std::make_shared<LocateFiles>();
  l->model = DefaultAsset("assets/locate/model.pt");
  CLI::App* loc = app.add_subcommand(
      "locate", "Bregma and lambda in an image of an exposed skull (the segmenter's sutures)");
  loc->add_option("--image", l->image, "Image (8-bit colour)");
  loc->add_option("--pixel-um", l->pixel_um,
                  "The image's scale at the skull, µm per pixel (without it the scale is searched "
                  "for, assuming an adult's 4.2 mm from bregma to lambda)")
      ->check(InRange(0.1, 1000));
  loc->add_option("--model", l->model, "Segmenter model (default: assets/locate/model.pt)");
  loc->add_option("--json", l->json, "Result: bregma_px, lambda_px, confidences, sutures")
      ->required();
  loc->add_option("--overlay", l->overlay, "The image with the labels and points (PNG)");
  AddThreadsOption(loc, &l->threads);
  loc->add_option("--left", l->left,
                  "With --right and --calib: also bregma_mm and lambda_mm in the left camera "
                  "frame from the stereo pipeline's depth (--image is then the left image)");
  loc->add_option("--right", l->right, "The right image of the pair");
  loc->add_option("--calib", l->calib, "The pair's pinhole calibration file (`calibrate pinhole`)");
  AddSgbmOptions(loc, &l->sgbm);
  out->push_back({loc, [l, sinks] {
                    if (!RunLocate(*l, sinks.log)) std::exit(3);  // one line said why
                  }});
}

void AddTuneSeg(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto u = std::make_shared<TuneFiles>();
  CLI::App* tune = app.add_subcommand(
      "tune-seg", "Fit the segmenter's per-class logit bias on a dataset split (not the test one)");
  tune->add_option("--model", u->model, "Model file written by train-seg")->required();
  tune->add_option("--data", u->data, "Folder written by `mscs-twin dataset`")
      ->required()
      ->check(CLI::ExistingDirectory);
  tune->add_option("--split", u->split, "train (default) or test")
      ->check(CLI::IsMember({"train", "test"}));
  tune->add_option("--images", u->images, "Images to fit on (40)")->check(InRange(1, 1e6));
  AddThreadsOption(tune, &u->threads);
  tune->add_flag("--mirror-average", u->mirror_average,
                 "Average each image's logits with its mirror image's (1.75x the time); saved "
                 "in the sidecar with the bias (without it, averaging is turned off)");
  out->push_back({tune, [u, sinks] { RunTune(*u, sinks.log); }});
}

}  // namespace

void AddSegmentCommands(CLI::App& app, const Sinks& sinks, Commands* out) {
  AddTrainSeg(app, sinks, out);
  AddSegment(app, sinks, out);
  AddLocate(app, sinks, out);
  AddTuneSeg(app, sinks, out);
}

}  // namespace twin::validation::cli
