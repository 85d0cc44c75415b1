// The segmenter against exact labels: per-class IoU of a model on a dataset folder's test split
// (images of specimens never trained on), and its speed per frame.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "validation/log.hpp"

namespace twin::validation {

struct SegmentationExperimentOptions {
  std::filesystem::path model, data_dir;
  std::string split = "test";
  int limit = -1;   // images scored (-1: all)
  int threads = 0;  // 0: all cores
  void Check() const;
};

struct SegmentationExperimentResult {
  int images = 0;
  std::vector<std::string> classes;
  std::vector<double> iou;  // per class; NaN where the class is in neither labels nor prediction
  double miou = 0;
  std::vector<int64_t> confusion;      // classes x classes, row = truth
  std::vector<std::string> specimens;  // of the scored images, from dataset.json when present
  double ms_per_image = 0;             // median
};

SegmentationExperimentResult RunSegmentationExperiment(const SegmentationExperimentOptions& o,
                                                       const Log& log);

// segmentation.miou, segmentation.iou.<class>, images, confusion, specimens, ms.
nlohmann::json ToJson(const SegmentationExperimentResult& r);

}  // namespace twin::validation
