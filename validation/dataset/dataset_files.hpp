// `mscs-twin dataset`'s work: synthetic segmentation data with exact labels, in the layout of the
// keras image-segmentation library (the paper's VGG U-Net). Reads a dataset config (YAML) and the
// micro-CT strains it names; writes each view's image (8-bit colour, PNG or JPEG), class ids
// (8-bit PNG), depth (float32 TIFF: z in that view's camera frame, mm) and meta (JSON: the
// cameras, cam_from_skull in mm, bregma's and lambda's pixels). The command line
// (validation/cli/dataset_command.cpp) parses into DatasetArgs and calls these; the Python package
// makes samples in memory (MakeDatasetSample).
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "sim/dataset.hpp"
#include "validation/log.hpp"
#include "validation/sweep/slurm.hpp"

namespace twin::validation {

struct DatasetArgs {
  std::filesystem::path config, out_dir;
  int count = 0;               // samples over all shards
  std::string shard = "0/1";   // i/n: this run makes the samples whose index is i modulo n
  bool resume = false;         // keep the samples an interrupted run finished
  std::optional<int> threads;  // render threads (0: all cores); images do not depend on it
  bool progress_bar = false;   // a terminal: one line redrawn; else a line every few percent
};

// Writes out_dir/{images,annotations}_prepped_{train,test}/<stem>.png (RGB, or .jpg with
// image_format jpeg; class ids), <stem>_depth.tiff beside each image (float32, z in the camera
// frame, mm, NaN: no surface), meta/<stem>.json per sample (written last: a sample is done when
// it exists), specimens/<strain>/ (the strains' skull folders, made once), and dataset.json over
// every sample in out_dir (so shards copied into one folder merge by running again with --resume).
// Every file is written atomically; the same config, seed and index give the same bytes.
// Returns the number of samples made by this run.
int RunDataset(const DatasetArgs& args, const Log& log);

// One sample as `dataset` writes it, in memory (the Python package's GeneratedDataset).
struct DatasetView {
  std::string name, image_file;  // <stem>[_l|_r], and with its extension (.png or .jpg)
  cv::Mat bgr;       // the image after the blur and the JPEG round trip: the file's pixels
  std::string jpeg;  // the .jpg file's bytes (image_format jpeg), else empty
  cv::Mat labels;    // CV_8U class ids
  cv::Mat depth_mm;  // CV_32F z in this view's camera frame, NaN: no surface
};
struct DatasetSampleData {
  std::string stem, split;  // split: train or test
  std::vector<DatasetView> views;
  nlohmann::json meta;  // meta/<stem>.json
};
// Sample `index` of the config's dataset; a micro-CT strain's specimen is made in
// specimens/<strain>/ when it is not there yet. Same config and index: the same bytes.
DatasetSampleData MakeDatasetSample(const sim::DatasetConfig& c, int index,
                                    const std::filesystem::path& specimens,
                                    std::optional<int> threads, const Log& log);

// Every micro-CT strain's specimen the config may draw, made in specimens/<strain>/ where it is
// not there yet (before processes that share the folder start).
void MakeStrainSpecimens(const sim::DatasetConfig& c, const std::filesystem::path& specimens,
                         const Log& log);

// `dataset --slurm`: makes the folder and the strains' specimens here, then submits a job array
// (each task a shard, writing into the same folder) and an unsharded --resume job after it that
// finishes anything left and writes dataset.json.
void SubmitDatasetSlurm(const DatasetArgs& args, const slurm::SlurmOptions& slurm, const Log& log);

}  // namespace twin::validation
