// Internal to the sweep: what sweep_config.cpp (reading sweep files, a cell's scene) shares with
// sweep.cpp (running cells, merging records).
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "sim/scene.hpp"
#include "validation/sweep/sweep.hpp"

namespace twin::validation::sweep {

// The experiments a cell can run, in the order it runs them.
extern const std::vector<std::string> kExperiments;

// A scene file's text, or the built-in default scene's (sequence's) when `file` is empty.
std::string SceneText(const std::filesystem::path& file, bool sequence);
// A finite number, all of `s`.
bool IsNumber(const std::string& s, double* v);
// A cell parameter as JSON: a number, a boolean or the text.
nlohmann::json ParamValue(const std::string& v);
// The cell's scene (the registration sequence when `sequence`) with its overrides.
sim::Scene LoadCellScene(const SweepConfig& c, const Cell& cell, bool sequence);
// "cell 3 (rig.baseline_mm=110, ...)", for messages.
std::string CellLabel(const Cell& cell);

}  // namespace twin::validation::sweep
