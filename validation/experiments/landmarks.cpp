#include "validation/experiments/landmarks.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/landmarks/locate.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "sim/camera.hpp"
#include "sim/renderer.hpp"
#include "validation/experiments/field_colour.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/report/csv.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

double Median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

double Mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? std::nan("") : s / v.size();
}

// Tiles of the overlays, each `tile` px wide, `columns` across.
cv::Mat Montage(const std::vector<cv::Mat>& images, int tile, int columns) {
  if (images.empty()) return {};
  std::vector<cv::Mat> rows, row;
  int height = 0;
  for (const cv::Mat& im : images) height = std::max(height, im.rows * tile / im.cols);
  for (size_t i = 0; i < images.size(); ++i) {
    cv::Mat t(height, tile, CV_8UC3, cv::Scalar(40, 40, 40)), small;
    cv::resize(images[i], small, cv::Size(tile, images[i].rows * tile / images[i].cols), 0, 0,
               cv::INTER_AREA);
    small.copyTo(t(cv::Rect(0, 0, small.cols, small.rows)));
    row.push_back(t);
    if (static_cast<int>(row.size()) == columns || i + 1 == images.size()) {
      while (static_cast<int>(row.size()) < columns)
        row.emplace_back(height, tile, CV_8UC3, cv::Scalar(40, 40, 40));
      cv::Mat r;
      cv::hconcat(row, r);
      rows.push_back(r);
      row.clear();
    }
  }
  cv::Mat out;
  cv::vconcat(rows, out);
  return out;
}

// The figures over the cases, and the CSV, report and figure of overlays.
void Summarise(const LandmarksOptions& o, const std::vector<cv::Mat>& overlays,
               const std::vector<cv::Mat>& tiles, LandmarksResult* out, const Log& log) {
  if (!tiles.empty()) {
    cv::Mat row;
    cv::hconcat(tiles, row);
    io::WritePng(o.out_dir / "figure.png", row);
  }
  LandmarksResult& r = *out;
  std::vector<double> eb, el, both, ms, b3, l3;
  for (const LandmarkCase& c : r.cases) {
    ms.push_back(c.ms);
    if (!c.found) continue;
    eb.push_back(c.bregma_error_mm);
    el.push_back(c.lambda_error_mm);
    both.push_back(c.bregma_error_mm);
    both.push_back(c.lambda_error_mm);
    if (std::isfinite(c.bregma_3d_error_mm)) b3.push_back(c.bregma_3d_error_mm);
    if (std::isfinite(c.lambda_3d_error_mm)) l3.push_back(c.lambda_3d_error_mm);
  }
  r.with_depth = static_cast<int>(b3.size());
  if (!b3.empty()) {
    r.bregma_3d_mean_mm = Mean(b3);
    r.bregma_3d_median_mm = Median(b3);
    r.bregma_3d_max_mm = *std::max_element(b3.begin(), b3.end());
  }
  if (!l3.empty()) {
    r.lambda_3d_mean_mm = Mean(l3);
    r.lambda_3d_median_mm = Median(l3);
  }
  r.found_fraction = r.images ? static_cast<double>(r.found) / r.images : 0;
  r.bregma_mean_mm = Mean(eb);
  r.bregma_median_mm = Median(eb);
  r.bregma_max_mm = eb.empty() ? std::nan("") : *std::max_element(eb.begin(), eb.end());
  r.lambda_mean_mm = Mean(el);
  r.lambda_median_mm = Median(el);
  r.lambda_max_mm = el.empty() ? std::nan("") : *std::max_element(el.begin(), el.end());
  r.median_2d_mm = Median(both);
  r.ms_median = Median(ms);
  if (r.with_depth > 0) {
    log(
        fmt::format("landmarks: 3D bregma {:.3f} mm mean ({:.3f} median, {:.3f} max), lambda "
                    "{:.3f} mm mean over {} frames with depth",
                    r.bregma_3d_mean_mm, r.bregma_3d_median_mm, r.bregma_3d_max_mm,
                    r.lambda_3d_mean_mm, r.with_depth));
  }
  if (!overlays.empty()) io::WritePng(o.out_dir / "overlays.png", Montage(overlays, 320, 4));
  std::vector<std::vector<std::string>> rows;
  for (const LandmarkCase& c : r.cases) {
    rows.push_back({c.image, fmt::format("{:.2f}", c.pixel_um), c.found ? "1" : "0",
                    c.found ? fmt::format("{:.2f}", c.bregma_error_px) : "",
                    c.found ? fmt::format("{:.4f}", c.bregma_error_mm) : "",
                    c.found ? fmt::format("{:.2f}", c.lambda_error_px) : "",
                    c.found ? fmt::format("{:.4f}", c.lambda_error_mm) : "",
                    fmt::format("{:.3f}", c.bregma_confidence),
                    fmt::format("{:.3f}", c.lambda_confidence), fmt::format("{:.1f}", c.ms),
                    c.reason});
  }
  report::WriteCsv(
      o.out_dir / "landmarks.csv",
      {"image", "pixel_um", "found", "bregma_error_px", "bregma_error_mm", "lambda_error_px",
       "lambda_error_mm", "bregma_confidence", "lambda_confidence", "ms", "reason"},
      rows);
  std::string md = fmt::format(
      "# Landmarks: bregma and lambda located against the truth\n\nSource: `{}`{}\n\n"
      "| images | skipped (a point out of view or hidden) | both found | bregma mean / median / "
      "max "
      "mm | lambda mean / median / max mm | median 2D error mm | ms per image (median) |\n"
      "|---|---|---|---|---|---|---|\n"
      "| {} | {} | {} ({:.1f} %) | {:.3f} / {:.3f} / {:.3f} | {:.3f} / {:.3f} / {:.3f} | {:.3f} | "
      "{:.0f} |\n\n![overlays](overlays.png)\n\nOverlays: the labels, bregma (magenta) and lambda "
      "(cyan) as located, the truth as white crosses.\n\n| image | found | bregma mm | lambda mm | "
      "why not |\n|---|---|---|---|---|\n",
      r.source, o.exact_labels ? " (exact labels)" : "", r.images, r.skipped, r.found,
      100 * r.found_fraction, r.bregma_mean_mm, r.bregma_median_mm, r.bregma_max_mm,
      r.lambda_mean_mm, r.lambda_median_mm, r.lambda_max_mm, r.median_2d_mm, r.ms_median);
  for (const LandmarkCase& c : r.cases) {
    md += c.found ? fmt::format("| {} | yes | {:.3f} | {:.3f} | |\n", c.image, c.bregma_error_mm,
                                c.lambda_error_mm)
                  : fmt::format("| {} | no | | | {} |\n", c.image, c.reason);
  }
  io::WriteFileAtomic(o.out_dir / "report.md", md);
  log(
      fmt::format("landmarks: {} of {} images found ({:.1f} %, {} skipped); bregma {:.3f} mm mean "
                  "({:.3f} median), lambda {:.3f} mm mean ({:.3f} median)",
                  r.found, r.images, 100 * r.found_fraction, r.skipped, r.bregma_mean_mm,
                  r.bregma_median_mm, r.lambda_mean_mm, r.lambda_median_mm));
}

// An overlay cropped to `mm` around `centre_px` and resampled to 25 µm a pixel.
cv::Mat Tile(const cv::Mat& overlay, const Eigen::Vector2d& centre_px, double pixel_um, double mm) {
  constexpr double kTileUm = 25;
  const int side = static_cast<int>(std::lround(mm * 1000 / kTileUm));
  const double k = pixel_um / kTileUm;  // tile px per image px
  // Tile pixel (u, v) <- image pixel centre + ((u, v) - side/2) / k.
  cv::Mat map = (cv::Mat_<double>(2, 3) << k, 0, side / 2.0 - k * centre_px.x(), 0, k,
                 side / 2.0 - k * centre_px.y());
  cv::Mat t;
  cv::warpAffine(overlay, t, map, cv::Size(side, side), cv::INTER_AREA, cv::BORDER_CONSTANT,
                 cv::Scalar(40, 40, 40));
  return t;
}

// What one located image adds: its case scored against the truth's pixels, its overlay (the
// truth as white crosses) written and kept for the figures.
struct Collected {
  LandmarksResult result;
  std::vector<cv::Mat> overlays, tiles;
};
void AddCase(const LandmarksOptions& o, const cv::Mat& bgr, const pipeline::LocateResult& res,
             const Eigen::Vector2d& bregma, const Eigen::Vector2d& lambda, const std::string& stem,
             size_t max_overlays, LandmarkCase c, Collected* out) {
  c.found = res.success;
  c.reason = res.reason;
  c.bregma_confidence = res.bregma.confidence;
  c.lambda_confidence = res.lambda.confidence;
  c.bregma_bend_mm = res.bregma.bend_mm;
  c.lambda_bend_mm = res.lambda.bend_mm;
  c.bregma_parietal_fill = res.bregma.parietal_fill;
  c.lambda_parietal_fill = res.lambda.parietal_fill;
  c.bregma_slope = res.bregma.slope;
  c.lambda_slope = res.lambda.slope;
  c.upside_down = res.upside_down;
  c.truth_upside_down = bregma.y() > lambda.y();
  if (c.found) {
    c.bregma_error_px = (res.bregma.px - bregma).norm();
    c.lambda_error_px = (res.lambda.px - lambda).norm();
    c.bregma_error_mm = c.bregma_error_px * c.pixel_um / 1000;
    c.lambda_error_mm = c.lambda_error_px * c.pixel_um / 1000;
    ++out->result.found;
  }
  cv::Mat ov = pipeline::LocateOverlay(bgr, res);
  for (const Eigen::Vector2d& p : {bregma, lambda}) {
    cv::drawMarker(ov, cv::Point2d(p.x(), p.y()), cv::Scalar(255, 255, 255), cv::MARKER_CROSS,
                   std::max(8, bgr.cols / 60), 1, cv::LINE_AA);
  }
  io::WritePng(o.out_dir / "overlays" / (stem + ".png"), ov);
  if (out->overlays.size() < max_overlays) out->overlays.push_back(ov);
  if (o.figure_mm > 0 && static_cast<int>(out->tiles.size()) < o.figure_tiles)
    out->tiles.push_back(Tile(ov, (bregma + lambda) / 2, c.pixel_um, o.figure_mm));
  out->result.cases.push_back(c);
  ++out->result.images;
}

}  // namespace

void LandmarksOptions::Check() const {
  if (static_cast<int>(!truth.empty()) + static_cast<int>(!data_dir.empty()) +
          static_cast<int>(sequence) !=
      1)
    throw InputError(
        "experiment landmarks: give one of --truth (photographs), --data (a dataset) and --scene "
        "(a sequence)");
  if (frames < -1 || frames == 0) throw InputError("--frames must be >= 1");
  sgbm.Check();
  if (exact_labels && data_dir.empty())
    throw InputError("--exact-labels needs --data (photographs have no exact labels)");
  if (split != "train" && split != "test")
    throw InputError(fmt::format("--split must be train or test, got '{}'", split));
  if (limit < -1 || limit == 0) throw InputError("--limit must be >= 1");
  if (!(figure_mm >= 0 && figure_mm <= 100)) throw InputError("--figure-mm must be in [0, 100]");
  if (figure_tiles < 1 || figure_tiles > 12) throw InputError("--figure-tiles must be in [1, 12]");
  if (threads < 0) throw InputError("--threads must be >= 0");
  if (!exact_labels && !io::IsFile(model))
    throw InputError(fmt::format("--model '{}' does not exist", model.string()));
}

LandmarksResult RunLandmarksExperiment(const LandmarksOptions& o, const Log& log) {
  o.Check();
  std::vector<LandmarkedImage> images = o.truth.empty()
                                            ? ReadDatasetLandmarks(o.data_dir, o.split, o.limit)
                                            : ReadLandmarkTruth(o.truth);
  // The photographs' too: the first `limit` rows of the truth (as `experiment colour`).
  if (o.limit >= 0 && static_cast<int>(images.size()) > o.limit) images.resize(o.limit);
  std::optional<pipeline::Segmenter> model;
  if (!o.exact_labels) model.emplace(pipeline::Segmenter::Load(o.model, o.threads));
  pipeline::LocateOptions lo;
  lo.working_pixel_um = o.working_pixel_um;
  io::CreateOutputFolder(o.out_dir / "overlays");
  Collected all;
  all.result.source = o.truth.empty() ? o.data_dir.string() : o.truth.string();
  for (const LandmarkedImage& im : images) {
    if (!im.visible) {
      ++all.result.skipped;
      continue;
    }
    const cv::Mat bgr = io::ReadImage(im.image, 1 /*IMREAD_COLOR*/);
    LandmarkCase c;
    c.image = im.name;
    c.pixel_um = im.pixel_um;
    const auto t0 = std::chrono::steady_clock::now();
    pipeline::LocateResult res;
    if (o.exact_labels) {
      const cv::Mat labels = io::ReadImage(im.labels, 0 /*IMREAD_GRAYSCALE*/);
      res = pipeline::LocateFromLabels(labels, im.pixel_um, lo);
      res.labels = labels;
    } else {
      res = pipeline::Locate(bgr, im.pixel_um, *model, lo);
    }
    c.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    AddCase(o, bgr, res, im.bregma_px, im.lambda_px, fs::path(im.name).stem().string(), 24, c,
            &all);
  }
  Summarise(o, all.overlays, all.tiles, &all.result, log);
  return all.result;
}

LandmarksResult RunLandmarksOnSequence(const sim::Scene& scene, const LandmarksOptions& o,
                                       const Log& log) {
  o.Check();
  if (!o.sequence)
    throw InputError("experiment landmarks: RunLandmarksOnSequence needs a sequence");
  const pipeline::Segmenter model = pipeline::Segmenter::Load(o.model, o.threads);
  pipeline::LocateOptions lo;
  lo.working_pixel_um = o.working_pixel_um;
  io::CreateOutputFolder(o.out_dir / "overlays");
  log("landmarks: calibrating the pinhole model on the twin's targets (boards and stage)");
  const Calibrations cal = Calibrate(scene, o.sgbm, o.out_dir, Pinhole::kBoardsAndStage, log);
  const int skull = SkullIndex(scene);
  const sim::SceneObject& specimen = scene.objects[static_cast<size_t>(skull)];
  if (!specimen.landmarks.count("bregma") || !specimen.landmarks.count("lambda"))
    throw InputError("experiment landmarks: the scene's skull has no bregma and lambda landmarks");
  const int frames = o.frames > 0 ? std::min(o.frames, scene.frames) : scene.frames;
  Collected all;
  all.result.source = "sequence";
  const sim::StereoRig rig(scene.rig);
  const sim::Intrinsics& in = rig.intrinsics(sim::Side::kLeft);
  for (int f = 0; f < frames; ++f) {
    sim::Frame gt;
    const Pair pair = RenderPair(scene, f, &gt);
    const Eigen::Isometry3d left_from_skull = gt.cam_left_from_object[static_cast<size_t>(skull)];
    const Eigen::Vector3d b3 = left_from_skull * specimen.landmarks.at("bregma"),
                          l3 = left_from_skull * specimen.landmarks.at("lambda");
    Eigen::Vector2d b2, l2;
    if (!sim::ProjectToPixel(in, b3, &b2) || !sim::ProjectToPixel(in, l3, &l2)) {
      ++all.result.skipped;
      continue;
    }
    LandmarkCase c;
    c.image = fmt::format("frame_{:04d}", f);
    c.pixel_um = b3.z() / in.fx_px * 1000;
    const auto t0 = std::chrono::steady_clock::now();
    const pipeline::LocateResult res = pipeline::Locate(pair.left, c.pixel_um, model, lo);
    c.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (res.success) {
      const std::vector<Eigen::Vector3d> p = pipeline::PointsFromStereo(
          cal.pinhole, pair.left, pair.right, o.sgbm, {res.bregma.px, res.lambda.px});
      if (p[0].allFinite()) c.bregma_3d_error_mm = (p[0] - b3).norm();
      if (p[1].allFinite()) c.lambda_3d_error_mm = (p[1] - l3).norm();
    }
    AddCase(o, pair.left, res, b2, l2, c.image, 8, c, &all);
    if ((f + 1) % 10 == 0 || f + 1 == frames)
      log(fmt::format("landmarks: {}/{} frames, {} found", f + 1, frames, all.result.found));
  }
  Summarise(o, all.overlays, all.tiles, &all.result, log);
  return all.result;
}

nlohmann::json ToJson(const LandmarksResult& r) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json j;
  j["source"] = r.source;
  j["landmarks"] = {{"images", r.images},
                    {"skipped", r.skipped},
                    {"found", r.found},
                    {"found_fraction", r.found_fraction},
                    {"bregma_mean_mm", num(r.bregma_mean_mm)},
                    {"bregma_median_mm", num(r.bregma_median_mm)},
                    {"bregma_max_mm", num(r.bregma_max_mm)},
                    {"lambda_mean_mm", num(r.lambda_mean_mm)},
                    {"lambda_median_mm", num(r.lambda_median_mm)},
                    {"lambda_max_mm", num(r.lambda_max_mm)},
                    {"median_2d_mm", num(r.median_2d_mm)},
                    {"ms_median", num(r.ms_median)},
                    {"with_depth", r.with_depth},
                    {"bregma_3d_mean_mm", num(r.bregma_3d_mean_mm)},
                    {"bregma_3d_median_mm", num(r.bregma_3d_median_mm)},
                    {"bregma_3d_max_mm", num(r.bregma_3d_max_mm)},
                    {"lambda_3d_mean_mm", num(r.lambda_3d_mean_mm)},
                    {"lambda_3d_median_mm", num(r.lambda_3d_median_mm)}};
  nlohmann::json cases = nlohmann::json::array();
  for (const LandmarkCase& c : r.cases) {
    nlohmann::json e = {{"image", c.image},
                        {"pixel_um", c.pixel_um},
                        {"found", c.found},
                        {"bregma_confidence", c.bregma_confidence},
                        {"lambda_confidence", c.lambda_confidence},
                        {"bregma_bend_mm", num(c.bregma_bend_mm)},
                        {"lambda_bend_mm", num(c.lambda_bend_mm)},
                        {"bregma_parietal_fill", num(c.bregma_parietal_fill)},
                        {"lambda_parietal_fill", num(c.lambda_parietal_fill)},
                        {"bregma_slope", num(c.bregma_slope)},
                        {"lambda_slope", num(c.lambda_slope)},
                        {"upside_down", c.upside_down},
                        {"truth_upside_down", c.truth_upside_down},
                        {"ms", c.ms}};
    if (c.found) {
      e["bregma_error_mm"] = c.bregma_error_mm;
      e["lambda_error_mm"] = c.lambda_error_mm;
      e["bregma_error_px"] = c.bregma_error_px;
      e["lambda_error_px"] = c.lambda_error_px;
      if (std::isfinite(c.bregma_3d_error_mm)) e["bregma_3d_error_mm"] = c.bregma_3d_error_mm;
      if (std::isfinite(c.lambda_3d_error_mm)) e["lambda_3d_error_mm"] = c.lambda_3d_error_mm;
    } else {
      e["reason"] = c.reason;
    }
    cases.push_back(e);
  }
  j["cases"] = cases;
  return j;
}

}  // namespace twin::validation
