#include "validation/report/plot.hpp"

#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <string_view>
#include <system_error>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

extern char** environ;

namespace twin::validation::report {
namespace fs = std::filesystem;
namespace {

constexpr int kWidthPx = 960, kHeightPx = 640;

// A figure's three files; the script refers to the other two by these file names only.
struct Files {
  fs::path dir, png, dat, gp;
  std::string png_name, dat_name, gp_name;
};

Files FilesFor(const fs::path& png) {
  Files f;
  f.png = fs::absolute(png);
  f.dir = f.png.parent_path();
  f.dat = fs::path(f.png).replace_extension(".dat");
  f.gp = fs::path(f.png).replace_extension(".gp");
  f.png_name = f.png.filename().string();
  f.dat_name = f.dat.filename().string();
  f.gp_name = f.gp.filename().string();
  return f;
}

std::string Num(double v) { return fmt::format("{:.9g}", v); }

void RequireAxisLabels(const Files& f, const std::string& x_label, const std::string& y_label) {
  if (x_label.empty() || y_label.empty()) {
    throw std::invalid_argument(
        fmt::format("plot '{}': both axis labels are required (with units)", f.png.string()));
  }
}

// Searched on every call, not cached, so a changed PATH takes effect.
fs::path FindGnuplot() {
  const char* env = std::getenv("PATH");
  const std::string_view path = env ? env : "";
  size_t begin = 0;
  while (begin <= path.size()) {
    const size_t end = std::min(path.find(':', begin), path.size());
    const std::string_view dir = path.substr(begin, end - begin);
    begin = end + 1;
    if (dir.empty()) continue;  // "the current folder" would depend on where the run started
    const fs::path candidate = fs::path(dir) / "gnuplot";
    std::error_code ec;
    if (fs::is_regular_file(candidate, ec) && ::access(candidate.c_str(), X_OK) == 0) {
      return candidate;
    }
  }
  throw InputError(
      "gnuplot not found on PATH: install Debian's gnuplot-nox (ci/install-deps does)");
}

// The last few lines gnuplot wrote to stderr, joined into one line for the error message.
std::string Tail(const std::string& err) {
  std::vector<std::string> lines;
  size_t begin = 0;
  while (begin < err.size()) {
    size_t end = err.find('\n', begin);
    if (end == std::string::npos) end = err.size();
    std::string line = err.substr(begin, end - begin);
    begin = end + 1;
    line.erase(0, line.find_first_not_of(" \t\r"));
    line.erase(line.find_last_not_of(" \t\r") + 1);
    if (!line.empty()) lines.push_back(line);
  }
  const size_t first = lines.size() > 3 ? lines.size() - 3 : 0;
  std::string out;
  for (size_t i = first; i < lines.size(); ++i) out += (out.empty() ? "" : " | ") + lines[i];
  return out.empty() ? "no message" : out;
}

std::string TempPngName(const Files& f) {
  static std::atomic<unsigned> counter{0};
  return fmt::format("{}.tmp.{}.{}", f.png_name, static_cast<long>(::getpid()), counter++);
}

// Runs `gnuplot -d -e "cd DIR; out = TMP" SCRIPT` so the script's relative names resolve in its
// folder and the PNG appears under a temporary name, then renames it over f.png. -d ignores the
// user's ~/.gnuplot so the report looks the same for everyone.
void RunGnuplot(const fs::path& gnuplot, const Files& f) {
  const std::string tmp_name = TempPngName(f);
  const fs::path tmp = f.dir / tmp_name;
  const std::string setup =
      fmt::format("cd {}; out = {}", GnuplotQuote(f.dir.string()), GnuplotQuote(tmp_name));
  std::vector<std::string> args = {gnuplot.string(), "-d", "-e", setup, f.gp.string()};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);

  int pipe_fd[2];
  if (::pipe2(pipe_fd, O_CLOEXEC) != 0) {
    throw std::runtime_error(
        fmt::format("cannot run gnuplot on '{}': pipe: {}", f.gp.string(), std::strerror(errno)));
  }
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_adddup2(&actions, pipe_fd[1], 2);
  pid_t pid = 0;
  const int spawn_err = posix_spawn(&pid, gnuplot.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  ::close(pipe_fd[1]);
  if (spawn_err != 0) {
    ::close(pipe_fd[0]);
    throw std::runtime_error(fmt::format("cannot run '{}' on '{}': {}", gnuplot.string(),
                                         f.gp.string(), std::strerror(spawn_err)));
  }
  std::string err;
  char buf[4096];
  for (;;) {
    const ssize_t n = ::read(pipe_fd[0], buf, sizeof buf);
    if (n > 0) {
      err.append(buf, static_cast<size_t>(n));
    } else if (n == 0 || errno != EINTR) {
      break;
    }
  }
  ::close(pipe_fd[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }

  std::error_code ec;
  const bool ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
  if (!ok || !fs::is_regular_file(tmp, ec) || fs::file_size(tmp, ec) == 0) {
    fs::remove(tmp, ec);
    const std::string how =
        !ok ? (WIFEXITED(status) ? fmt::format("exit status {}", WEXITSTATUS(status))
                                 : fmt::format("signal {}", WTERMSIG(status)))
            : "exit status 0 but no PNG written";
    throw std::runtime_error(
        fmt::format("gnuplot failed on '{}' ({}): {}", f.gp.string(), how, Tail(err)));
  }
  fs::rename(tmp, f.png, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw InputError(fmt::format("cannot write '{}': {}", f.png.string(), ec.message()));
  }
}

// Settings every figure shares: the output name a user's rerun writes, the terminal (cairo where
// this gnuplot has it, else libgd), plain text labels and a colour-blind-safe palette.
std::string Preamble(const Files& f, const std::string& title, const std::string& x_label,
                     const std::string& y_label, const std::string& data_note) {
  std::string s = fmt::format(
      "# {gp}: drawn by mscs-twin. Restyle it here, then run `gnuplot {gp}` in this folder:\n"
      "# it reads {dat} ({note}) and writes {png}.\n"
      "if (!exists('out')) out = {png_q}\n"
      "data = {dat_q}\n"
      "if (strstrt(GPVAL_TERMINALS, 'pngcairo') > 0) {{\n"
      "  set terminal pngcairo size {w},{h} noenhanced font 'Sans,12' linewidth 1.2\n"
      "}} else {{\n"
      "  set terminal png size {w},{h} noenhanced\n"
      "}}\n"
      "set output out\n"
      "set datafile missing 'NaN'\n"
      "set title {title}\n"
      "set xlabel {x}\n"
      "set ylabel {y}\n"
      "set grid\n"
      "set key below horizontal\n"
      "set offsets graph 0.02, graph 0.02, graph 0.05, graph 0.05  # points clear of the border\n",
      fmt::arg("gp", f.gp_name), fmt::arg("dat", f.dat_name), fmt::arg("png", f.png_name),
      fmt::arg("note", data_note), fmt::arg("png_q", GnuplotQuote(f.png_name)),
      fmt::arg("dat_q", GnuplotQuote(f.dat_name)), fmt::arg("w", kWidthPx),
      fmt::arg("h", kHeightPx), fmt::arg("title", GnuplotQuote(title)),
      fmt::arg("x", GnuplotQuote(x_label)), fmt::arg("y", GnuplotQuote(y_label)));
  // Okabe and Ito's palette, distinguishable with the common colour-vision deficiencies.
  const char* colours[] = {"#0072B2", "#D55E00", "#009E73", "#CC79A7",
                           "#E69F00", "#56B4E9", "#F0E442", "#000000"};
  for (int i = 0; i < 8; ++i) {
    s += fmt::format("set linetype {} lc rgb '{}' lw 2 pt 7 ps 0.9\n", i + 1, colours[i]);
  }
  s += "set linetype cycle 8\n";
  return s;
}

// Nothing finite to draw: fixed ranges (autoscaling would fail) and a note in the middle.
std::string NoDataSettings() {
  return "set xrange [0:1]\nset yrange [0:1]\n"
         "set label 'no data' at graph 0.5, graph 0.5 center\n";
}

std::string PlotCommand(const std::vector<std::string>& clauses) {
  if (clauses.empty()) return "plot NaN notitle\n";
  std::string s = "plot ";
  for (size_t i = 0; i < clauses.size(); ++i) s += (i ? ", \\\n     " : "") + clauses[i];
  return s + "\n";
}

const char* StyleSpec(Series::Style style) {
  switch (style) {
    case Series::Style::kLines:
      return "lines";
    case Series::Style::kLinesPoints:
      return "linespoints";
    case Series::Style::kPoints:
      break;
  }
  return "points";
}

// Linear interpolation between order statistics (R's type 7, NumPy's default); `v` sorted.
double Quantile(const std::vector<double>& v, double p) {
  const double h = p * static_cast<double>(v.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(h));
  if (lo + 1 >= v.size()) return v.back();
  return v[lo] + (h - static_cast<double>(lo)) * (v[lo + 1] - v[lo]);
}

// A block's rows, or one all-NaN row: an index block without a data line would not count as a
// block, and the later blocks' indices would shift.
std::string BlockBody(const std::string& rows, int columns) {
  if (!rows.empty()) return rows;
  std::string s;
  for (int i = 0; i < columns; ++i) s += i ? " NaN" : "NaN";
  return s + "\n";
}

}  // namespace

std::string GnuplotQuote(const std::string& text) {
  std::string s = "'";
  for (const char c : text) {
    if (c == '\'') {
      s += "''";
    } else if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
      s += ' ';
    } else {
      s += c;
    }
  }
  return s + "'";
}

void WriteLinePlot(const fs::path& png, const LinePlot& plot) {
  const Files f = FilesFor(png);
  RequireAxisLabels(f, plot.x_label, plot.y_label);
  const fs::path gnuplot = FindGnuplot();  // before writing anything
  std::string dat = fmt::format(
      "# {}: data of {}, one index block per series (two blank lines between blocks);\n"
      "# a single blank line breaks the series' line (a non-finite value was there).\n",
      f.dat_name, f.png_name);
  std::vector<std::string> clauses;
  bool any_finite = false, any_label = false;
  for (size_t i = 0; i < plot.series.size(); ++i) {
    const Series& s = plot.series[i];
    if (s.x.size() != s.y.size()) {
      throw std::invalid_argument(fmt::format("plot '{}': series {} '{}' has {} x but {} y values",
                                              f.png.string(), i, s.label, s.x.size(), s.y.size()));
    }
    std::string rows;
    bool pending_break = false;
    for (size_t k = 0; k < s.x.size(); ++k) {
      if (!std::isfinite(s.x[k]) || !std::isfinite(s.y[k])) {
        pending_break = !rows.empty();
        continue;
      }
      if (pending_break) rows += "\n";  // one blank line: a gap, not the end of the block
      pending_break = false;
      rows += Num(s.x[k]) + " " + Num(s.y[k]) + "\n";
    }
    if (i) dat += "\n\n";
    dat += fmt::format("# index {}: {}\n", i, s.label.empty() ? "(no legend entry)" : s.label);
    dat += BlockBody(rows, 2);
    const std::string title = s.label.empty() ? "notitle" : "title " + GnuplotQuote(s.label);
    const std::string style = fmt::format("with {} lt {}", StyleSpec(s.style), i + 1);
    // An empty series keeps its legend entry through a function that is nowhere defined.
    clauses.push_back(rows.empty() ? fmt::format("NaN {} {}", style, title)
                                   : fmt::format("data index {} using 1:2 {} {}", i, style, title));
    any_finite = any_finite || !rows.empty();
    any_label = any_label || !s.label.empty();
  }
  std::string gp =
      Preamble(f, plot.title, plot.x_label, plot.y_label, "one index block per series");
  if (!any_label) gp += "unset key\n";
  if (!any_finite) gp += NoDataSettings();
  gp += PlotCommand(clauses);
  io::WriteFileAtomic(f.dat, dat);
  io::WriteFileAtomic(f.gp, gp);
  RunGnuplot(gnuplot, f);
}

void WriteBoxPlot(const fs::path& png, const BoxPlot& plot) {
  const Files f = FilesFor(png);
  RequireAxisLabels(f, plot.x_label, plot.y_label);
  const fs::path gnuplot = FindGnuplot();  // before writing anything
  std::string stats, outliers, values, xtics, empty_labels;
  size_t longest = 0;
  for (size_t g = 0; g < plot.groups.size(); ++g) {
    const BoxGroup& group = plot.groups[g];
    const int pos = static_cast<int>(g) + 1;
    std::vector<double> v;
    for (const double e : group.values) {
      if (std::isfinite(e)) v.push_back(e);
    }
    std::sort(v.begin(), v.end());
    xtics += fmt::format("{}{} {}", g ? ", " : "", GnuplotQuote(group.category), pos);
    longest = std::max(longest, group.category.size());
    // Data-file strings cannot escape a double quote; the script's tick labels are exact.
    std::string name = group.category;
    std::replace(name.begin(), name.end(), '"', '\'');
    if (v.empty()) {
      stats += fmt::format("{} NaN NaN NaN NaN NaN 0 \"{}\"\n", pos, name);
      empty_labels += fmt::format("set label 'no data' at first {}, graph 0.5 center\n", pos);
      continue;
    }
    const double q1 = Quantile(v, 0.25), median = Quantile(v, 0.5), q3 = Quantile(v, 0.75);
    const double fence_lo = q1 - 1.5 * (q3 - q1), fence_hi = q3 + 1.5 * (q3 - q1);
    double lo = q1, hi = q3;
    for (const double e : v) {
      values += fmt::format("{} {}\n", pos, Num(e));
      if (e < fence_lo || e > fence_hi) {
        outliers += fmt::format("{} {}\n", pos, Num(e));
      } else {
        lo = std::min(lo, e);
        hi = std::max(hi, e);
      }
    }
    stats += fmt::format("{} {} {} {} {} {} {} \"{}\"\n", pos, Num(lo), Num(q1), Num(median),
                         Num(q3), Num(hi), v.size(), name);
  }
  const std::string dat = fmt::format(
      "# {}: data of {}; x is the group's position, its category is the tick label there.\n"
      "# index 0: position whisker_low q1 median q3 whisker_high n category\n{}"
      "\n\n# index 1: outliers (beyond 1.5 IQR of the box): position value\n{}"
      "\n\n# index 2: every value: position value\n{}",
      f.dat_name, f.png_name, stats, BlockBody(outliers, 2), BlockBody(values, 2));

  std::string gp = Preamble(f, plot.title, plot.x_label, plot.y_label,
                            "box statistics, outliers and all values");
  const size_t n = plot.groups.size();
  gp += fmt::format("set xrange [0.5:{}.5]\nset offsets 0, 0, graph 0.05, graph 0.05\n",
                    std::max<size_t>(n, 1));
  // Long names side by side would overlap: slant them.
  const bool slant = n * (longest + 2) > 90;
  gp += fmt::format("set xtics ({}) nomirror{}\nunset mxtics\n", xtics,
                    slant ? " rotate by -30 left" : "");
  // The key above: below, gnuplot's margin for slanted tick labels lets it overlap the x label.
  gp += "set key above horizontal\nset grid noxtics ytics\n";
  gp += "set boxwidth 0.5 absolute\nset style fill solid 0.3 border\n";
  gp += empty_labels;
  std::vector<std::string> clauses;
  if (!values.empty()) {
    clauses.push_back(
        "data index 0 using 1:3:2:6:5 with candlesticks whiskerbars 0.5 lt 1 "
        "title 'quartiles; whiskers within 1.5 IQR'");
    clauses.push_back("data index 0 using 1:4:4:4:4 with candlesticks lt 8 lw 3 title 'median'");
  } else {
    gp += "set yrange [0:1]\n";
  }
  if (!outliers.empty()) {
    clauses.push_back("data index 1 using 1:2 with points lt 2 pt 6 ps 1.2 title 'beyond 1.5 IQR'");
  }
  gp += PlotCommand(clauses);
  io::WriteFileAtomic(f.dat, dat);
  io::WriteFileAtomic(f.gp, gp);
  RunGnuplot(gnuplot, f);
}

void WriteHeatmap(const fs::path& png, const Heatmap& m) {
  const Files f = FilesFor(png);
  RequireAxisLabels(f, m.x_label, m.y_label);
  const size_t nx = m.x_ticks.size(), ny = m.y_ticks.size();
  if (m.values.size() != ny || (!m.mark.empty() && m.mark.size() != ny))
    throw std::invalid_argument(
        fmt::format("heatmap '{}': {} rows for {} y ticks", f.png.string(), m.values.size(), ny));
  for (size_t y = 0; y < ny; ++y)
    if (m.values[y].size() != nx || (!m.mark.empty() && m.mark[y].size() != nx))
      throw std::invalid_argument(
          fmt::format("heatmap '{}': row {} has not {} values", f.png.string(), y, nx));
  const fs::path gnuplot = FindGnuplot();
  // Index 0: x y value (finite cells); 1: the grey n/a cells; 2: the marked cells.
  std::string cells, missing, marked;
  double lo = INFINITY, hi = -INFINITY;
  for (size_t y = 0; y < ny; ++y) {
    for (size_t x = 0; x < nx; ++x) {
      const double v = m.values[y][x];
      if (std::isfinite(v)) {
        cells += fmt::format("{} {} {} \"{:.{}f}\"\n", x, y, Num(v), v, m.decimals);
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      } else {
        missing += fmt::format("{} {}\n", x, y);
      }
      if (!m.mark.empty() && m.mark[y][x]) marked += fmt::format("{} {}\n", x, y);
    }
  }
  const std::string dat = fmt::format(
      "# {}: data of {}; x and y are the categories' positions (ticks in the script).\n"
      "# index 0: x y value label\n{}\n\n# index 1: cells without a value: x y\n{}"
      "\n\n# index 2: marked cells: x y\n{}",
      f.dat_name, f.png_name, BlockBody(cells, 4), BlockBody(missing, 2), BlockBody(marked, 2));
  std::string gp = Preamble(f, m.title, m.x_label, m.y_label, "cells, missing cells, marks");
  auto tics = [](const std::vector<std::string>& t) {
    std::string s;
    for (size_t i = 0; i < t.size(); ++i)
      s += fmt::format("{}{} {}", i ? ", " : "", GnuplotQuote(t[i]), i);
    return s;
  };
  gp += fmt::format(
      "unset grid\nset offsets 0, 0, 0, 0\nset xrange [-0.5:{}.5]\nset yrange [-0.5:{}.5]\n"
      "set xtics ({}) nomirror\nset ytics ({}) nomirror\nunset mxtics\nunset mytics\n"
      "set cblabel {}\nset palette defined (0 '#FDE725', 0.5 '#21918C', 1 '#440154')\n"
      "set key above horizontal\n",
      std::max<size_t>(nx, 1) - 1, std::max<size_t>(ny, 1) - 1, tics(m.x_ticks), tics(m.y_ticks),
      GnuplotQuote(m.value_label));
  if (std::isfinite(lo)) {
    // One value everywhere: a range around it (gnuplot refuses an empty one).
    const double pad =
        hi - lo > 1e-9 * std::max(1.0, std::abs(lo)) ? 0 : 0.5 * std::max(1.0, std::abs(lo));
    gp += fmt::format("set cbrange [{}:{}]\n", Num(lo - pad), Num(hi + pad));
  } else {
    gp += "set cbrange [0:1]\n";
  }
  std::vector<std::string> clauses;
  if (!cells.empty()) {
    // Boxes, not `with image`: a grid with holes would be resampled into a skewed picture.
    clauses.push_back(
        "data index 0 using 1:2:(0.5):(0.5):3 with boxxyerror fs solid 1.0 noborder lc palette "
        "notitle");
    // Dark text on the light end of the palette, light text on the dark end.
    clauses.push_back(fmt::format(
        "data index 0 using 1:2:4:($3 > {} ? 0xFFFFFF : 0x000000) with labels tc rgb variable "
        "font ',11' notitle",
        std::isfinite(lo) ? Num((lo + hi) / 2) : "0"));
  }
  if (!missing.empty()) {
    clauses.push_back(
        "data index 1 using 1:2:(0.5):(0.5) with boxxyerror fs solid 0.4 lc rgb '#BBBBBB' "
        "title 'no value'");
    clauses.push_back("data index 1 using 1:2:('n/a') with labels font ',11' notitle");
  }
  if (!marked.empty()) {
    clauses.push_back(fmt::format(
        "data index 2 using 1:2:(0.47):(0.47) with boxxyerror fs empty border lc rgb '#D55E00' "
        "lw 4 title {}",
        GnuplotQuote(m.mark_label.empty() ? "marked" : m.mark_label)));
  }
  gp += PlotCommand(clauses);
  io::WriteFileAtomic(f.dat, dat);
  io::WriteFileAtomic(f.gp, gp);
  RunGnuplot(gnuplot, f);
}

}  // namespace twin::validation::report
