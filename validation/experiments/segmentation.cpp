#include "validation/experiments/segmentation.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <set>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

void SegmentationExperimentOptions::Check() const {
  if (split != "train" && split != "test")
    throw InputError(fmt::format("--split must be train or test, got '{}'", split));
  if (threads < 0) throw InputError("--threads must be >= 0");
  if (!fs::is_directory(data_dir / ("images_prepped_" + split)))
    throw InputError(
        fmt::format("{}: no images_prepped_{} (a folder written by `mscs-twin "
                    "dataset`?)",
                    data_dir.string(), split));
}

SegmentationExperimentResult RunSegmentationExperiment(const SegmentationExperimentOptions& o,
                                                       const Log& log) {
  o.Check();
  const pipeline::Segmenter model = pipeline::Segmenter::Load(o.model, o.threads);
  const int classes = model.config().classes;
  // Specimens by stem, from dataset.json when there is one.
  std::map<std::string, std::string> specimen;
  if (fs::is_regular_file(o.data_dir / "dataset.json")) {
    const nlohmann::json j = io::ReadJson(o.data_dir / "dataset.json");
    for (const nlohmann::json& s : j.at("samples"))
      specimen[s.at("stem").get<std::string>()] = s.at("specimen").get<std::string>();
  }
  const std::vector<fs::path> files = pipeline::SplitImages(o.data_dir, o.split, o.limit);
  if (files.empty())
    throw InputError(o.data_dir.string() + ": no images in the " + o.split + " split");
  pipeline::SegmentationScores scores(classes);
  std::vector<double> ms;
  std::set<std::string> specimens;
  SegmentationExperimentResult r;
  for (const fs::path& f : files) {
    const cv::Mat image = io::ReadImage(f, cv::IMREAD_COLOR);
    const fs::path lf =
        o.data_dir / ("annotations_prepped_" + o.split) / (f.stem().string() + ".png");
    if (!fs::exists(lf))
      throw InputError(fmt::format("{}: missing (the labels of {})", lf.string(), f.string()));
    const cv::Mat truth = io::ReadImage(lf);
    if (truth.type() != CV_8UC1)
      throw InputError(lf.string() + ": missing or not an 8-bit class-id image");
    const auto t0 = std::chrono::steady_clock::now();
    const cv::Mat predicted = model.Segment(image);
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    scores.Add(truth, predicted);
    const auto it = specimen.find(f.stem().string());
    if (it != specimen.end()) specimens.insert(it->second);
    ++r.images;
    if (r.images % 20 == 0) log(fmt::format("segmentation: {}/{} images", r.images, files.size()));
  }
  for (int c = 0; c < classes; ++c) {
    r.iou.push_back(scores.Iou(c));
    r.classes.push_back(c < static_cast<int>(io::LabelTable().size()) ? io::LabelTable()[c].name
                                                                      : fmt::format("class_{}", c));
  }
  r.miou = scores.MeanIou();
  r.confusion = scores.confusion;
  r.specimens.assign(specimens.begin(), specimens.end());
  r.ms_per_image = report::Median(ms);
  std::string line = fmt::format("segmentation: {} images, mIoU {:.3f};", r.images, r.miou);
  for (int c = 0; c < classes; ++c) line += fmt::format(" {} {:.3f}", r.classes[c], r.iou[c]);
  log(line);
  return r;
}

nlohmann::json ToJson(const SegmentationExperimentResult& r) {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  nlohmann::json iou;
  for (size_t c = 0; c < r.iou.size(); ++c) iou[r.classes[c]] = num(r.iou[c]);
  return {{"segmentation", {{"miou", num(r.miou)}, {"iou", iou}}},
          {"images", r.images},
          {"specimens", r.specimens},
          {"confusion_row_truth", r.confusion},
          {"ms_per_image_median", r.ms_per_image}};
}

}  // namespace twin::validation
