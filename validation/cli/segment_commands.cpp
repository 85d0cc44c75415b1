// `mscs-twin train-seg` and `mscs-twin segment`: the cranial-feature segmenter's training on a
// dataset folder and its use on one image.
#include <cmath>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <optional>

#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/landmarks/locate.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/assets.hpp"
#include "validation/cli/calls.hpp"
#include "validation/cli/cli.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {

nlohmann::json LocateResultJson(const pipeline::LocateResult& r) {
  nlohmann::json j = {{"success", r.success},
                      {"pixel_um", r.pixel_um},
                      {"pixel_um_found", r.scale_found},
                      {"midline_pixels", r.midline_pixels}};
  nlohmann::json sutures;
  for (int c = 1; c <= 4; ++c)
    sutures[io::LabelTable()[static_cast<size_t>(c)].name] = r.suture_pixels[c];
  j["suture_pixels"] = sutures;
  for (const auto& [name, p] : {std::pair{"bregma", &r.bregma}, std::pair{"lambda", &r.lambda}}) {
    j[std::string(name) + "_confidence"] = p->confidence;
    j[std::string(name) + "_suture_pixels"] = p->suture_pixels;
    // The suture's shape at the junction (LandmarkPoint), null where not measured.
    auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
    j[std::string(name) + "_bend_mm"] = num(p->bend_mm);
    j[std::string(name) + "_slope"] = num(p->slope);
    j[std::string(name) + "_parietal_fill"] = num(p->parietal_fill);
    if (r.success) j[std::string(name) + "_px"] = {p->px.x(), p->px.y()};
  }
  if (!r.success) j["reason"] = r.reason;
  return j;
}

}  // namespace twin::validation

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
  plot.y_label = "training loss / mIoU";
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

struct TuneArgs {
  fs::path model, data;
  std::string split = "train";
  int images = 40, threads = 0;
  bool mirror_average = false;
};

// Fits the logit bias on a split's images and writes it into the model's sidecar (atomically);
// the weights are untouched.
void RunTune(const TuneArgs& a, const Log& log) {
  if (a.images < 1) throw InputError("--images must be >= 1");
  if (a.threads < 0) throw InputError("--threads must be >= 0");
  pipeline::Segmenter m = pipeline::Segmenter::Load(a.model, a.threads);
  // The mirror image swaps the animal's left and right parietals (classes 5 and 6, DESIGN.md).
  // The bias is fitted for the mode asked for, and the sidecar records both.
  if (a.mirror_average && m.config().classes != 7)
    throw InputError(fmt::format("--mirror-average needs the 7 classes of DESIGN.md; '{}' has {}",
                                 a.model.string(), m.config().classes));
  m.set_mirror_classes(a.mirror_average ? std::vector<int>{0, 1, 2, 3, 4, 6, 5}
                                        : std::vector<int>{});
  std::vector<std::vector<cv::Mat>> logits;
  std::vector<cv::Mat> truth;
  for (const fs::path& f : pipeline::SplitImages(a.data, a.split, a.images)) {
    const cv::Mat image = io::ReadImage(f);
    const fs::path l = a.data / ("annotations_prepped_" + a.split) / (f.stem().string() + ".png");
    truth.push_back(io::ReadImage(l));
    if (image.type() != CV_8UC3 || truth.back().type() != CV_8UC1 ||
        truth.back().size() != image.size())
      throw InputError(f.string() + ": not an 8-bit colour image with same-size class ids");
    logits.push_back(m.Logits(image));
  }
  if (logits.empty())
    throw InputError(a.data.string() + ": no images in the " + a.split + " split");
  double before = 0, after = 0;
  const std::vector<double> bias = pipeline::FitLogitBias(logits, truth, &before, &after);
  const fs::path side = fs::path(a.model.string() + ".json");
  nlohmann::json j = io::ReadJson(side);
  j["logit_bias"] = bias;
  j["mirror_classes"] = m.config().mirror_classes;
  j["logit_bias_fit"] = {{"data", a.data.string()},
                         {"split", a.split},
                         {"images", logits.size()},
                         {"miou_without", before},
                         {"miou_with", after}};
  io::WriteJsonAtomic(side, j);
  log(fmt::format("tune-seg: logit bias [{:.2f}] on {} {} images: mIoU {:.4f} -> {:.4f} ({})",
                  fmt::join(bias, ", "), logits.size(), a.split, before, after, side.string()));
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

  // locate: bregma and lambda from the segmenter's labels; a point not found is never guessed.
  struct LocateArgs {
    fs::path image, model, json, overlay, left, right, calib;
    std::optional<double> pixel_um;
    int threads = 0;
    pipeline::SgbmOptions sgbm;
  };
  auto l = std::make_shared<LocateArgs>();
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
  out->push_back(
      {loc, [l, sinks] {
         const bool stereo = !l->left.empty() || !l->right.empty() || !l->calib.empty();
         if (stereo && (l->left.empty() || l->right.empty() || l->calib.empty()))
           throw InputError("locate: --left, --right and --calib go together");
         if (stereo && l->image.empty()) l->image = l->left;
         if (stereo && l->image != l->left)
           throw InputError("locate: with --left, --image is the left image (give one)");
         if (stereo && pipeline::CalibrationKind(l->calib) != "pinhole")
           throw InputError(
               fmt::format("locate: '{}' is not a pinhole calibration (the left camera frame needs "
                           "one; `calibrate pinhole` makes it)",
                           l->calib.string()));
         if (l->image.empty()) throw InputError("locate: --image (or --left) is required");
         l->sgbm.Check();
         const cv::Mat image = io::ReadImage(l->image, 1 /*IMREAD_COLOR*/);
         if (l->threads < 0) throw InputError("--threads must be >= 0");
         if (l->pixel_um && !(*l->pixel_um > 0 && *l->pixel_um < 10000))
           throw InputError(fmt::format("--pixel-um must be in (0, 10000), got {}", *l->pixel_um));
         const pipeline::Segmenter m = pipeline::Segmenter::Load(l->model, l->threads);
         const pipeline::LocateResult r =
             pipeline::Locate(image, l->pixel_um, m, pipeline::LocateOptions());
         nlohmann::json j = {{"image", l->image.string()}};
         j.update(LocateResultJson(r));
         if (stereo && r.success) {
           const pipeline::PinholeStereo cal = pipeline::ReadPinholeStereo(l->calib);
           const cv::Mat right = io::ReadImage(l->right, 1 /*IMREAD_COLOR*/);
           const std::vector<Eigen::Vector3d> p =
               pipeline::PointsFromStereo(cal, image, right, l->sgbm, {r.bregma.px, r.lambda.px});
           for (int k = 0; k < 2; ++k) {
             const char* name = k == 0 ? "bregma_mm" : "lambda_mm";
             if (p[k].allFinite()) {
               j[name] = {p[k].x(), p[k].y(), p[k].z()};
             } else {
               j[name] = nullptr;
               j["reason_3d"] = "the pair gives no depth at a point";
             }
           }
         }
         io::WriteJsonAtomic(l->json, j);
         if (!l->overlay.empty()) io::WritePng(l->overlay, pipeline::LocateOverlay(image, r));
         if (!r.success) {
           sinks.log("mscs-twin: locate: not found: " + r.reason);
           std::exit(3);
         }
         sinks.log(fmt::format(
             "locate: bregma ({:.1f}, {:.1f}) lambda ({:.1f}, {:.1f}) px, {:.2f} mm apart "
             "at {:.1f} µm a pixel{}",
             r.bregma.px.x(), r.bregma.px.y(), r.lambda.px.x(), r.lambda.px.y(),
             (r.bregma.px - r.lambda.px).norm() * r.pixel_um / 1000, r.pixel_um,
             r.scale_found ? " (found)" : ""));
       }});

  auto u = std::make_shared<TuneArgs>();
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

}  // namespace twin::validation::cli
