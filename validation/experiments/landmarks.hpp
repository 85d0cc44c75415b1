// `mscs-twin experiment landmarks`: bregma and lambda located (pipeline::Locate) against the
// truth, on the twin's dataset images (the exact projections in their meta) or on photographs
// with a truth CSV (hand-marked points and the scale at the skull). Errors in px of the image
// and in mm at the skull; per-image CSV, JSON, a Markdown report and a figure of overlays.
#pragma once

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/stereo/disparity.hpp"
#include "sim/scene.hpp"
#include "validation/assets.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct LandmarksOptions {
  std::filesystem::path truth;     // photographs: truth CSV (ReadLandmarkTruth), or
  std::filesystem::path data_dir;  // a dataset folder, or
  bool sequence = false;           // a rendered sequence (the scene given to the Run function)
  int frames = -1;                 // of the sequence (-1: all)
  pipeline::SgbmOptions sgbm;      // the sequence's stereo depth (pinhole model)
  std::string split = "test";
  int limit = -1;
  std::filesystem::path model = DefaultAsset("assets/locate/model.pt");
  // Dataset only: locate from the rendered labels instead of the segmenter's (checks the
  // geometry of locating alone).
  bool exact_labels = false;
  double working_pixel_um = 35;  // LocateOptions
  int threads = 0;
  std::filesystem::path out_dir;  // landmarks.csv, report.md, overlays/, overlays.png
  // > 0: also figure.png, the first `figure_tiles` overlays each cropped to this many mm around
  // the truth's midpoint and drawn at 25 µm a pixel (photographs and twin images alike).
  double figure_mm = 0;
  int figure_tiles = 3;
  void Check() const;
};

struct LandmarkCase {
  std::string image;
  double pixel_um = 0;
  bool found = false;
  std::string reason;                               // when not found
  double bregma_error_px = 0, lambda_error_px = 0;  // when found
  double bregma_error_mm = 0, lambda_error_mm = 0;
  double bregma_confidence = 0, lambda_confidence = 0;
  double bregma_bend_mm = std::nan(""), lambda_bend_mm = std::nan("");  // LandmarkPoint::bend_mm
  double bregma_parietal_fill = std::nan(""), lambda_parietal_fill = std::nan("");
  double bregma_slope = std::nan(""), lambda_slope = std::nan("");
  // The way up the points were read (LocateResult::upside_down; when not found, the way up whose
  // labels are reported) and the truth's (bregma below lambda in the image).
  bool upside_down = false, truth_upside_down = false;
  double ms = 0;
  // Sequences: bregma_mm (left camera frame, stereo depth) against the exact landmark; NaN
  // where the pair gave no depth there.
  double bregma_3d_error_mm = std::nan(""), lambda_3d_error_mm = std::nan("");
};

struct LandmarksResult {
  std::string source;
  int images = 0, skipped = 0;  // skipped: a point out of view or hidden (dataset only)
  int found = 0;
  double found_fraction = 0;
  // Over the found images, mm at the skull.
  double bregma_mean_mm = 0, bregma_median_mm = 0, bregma_max_mm = 0;
  double lambda_mean_mm = 0, lambda_median_mm = 0, lambda_max_mm = 0;
  double median_2d_mm = 0;  // of both points together
  double ms_median = 0;
  // Sequences: over the found frames with depth at the point.
  int with_depth = 0;
  double bregma_3d_mean_mm = std::nan(""), bregma_3d_median_mm = std::nan(""),
         bregma_3d_max_mm = std::nan("");
  double lambda_3d_mean_mm = std::nan(""), lambda_3d_median_mm = std::nan("");
  std::vector<LandmarkCase> cases;
};

LandmarksResult RunLandmarksExperiment(const LandmarksOptions& o, const Log& log);

// On a rendered sequence (o.sequence): each frame's left image located (at the exact scale at
// bregma) against the exact projections of the specimen's landmarks, and bregma_mm from the
// pinhole model's stereo depth (calibrated on the twin's targets, the stage giving its scale)
// against the exact landmark in the left camera frame.
LandmarksResult RunLandmarksOnSequence(const sim::Scene& scene, const LandmarksOptions& o,
                                       const Log& log);

// landmarks.{found_fraction, bregma_mean_mm, ...} and the cases.
nlohmann::json ToJson(const LandmarksResult& r);

}  // namespace twin::validation
