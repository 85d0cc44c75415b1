// `mscs-twin report DIR --out REPORT_DIR`: a Markdown report with gnuplot figures of any
// experiment output folder (written by `experiment ...`) or sweep folder (written by `sweep` or
// `sweep merge`).
#pragma once

#include <filesystem>

#include "validation/log.hpp"

namespace twin::validation::report {

// Writes REPORT_DIR/report.md and its figures (PNG with .dat and .gp beside each). A sweep folder
// gives the requirements table with pass/fail per cell, the best cell by the sweep's criterion and
// heatmaps of the figures over every pair of grid axes, the cells that meet every requirement
// outlined; an experiment folder (and each of its subfolders holding one) gives its figures and
// plots. Throws InputError when DIR holds neither.
void WriteReport(const std::filesystem::path& dir, const std::filesystem::path& out_dir,
                 const Log& log);

}  // namespace twin::validation::report
