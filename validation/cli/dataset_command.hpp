// `mscs-twin dataset`: synthetic segmentation data with exact labels, in the layout of the keras
// image-segmentation library (the paper's VGG U-Net).
#pragma once

#include <filesystem>
#include <optional>
#include <string>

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

// `dataset --slurm`: makes the folder and the strains' specimens here, then submits a job array
// (each task a shard, writing into the same folder) and an unsharded --resume job after it that
// finishes anything left and writes dataset.json.
void SubmitDatasetSlurm(const DatasetArgs& args, const slurm::SlurmOptions& slurm, const Log& log);

}  // namespace twin::validation
