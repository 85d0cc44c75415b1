// mscs-twin skull: a skull specimen and its pre-operative model, written to files: a procedural
// individual (--seed), a micro-CT volume with landmarks (--ct), or any skull mesh (--mesh).
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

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
  // --ct: a NIfTI or NRRD volume, its landmark file and the ids of bregma and lambda in it.
  std::filesystem::path ct, landmarks;
  std::string bregma_id, lambda_id;
  double threshold = std::numeric_limits<double>::quiet_NaN();  // NaN: Otsu
  int triangles = 400000;
  // --mesh: any mesh, bregma and lambda (and the dorsal direction) in its frame and units.
  std::filesystem::path mesh;
  std::optional<Eigen::Vector3d> bregma, lambda, dorsal;
  std::string units = "mm";
};

// The words of --bregma and --lambda (a landmark id with --ct, X Y Z with --mesh), --dorsal
// (X Y Z, --mesh) and --craniotomy-center-mm (x y), as the command line gives them.
struct SkullWords {
  std::vector<std::string> bregma, lambda, dorsal;
  std::vector<double> centre;
};
// Parses them into `a` by its mode (a->ct or a->mesh set). Throws InputError naming the flag.
void ApplySkullWords(const SkullWords& w, SkullArgs* a);

// Writes skull.ply, skull.gltf (+ skull.bin), skull_color.png, skull_labels.png,
// thickness_mm.tiff, landmarks.json, cloud_a.ply, plan.json and specimen.json (source, mesh
// topology, landmark offsets) into out_dir; every file is complete or absent (written in a
// temporary folder, then renamed).
void RunSkull(const SkullArgs& a, const Log& log);

}  // namespace twin::validation
