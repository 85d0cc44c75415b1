// Report figures drawn by gnuplot. Each figure is three files side by side: the PNG, its data
// (.dat) and the script that drew it (.gp), so that a user can restyle a figure with
// `cd DIR && gnuplot NAME.gp` without rerunning the experiment.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace twin::validation::report {

struct Series {
  enum class Style { kPoints, kLines, kLinesPoints };
  std::string label;         // legend entry; empty: drawn but not in the legend
  std::vector<double> x, y;  // equal sizes; a non-finite x or y breaks the line there
  Style style = Style::kPoints;
};

struct LinePlot {
  std::string title, x_label, y_label;  // labels carry units, e.g. "stage height (mm)"
  std::vector<Series> series;
};

// Writes `png` and beside it the .dat (one gnuplot index block per series, in order; a blank
// line at each break) and the .gp that reads the .dat by its relative file name. Every file is
// replaced atomically. Throws InputError when gnuplot is not on PATH or a file cannot be written,
// std::invalid_argument when a series has x and y of different sizes, and std::runtime_error
// naming the script when gnuplot fails.
void WriteLinePlot(const std::filesystem::path& png, const LinePlot& plot);

struct BoxGroup {
  std::string category;        // tick label on the x axis
  std::vector<double> values;  // non-finite values are left out; empty: shown as "no data"
};

// Tukey box plots, one per group at x = 1, 2, ... under its category name: boxes from the first
// to the third quartile (linear interpolation between order statistics), a median bar, whiskers
// to the furthest values within 1.5 IQR of the box, the values beyond as points.
struct BoxPlot {
  std::string title, x_label, y_label;
  std::vector<BoxGroup> groups;
};

// Files and errors as WriteLinePlot. The .dat holds the box statistics (index 0), the outliers
// (index 1) and every value (index 2), each at its group's position.
void WriteBoxPlot(const std::filesystem::path& png, const BoxPlot& plot);

// A value over two categorical axes (e.g. baseline x half-angle): one coloured cell per (x, y)
// with its value printed in it, and the cells marked `mark` outlined (the region that meets every
// requirement, say). Non-finite values are drawn grey with "n/a".
struct Heatmap {
  std::string title, x_label, y_label, value_label;
  std::vector<std::string> x_ticks, y_ticks;  // category names, left to right, bottom to top
  std::vector<std::vector<double>> values;    // [y][x]
  std::vector<std::vector<bool>> mark;        // [y][x]; empty: none
  std::string mark_label;                     // legend entry of the outline
  int decimals = 3;                           // of the printed values
};

// Files and errors as WriteLinePlot; throws std::invalid_argument for a ragged grid.
void WriteHeatmap(const std::filesystem::path& png, const Heatmap& map);

// The single-quoted gnuplot string literal of `text`: no escapes or backquote commands are
// interpreted, and control characters become spaces so the script stays one statement a line.
std::string GnuplotQuote(const std::string& text);

}  // namespace twin::validation::report
