// The segmenter's commands' work on files (train-seg and its record, segment, locate, tune-seg),
// for the command line and its tests: segment_files.hpp says what each reads and writes.
#include "validation/segmentation/segment_files.hpp"

#include <cmath>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

nlohmann::json LocateResultJson(const pipeline::LocateResult& r) {
  nlohmann::json j = {{"success", r.success},
                      {"pixel_um", r.pixel_um},
                      {"pixel_um_found", r.scale_found},
                      {"midline_pixels", r.midline_pixels}};
  nlohmann::json sutures;
  for (int c = 1; c <= 4; ++c)
    sutures[io::LabelTable()[static_cast<size_t>(c)].name] = r.suture_pixels[c];
  j["suture_pixels"] = sutures;
  j["upside_down"] = r.upside_down;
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

// Fits the logit bias on a split's images and writes it into the model's sidecar (atomically);
// the weights are untouched.
void RunTune(const TuneFiles& a, const Log& log) {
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

void RunTrainSeg(const pipeline::SegmenterTrainOptions& t, const Log& log) {
  pipeline::TrainSegmenter(
      t, [&](const std::vector<pipeline::SegmenterEpoch>& h) { WriteTrainingRecord(t.out, h); },
      log);
}

void RunSegment(const SegmentFiles& s, const Log& log) {
  const cv::Mat image = io::ReadImage(s.image);
  if (image.type() != CV_8UC3) throw InputError(s.image.string() + ": not an 8-bit colour image");
  if (s.threads < 0) throw InputError("--threads must be >= 0");
  const pipeline::Segmenter m = pipeline::Segmenter::Load(s.model, s.threads);
  io::WritePng(s.out, m.Segment(image));
  log(fmt::format("segment: {} -> {}", s.image.string(), s.out.string()));
}

bool RunLocate(LocateFiles& l, const Log& log) {
  const bool stereo = !l.left.empty() || !l.right.empty() || !l.calib.empty();
  if (stereo && (l.left.empty() || l.right.empty() || l.calib.empty()))
    throw InputError("locate: --left, --right and --calib go together");
  if (stereo && l.image.empty()) l.image = l.left;
  if (stereo && l.image != l.left)
    throw InputError("locate: with --left, --image is the left image (give one)");
  if (stereo && pipeline::CalibrationKind(l.calib) != "pinhole")
    throw InputError(
        fmt::format("locate: '{}' is not a pinhole calibration (the left camera frame needs "
                    "one; `calibrate pinhole` makes it)",
                    l.calib.string()));
  if (l.image.empty()) throw InputError("locate: --image (or --left) is required");
  l.sgbm.Check();
  const cv::Mat image = io::ReadImage(l.image, 1 /*IMREAD_COLOR*/);
  if (l.threads < 0) throw InputError("--threads must be >= 0");
  if (l.pixel_um && !(*l.pixel_um > 0 && *l.pixel_um < 10000))
    throw InputError(fmt::format("--pixel-um must be in (0, 10000), got {}", *l.pixel_um));
  const pipeline::Segmenter m = pipeline::Segmenter::Load(l.model, l.threads);
  const pipeline::LocateResult r =
      pipeline::Locate(image, l.pixel_um, m, pipeline::LocateOptions());
  nlohmann::json j = {{"image", l.image.string()}};
  j.update(LocateResultJson(r));
  if (stereo && r.success) {
    const pipeline::PinholeStereo cal = pipeline::ReadPinholeStereo(l.calib);
    const cv::Mat right = io::ReadImage(l.right, 1 /*IMREAD_COLOR*/);
    const std::vector<Eigen::Vector3d> p =
        pipeline::PointsFromStereo(cal, image, right, l.sgbm, {r.bregma.px, r.lambda.px});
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
  io::WriteJsonAtomic(l.json, j);
  if (!l.overlay.empty()) io::WritePng(l.overlay, pipeline::LocateOverlay(image, r));
  if (!r.success) {
    log("mscs-twin: locate: not found: " + r.reason);
    return false;
  }
  log(
      fmt::format("locate: bregma ({:.1f}, {:.1f}) lambda ({:.1f}, {:.1f}) px, {:.2f} mm apart "
                  "at {:.1f} µm a pixel{}",
                  r.bregma.px.x(), r.bregma.px.y(), r.lambda.px.x(), r.lambda.px.y(),
                  (r.bregma.px - r.lambda.px).norm() * r.pixel_um / 1000, r.pixel_um,
                  r.scale_found ? " (found)" : ""));
  return true;
}

}  // namespace twin::validation
