// How far the procedural skull is from real anatomy: the dorsal vault of real skulls (folders
// written by `mscs-twin skull --ct`) against the procedural template, and the procedural model's
// shape parameters fitted to each. Frame: skull (bregma origin, +x right, +y rostral, +z dorsal),
// millimetres.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "sim/skull.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct FidelityOptions {
  std::vector<std::filesystem::path> skulls;  // folders written by `mscs-twin skull`, >= 1
  std::filesystem::path out_dir;              // CSV, profiles (created)
  int template_seed = 0;                      // the procedural skull compared
  // The vault window compared: within this far lateral, rostral and caudal of bregma.
  double lateral_mm = 4, rostral_mm = 6, caudal_mm = 5;
  double spacing_mm = 0.1;  // of the comparison grid
  // Throws InputError naming the field.
  void Check() const;
};

// The vault's outline along the axes through bregma, from where the surface says it ends.
struct Outline {
  double width_at_bregma_mm = 0, width_at_lambda_mm = 0, length_mm = 0;
  double rostral_mm = 0, caudal_mm = 0;  // the length's parts, from bregma
};

// The procedural model's shape parameters fitted to one vault by linear least squares over the
// window (heights are linear in them), and how close the fitted model comes.
struct ShapeFit {
  double rostral_drop_mm = 0, caudal_drop_mm = 0, lateral_drop_mm = 0, lateral_quartic = 0,
         bulge_mm = 0;
  double bregma_lambda_mm = 0;
  double rms_mm = 0;  // fitted model against the vault
};

struct FidelitySkull {
  std::string name;
  Outline outline;
  ShapeFit fit;
  double rms_vs_procedural_mm = 0;  // dorsal height difference over the window
  double coverage = 0;              // share of the window on both vaults
};

struct FidelityResult {
  std::vector<FidelitySkull> skulls;
  Outline procedural_outline, mean_outline, std_outline;
  double rms_mean_vs_procedural_mm = 0;  // against the mean of the skulls' heights
  double mean_coverage = 0;              // share of the window on every vault and the model
  ShapeFit mean_fit, std_fit;            // over the skulls
  sim::SkullParams procedural;           // the model compared
};

FidelityResult RunFidelity(const FidelityOptions& o, const Log& log);
nlohmann::json ToJson(const FidelityResult& r);

// The outline of any skull surface: the vault's extent along x through bregma (y = 0) and through
// lambda (y = `lambda_y_mm`), and along y through bregma.
Outline MeasureOutline(const sim::SkullSurface& s, double lambda_y_mm, double step_mm = 0.02);

}  // namespace twin::validation
