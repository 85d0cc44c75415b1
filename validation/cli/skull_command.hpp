// mscs-twin skull: a procedural skull and its pre-operative model, written to files.
#pragma once

#include <filesystem>

#include "validation/ground_truth/ground_truth.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct SkullArgs {
  int seed = 0;  // 0: the template
  std::filesystem::path out_dir;
  int grid = 160;
  int texture_rows = 1024;
  double cloud_spacing_mm = 0.05;
  CraniotomyPlan plan;
};

// Writes skull.ply, skull.gltf (+ skull.bin), skull_color.png, skull_labels.png,
// thickness_mm.tiff, landmarks.json, cloud_a.ply and plan.json into out_dir; every file is
// complete or absent (written in a temporary folder, then renamed).
void RunSkull(const SkullArgs& a, const Log& log);

}  // namespace twin::validation
