// `mscs-twin train-seg`, `segment`, `locate` and `tune-seg`: the cranial-feature segmenter's
// options; the work is in validation/segmentation/segment_files.
#include <cstdlib>

#include "pipeline/segmentation/segmenter.hpp"
#include "validation/assets.hpp"
#include "validation/cli/cli.hpp"
#include "validation/segmentation/segment_files.hpp"

namespace twin::validation::cli {
namespace {

void AddTrainSeg(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto t = std::make_shared<pipeline::SegmenterTrainOptions>();
  CLI::App* train = app.add_subcommand(
      "train-seg", "Train the cranial-feature segmenter (U-Net, VGG encoder) on a dataset folder");
  train->add_option("--data", t->data_dir, "Folder written by `mscs-twin dataset`")
      ->required()
      ->check(CLI::ExistingDirectory);
  train->add_option("--out", t->out, "Model file (architecture in <out>.json beside it)")
      ->required();
  AddNumber(train, "--epochs", &t->epochs, 1, 100000, "Epochs");
  AddNumber(train, "--iterations", &t->iterations_per_epoch, 1, 1e7, "Batches per epoch");
  AddNumber(train, "--batch", &t->batch, 1, 1024, "Crops per batch");
  AddNumber(train, "--crop", &t->crop, 16, 8192, "Crop size (px, a multiple of 2^levels)");
  AddNumber(train, "--learning-rate", &t->learning_rate, 1e-9, 1,
            "Adam's learning rate (cosine decay)");
  AddNumber(train, "--seed", &t->seed, 0, kMaxSeed,
            "Seed of the crops, augmentation and initial weights");
  AddThreadsOption(train, &t->threads);
  AddNumber(train, "--base-channels", &t->net.base_channels, 1, 256, "Channels of the first level");
  AddNumber(train, "--levels", &t->net.levels, 1, 6, "Pooling levels");
  AddNumber(train, "--max-channels", &t->net.max_channels, 0, 4096,
            "Cap on a level's channels (0: none)");
  train->add_flag("--half-resolution", t->net.half_resolution,
                  "Strided stem, U-Net at half resolution, one full-resolution block");
  AddNumber(train, "--first-level-convs", &t->net.first_level_convs, 1, 2,
            "Convolutions per block at full resolution (1 or 2)");
  AddNumber(train, "--eval-images", &t->eval_images, 0, 1e6, "Test-split images scored per epoch");
  AddNumber(train, "--lovasz", &t->lovasz_weight, 0, 100,
            "Weight of a Lovász-softmax (mean IoU) term added to the cross-entropy");
  AddNumber(train, "--pixel-um", &t->pixel_um, 0, 1000,
            "Resample every image to this scale first (µm a pixel at the skull, from the "
            "dataset's meta; locate segments at 35), 0: as they are");
  AddNumber(train, "--scale-jitter", &t->scale_jitter, 0, 1,
            "With --pixel-um: crops drawn at scales within 1/(1+j) .. 1+j of it");
  AddNumber(train, "--max-memory-mb", &t->max_memory_mb, 0, 1e9,
            "Refuse up front when the estimated peak memory exceeds this (MB; 0: 80% of "
            "this machine's)");
  train->add_flag("--resume", t->resume, "Continue from the checkpoint beside --out");
  train->add_option("--init", t->init,
                    "Start from this model's weights (same shape; a fresh optimiser): fine-tuning");
  out->push_back({train, [t, sinks] { RunTrainSeg(*t, sinks.log); }});
}

void AddSegment(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto s = std::make_shared<SegmentFiles>();
  CLI::App* seg = app.add_subcommand("segment", "Class-id labels of an image by the segmenter");
  seg->add_option("--image", s->image, "Image (8-bit colour)")->required();
  seg->add_option("--model", s->model, "Model file written by train-seg")->required();
  seg->add_option("--out", s->out, "Label image (8-bit PNG of class ids)")->required();
  AddThreadsOption(seg, &s->threads);
  out->push_back({seg, [s, sinks] { RunSegment(*s, sinks.log); }});
}

void AddLocate(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto l = std::make_shared<LocateFiles>();
  l->model = DefaultAsset("assets/locate/model.pt");
  CLI::App* loc = app.add_subcommand(
      "locate", "Bregma and lambda in an image of an exposed skull (the segmenter's sutures)");
  loc->add_option("--image", l->image, "Image (8-bit colour)");
  AddNumber(loc, "--pixel-um", &l->pixel_um, 0.1, 1000,
            "The image's scale at the skull, µm per pixel (without it the scale is searched "
            "for, assuming an adult's 4.2 mm from bregma to lambda)");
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
  AddNumber(tune, "--images", &u->images, 1, 1e6, "Images to fit on (40)");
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
