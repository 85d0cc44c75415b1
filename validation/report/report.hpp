// `mscs-twin report DIR --out REPORT_DIR` for an experiment output folder (written by
// `experiment ...`): a Markdown report with gnuplot figures.
#pragma once

#include <filesystem>
#include <functional>
#include <string>

#include "validation/log.hpp"

namespace twin::validation::report {

// Writes REPORT_DIR/report.md and its figures (PNG with .dat and .gp beside each) of an
// experiment folder: its figures and plots, and those of each subfolder holding one. Throws
// InputError when DIR holds none. (A sweep folder's report: sweep/sweep_report.hpp.)
//
// An experiment folder that `mscs-twin view` can show also gets the viewer's snapshot, through
// the hook below; a snapshot that fails (no Xvfb, a VTK error) is one line in report.md instead.
void WriteExperimentReport(const std::filesystem::path& dir, const std::filesystem::path& out_dir,
                           const Log& log);

// A value with `decimals` decimals, "–" when not finite.
std::string Fmt(double v, int decimals);
// Copies a figure (PNG, and its .dat and .gp when there) into `dir` under its own names, which
// its script reads; returns the PNG's file name.
std::string CopyFigure(const std::filesystem::path& png, const std::filesystem::path& dir);

// Renders the viewer's snapshot of experiment folder `dir` to `png` and returns its caption (the
// layers shown and the camera); throws when it cannot. Set by the program, which links the viewer
// (this library cannot: the viewer links it); unset, reports have no snapshots.
using Snapshot = std::function<std::string(const std::filesystem::path& dir,
                                           const std::filesystem::path& png, const Log& log)>;
void SetSnapshot(Snapshot snapshot);

}  // namespace twin::validation::report
