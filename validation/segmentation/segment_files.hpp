// The segmenter's commands' work on files: `train-seg` and its record, `segment`, `locate` and
// `tune-seg`. The command line (validation/cli/segment_commands.cpp) parses into these and calls
// them. Pixels are the input image's; 3-D points are mm in the left camera frame of a pinhole
// calibration.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/landmarks/locate.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "validation/log.hpp"

namespace twin::validation {

// The result as `locate --json` writes it (but for the image's name and the stereo points).
nlohmann::json LocateResultJson(const pipeline::LocateResult& r);

// The training record beside the model: <model>.csv (one row per epoch) and <model>_training.png.
void WriteTrainingRecord(const std::filesystem::path& model,
                         const std::vector<pipeline::SegmenterEpoch>& h);

// `train-seg`: trains on the options' dataset and writes the model, its checkpoint and, after
// every epoch, the training record.
void RunTrainSeg(const pipeline::SegmenterTrainOptions& t, const Log& log);

// `segment`: the class-id label image (8-bit PNG) of an 8-bit colour image.
struct SegmentFiles {
  std::filesystem::path image, model, out;
  int threads = 0;
};
void RunSegment(const SegmentFiles& s, const Log& log);

// `locate`: bregma and lambda from the segmenter's labels; a point not found is never guessed.
struct LocateFiles {
  std::filesystem::path image, model, json, overlay, left, right, calib;
  std::optional<double> pixel_um;  // µm a pixel at the skull; none: searched for
  int threads = 0;
  pipeline::SgbmOptions sgbm;  // with left, right and calib: the stereo depth's matching
};
// Writes `json` (and `overlay`); returns false, having logged one line why, when a point is not
// found. Throws InputError for bad inputs before anything is written.
bool RunLocate(LocateFiles& l, const Log& log);

// `tune-seg`: fits the logit bias on a split's images and writes it into the model's sidecar
// (atomically); the weights are untouched.
struct TuneFiles {
  std::filesystem::path model, data;
  std::string split = "train";
  int images = 40, threads = 0;
  bool mirror_average = false;
};
void RunTune(const TuneFiles& a, const Log& log);

}  // namespace twin::validation
