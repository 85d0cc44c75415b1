// `mscs-twin report SWEEP_DIR --out REPORT_DIR` for a sweep folder (written by `sweep` or `sweep
// merge`): the requirements table with pass/fail per cell, the best cell by the sweep's criterion
// and heatmaps of the figures over every pair of grid axes.
#pragma once

#include <filesystem>

#include "validation/log.hpp"

namespace twin::validation::sweep {

// Writes REPORT_DIR/report.md and its figures (PNG with .dat and .gp beside each): the cells
// that meet every requirement outlined in the heatmaps, the best cell's own experiment figures.
// Throws InputError when DIR is not a sweep folder (no sweep.json).
void WriteSweepReport(const std::filesystem::path& dir, const std::filesystem::path& out_dir,
                      const Log& log);

}  // namespace twin::validation::sweep
