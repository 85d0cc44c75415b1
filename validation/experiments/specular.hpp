// The depth map of a wet surface: the depth-map experiment over a grid of the specimen's specular
// weight and shininess (dry to wet bone, the scene's lights as they are), calibrated once.
#pragma once

#include <nlohmann/json.hpp>
#include <vector>

#include "sim/scene.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct SpecularOptions : ExperimentOptions {
  // Blinn-Phong weight and exponent of the scene's object `object` (the specimen; its material's
  // other fields are kept). Every pair is a cell.
  std::vector<double> specular{0.0, 0.1, 0.2, 0.35, 0.5, 0.8};
  std::vector<double> shininess{20, 60, 150};
  int object = 0;

  // Throws InputError naming the field.
  void Check() const;
};

struct SpecularCell {
  double specular = 0, shininess = 0;
  double rmse_mm = 0, p95_abs_mm = 0, valid_fraction = 0, disparity_rmse_px = 0;
};
struct SpecularResult {
  std::vector<SpecularCell> cells;  // shininess-major, in the options' order
  SpecularCell wettest;             // the largest specular weight at the largest RMSE
  nlohmann::json calibration;
};
// Writes specular.csv, specular_rmse.png, specular_valid.png and each cell's depth-map folder
// (cells/s<specular>_n<shininess>/) into options.out_dir.
SpecularResult RunSpecularSweep(const sim::Scene& base, const SpecularOptions& o, const Log& log);
nlohmann::json ToJson(const SpecularResult& r);

}  // namespace twin::validation
