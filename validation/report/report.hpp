// `mscs-twin report DIR --out REPORT_DIR`: a Markdown report with gnuplot figures of any
// experiment output folder (written by `experiment ...`) or sweep folder (written by `sweep` or
// `sweep merge`).
#pragma once

#include <filesystem>
#include <functional>
#include <string>

#include "validation/log.hpp"

namespace twin::validation::report {

// Writes REPORT_DIR/report.md and its figures (PNG with .dat and .gp beside each). A sweep folder
// gives the requirements table with pass/fail per cell, the best cell by the sweep's criterion and
// heatmaps of the figures over every pair of grid axes, the cells that meet every requirement
// outlined; an experiment folder (and each of its subfolders holding one) gives its figures and
// plots. Throws InputError when DIR holds neither.
//
// An experiment folder that `mscs-twin view` can show also gets the viewer's snapshot, through
// the hook below; a snapshot that fails (no Xvfb, a VTK error) is one line in report.md instead.
void WriteReport(const std::filesystem::path& dir, const std::filesystem::path& out_dir,
                 const Log& log);

// Renders the viewer's snapshot of experiment folder `dir` to `png` and returns its caption (the
// layers shown and the camera); throws when it cannot. Set by the program, which links the viewer
// (this library cannot: the viewer links it); unset, reports have no snapshots.
using Snapshot = std::function<std::string(const std::filesystem::path& dir,
                                           const std::filesystem::path& png, const Log& log)>;
void SetSnapshot(Snapshot snapshot);

}  // namespace twin::validation::report
