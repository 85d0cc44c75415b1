#include "validation/sweep/sweep_report.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/report/plot.hpp"
#include "validation/report/report.hpp"
#include "validation/sweep/sweep.hpp"

namespace twin::validation::sweep {
namespace fs = std::filesystem;
using nlohmann::json;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

struct Req {
  std::string name, metric;
  std::optional<double> min, max;
  bool Met(double v) const {
    return std::isfinite(v) && (!min || v >= *min) && (!max || v <= *max);
  }
  // How far inside its bound a value is, relative to the bound (negative: outside).
  double Margin(double v) const {
    double m = INFINITY;
    if (min) m = std::min(m, (v - *min) / std::max(std::abs(*min), 1e-12));
    if (max) m = std::min(m, (*max - v) / std::max(std::abs(*max), 1e-12));
    return m;
  }
  std::string Bound() const {
    if (min && max) return fmt::format("{:g} – {:g}", *min, *max);
    return min ? fmt::format("≥ {:g}", *min) : fmt::format("≤ {:g}", *max);
  }
};

double Value(const json& row, const std::string& name) {
  for (const char* part : {"figures", "timings"}) {
    if (!row.contains(part)) continue;
    const json& j = row[part];
    if (j.contains(name) && j[name].is_number()) return j[name].get<double>();
  }
  return kNan;
}

// A parameter's value as the sweep's axes write it.
std::string ParamText(const json& v) {
  return v.is_string() ? v.get<std::string>() : NormaliseValue(v.dump());
}

std::string AxisLabel(const std::string& key) {
  static const std::map<std::string, std::string> labels = {
      {"rig.baseline_mm", "baseline B (mm)"},
      {"rig.convergence_half_angle_deg", "convergence half-angle φ (deg)"},
      {"rig.convergence_distance_mm", "convergence distance (mm)"},
      {"rig.lens.focal_length_mm", "focal length (mm)"},
      {"rig.lens.magnification", "magnification"},
      {"rig.lens.f_number", "f-number"},
      {"rig.sensor.binning", "binning"},
      {"rig.noise.read_noise_e", "read noise (e-)"}};
  const auto it = labels.find(key);
  return it == labels.end() ? key : it->second;
}

struct Metric {
  const char* name;
  const char* label;
  int decimals;
};
const Metric kHeatmaps[] = {
    {"geometry.working_distance_mm", "working distance (mm)", 0},
    {"geometry.fov_width_mm", "field of view, width (mm)", 1},
    {"depth_map.rmse_mm", "depth-map RMSE (mm)", 3},
    {"step_height.linear.rmse_mm", "step height, linear model RMSE (mm)", 3},
    {"step_height.linear.r2", "step height, linear model R²", 5},
    {"resolution.rmse_mm", "0.05 mm steps, RMSE (mm)", 3},
    {"registration.same_skull.e_t_mm", "registration e_t, same skull (mm)", 3},
    {"registration.same_skull.e_r_deg", "registration e_r, same skull (deg)", 2},
    {"parallax.corner_max_px", "vertical parallax at the corners (px)", 2},
    {"speed.reconstruct_fps", "reconstruction (frames/s)", 1}};

const Metric kTableColumns[] = {{"geometry.working_distance_mm", "WD (mm)", 0},
                                {"geometry.fov_width_mm", "FOV w (mm)", 1},
                                {"geometry.fov_height_mm", "FOV h (mm)", 1},
                                {"geometry.depth_per_px_mm", "mm / px disparity", 3},
                                {"step_height.linear.rmse_mm", "step RMSE L.M. (mm)", 3},
                                {"step_height.linear.r2", "R² L.M.", 5},
                                {"resolution.rmse_mm", "0.05 mm RMSE", 3},
                                {"depth_map.rmse_mm", "depth RMSE (mm)", 3},
                                {"registration.same_skull.e_t_mm", "e_t (mm)", 3},
                                {"registration.same_skull.e_r_deg", "e_r (deg)", 2},
                                {"speed.reconstruct_fps", "fps", 1}};

// The sweep's requirements, its criterion and axes, and how each cell fares against them.
struct Judged {
  std::vector<Req> reqs;
  std::string best_metric;
  bool minimise = true;
  std::vector<std::string> axes;
  std::vector<bool> meets;
  std::vector<std::string> fails;  // the failing requirements, or the status of a cell not run
  std::vector<double> margin;
  int ran = 0;
  int best = -1;  // the best cell meeting every requirement, or -1
};

// Reads the requirements, criterion and axes from sweep.json and judges every cell by them.
Judged Judge(const Collected& col) {
  const json& snap = col.snapshot;
  Judged j;
  std::vector<Req>& reqs = j.reqs;
  for (const json& r : snap.value("requirements", json::array())) {
    Req q;
    q.name = r.value("name", "");
    q.metric = r.value("metric", "");
    if (r.contains("min")) q.min = r["min"].get<double>();
    if (r.contains("max")) q.max = r["max"].get<double>();
    reqs.push_back(q);
  }
  j.best_metric = snap["best"].value("metric", "");
  j.minimise = snap["best"].value("goal", "min") == "min";
  for (const json& a : snap["axes"]) j.axes.push_back(a["key"]);
  const size_t n = col.rows.size();
  j.meets.assign(n, false);
  j.fails.resize(n);
  j.margin.assign(n, kNan);
  for (size_t i = 0; i < n; ++i) {
    const json& r = col.rows[i];
    const std::string st = r.value("status", "");
    if (st != "ok" && st != "partial") {
      j.fails[i] = st;
      continue;
    }
    ++j.ran;
    bool all = true;
    double m = INFINITY;
    for (const Req& q : reqs) {
      const double v = Value(r, q.metric);
      if (!q.Met(v)) {
        all = false;
        j.fails[i] += (j.fails[i].empty() ? "" : "; ") + q.name;
      } else {
        m = std::min(m, q.Margin(v));
      }
    }
    j.meets[i] = all;
    if (all) j.margin[i] = m;
  }
  auto better = [&](double a, double b) { return j.minimise ? a < b : a > b; };
  for (size_t i = 0; i < n; ++i) {
    const double v = Value(col.rows[i], j.best_metric);
    if (j.meets[i] && std::isfinite(v) &&
        (j.best < 0 || better(v, Value(col.rows[j.best], j.best_metric))))
      j.best = static_cast<int>(i);
  }
  return j;
}

// A cell's parameters as "key = value, ...".
std::string ParamsText(const json& r) {
  std::string s;
  for (const auto& [k, v] : r["params"].items())
    s += (s.empty() ? "" : ", ") + fmt::format("{} = {}", k, ParamText(v));
  return s;
}

// The title, the grid and the figure of merit with its requirements and the best cell. Returns
// how many cells meet every requirement.
int OverviewSection(const Collected& col, const Judged& j, const fs::path& dir, std::string& md) {
  const json& snap = col.snapshot;
  const size_t n = col.rows.size();
  md += fmt::format("# Sweep report: {}\n\n", dir.string());
  md += fmt::format("{} cells, {} with figures ({} missing or failed).", n, j.ran, n - j.ran);
  std::string axes_text;
  for (const json& a : snap["axes"]) {
    std::string vals;
    for (const json& v : a["values"]) vals += (vals.empty() ? "" : ", ") + v.get<std::string>();
    axes_text += fmt::format("\n- `{}`: {}", a["key"].get<std::string>(), vals);
  }
  if (!axes_text.empty()) md += "\nGrid axes:" + axes_text + "\n";
  md += "\n## Figure of merit\n\n";
  md += "A rig *meets the requirements* when every figure below is within its bound in its cell. ";
  md += fmt::format(
      "Among the cells that meet them all, the best is the one with the {} `{}`. The margin of a "
      "cell is its tightest requirement's distance inside its bound, relative to the bound (+25% "
      "means every figure is at least 25% inside).\n\n",
      j.minimise ? "lowest" : "highest", j.best_metric);
  md += "| requirement | figure | bound | cells meeting it |\n|---|---|---|---|\n";
  for (const Req& q : j.reqs) {
    int k = 0;
    for (size_t i = 0; i < n; ++i) k += q.Met(Value(col.rows[i], q.metric));
    md += fmt::format("| {} | `{}` | {} | {} of {} |\n", q.name, q.metric, q.Bound(), k, n);
  }
  const int meeting = static_cast<int>(std::count(j.meets.begin(), j.meets.end(), true));
  md += fmt::format("\n**{} of {} cells meet every requirement.**", meeting, n);
  const int best = j.best;
  if (best >= 0) {
    md += fmt::format(
        " The best by the criterion is cell {} ({}): `{}` = {:.4g}, margin {:+.0f}%.\n\n",
        col.rows[best]["index"].get<int>(), ParamsText(col.rows[best]), j.best_metric,
        Value(col.rows[best], j.best_metric), 100 * j.margin[best]);
  } else {
    md += " No cell meets them all, so none is named best.\n\n";
  }
  return meeting;
}

// The table of every cell: its parameters, figures and verdict.
void CellsSection(const Collected& col, const Judged& j, std::string& md) {
  const std::vector<std::string>& axes = j.axes;
  md += "## Cells\n\n| cell |";
  for (const std::string& a : axes) md += fmt::format(" `{}` |", a);
  for (const Metric& m : kTableColumns) md += fmt::format(" {} |", m.label);
  md += " meets all | margin / failing |\n|---|";
  for (size_t i = 0; i < axes.size() + std::size(kTableColumns) + 2; ++i) md += "---|";
  md += "\n";
  for (size_t i = 0; i < col.rows.size(); ++i) {
    const json& r = col.rows[i];
    md += fmt::format("| {}{} |", r["index"].get<int>(),
                      static_cast<int>(i) == j.best ? " (best)" : "");
    for (const std::string& a : axes)
      md += fmt::format(" {} |", r["params"].contains(a) ? ParamText(r["params"][a]) : "");
    for (const Metric& m : kTableColumns)
      md += fmt::format(" {} |", report::Fmt(Value(r, m.name), m.decimals));
    md += j.meets[i]
              ? (std::isfinite(j.margin[i]) ? fmt::format(" yes | {:+.0f}% |\n", 100 * j.margin[i])
                                            : std::string(" yes | – |\n"))
              : fmt::format(" no | {} |\n", j.fails[i]);
  }
}

// Fills h's values (the mean of m over the cells at each pair of values of axes ax and ay) and
// marks. Returns whether any cell had the figure.
bool FillHeatmap(const Collected& col, const Judged& j, size_t ax, size_t ay, const Metric& m,
                 report::Heatmap& h) {
  const std::vector<std::string>& axes = j.axes;
  const std::vector<std::string>& xs = h.x_ticks;
  const std::vector<std::string>& ys = h.y_ticks;
  h.values.assign(ys.size(), std::vector<double>(xs.size(), kNan));
  h.mark.assign(ys.size(), std::vector<bool>(xs.size(), false));
  bool any = false;
  for (size_t y = 0; y < ys.size(); ++y) {
    for (size_t x = 0; x < xs.size(); ++x) {
      double sum = 0;
      int k = 0, cells = 0;
      bool all = true;
      for (size_t i = 0; i < col.rows.size(); ++i) {
        const json& p = col.rows[i]["params"];
        if (!p.contains(axes[ax]) || !p.contains(axes[ay])) continue;
        if (ParamText(p[axes[ax]]) != xs[x] || ParamText(p[axes[ay]]) != ys[y]) continue;
        ++cells;
        all = all && j.meets[i];
        const double v = Value(col.rows[i], m.name);
        if (std::isfinite(v)) {
          sum += v;
          ++k;
        }
      }
      if (k > 0) h.values[y][x] = sum / k;
      h.mark[y][x] = cells > 0 && all;
      any = any || k > 0;
    }
  }
  return any;
}

// Heatmaps over every pair of grid axes (the other axes averaged). Returns how many it wrote.
int HeatmapsSection(const Collected& col, const Judged& j, const fs::path& out, std::string& md) {
  const json& snap = col.snapshot;
  const std::vector<std::string>& axes = j.axes;
  int maps = 0;
  if (axes.size() >= 2) md += "\n## Heatmaps\n\n";
  if (axes.size() >= 2)
    md +=
        "The outlined cells meet every requirement (all cells there, with more than two axes).\n\n";
  for (size_t ax = 0; ax < axes.size(); ++ax) {
    for (size_t ay = ax + 1; ay < axes.size(); ++ay) {
      std::vector<std::string> xs, ys;
      for (const json& v : snap["axes"][ax]["values"]) xs.push_back(v);
      for (const json& v : snap["axes"][ay]["values"]) ys.push_back(v);
      for (const Metric& m : kHeatmaps) {
        report::Heatmap h;
        h.title =
            fmt::format("{} over {} and {}{}", m.label, AxisLabel(axes[ax]), AxisLabel(axes[ay]),
                        axes.size() > 2 ? " (mean over other axes)" : "");
        h.x_label = AxisLabel(axes[ax]);
        h.y_label = AxisLabel(axes[ay]);
        h.value_label = m.label;
        h.x_ticks = xs;
        h.y_ticks = ys;
        h.decimals = m.decimals;
        h.mark_label = "meets every requirement";
        if (!FillHeatmap(col, j, ax, ay, m, h)) continue;
        std::string file = fmt::format("heatmap_{}_{}_{}.png", m.name, ax, ay);
        std::replace(file.begin(), file.end(), '.', '_');
        file = file.substr(0, file.size() - 4) + ".png";
        fs::create_directories(out / "figures");
        report::WriteHeatmap(out / "figures" / file, h);
        md += fmt::format("![{}](figures/{})\n\n", m.label, file);
        ++maps;
      }
    }
  }
  return maps;
}

// The best cell's own plots.
void BestCellSection(const Collected& col, const Judged& j, const fs::path& out, std::string& md) {
  const int best = j.best;
  if (best >= 0 && !col.from[best].empty()) {
    const fs::path cell = col.from[best] / "cells" / col.rows[best]["hash"].get<std::string>();
    md += fmt::format("## The best cell's experiments (cell {})\n\n",
                      col.rows[best]["index"].get<int>());
    md += fmt::format(
        "Overrides that reproduce it with the single experiments (`--set`): `{}`\n\n",
        col.rows[best].value("overrides", json::object()).value("scene", json::array()).dump());
    for (const char* f :
         {"step_height/step_height.png", "resolution/resolution.png", "depth_map/depth_map.png",
          "registration/registration_frames_same_skull.png",
          "registration/registration_box_e_t_same_skull.png"}) {
      const fs::path png = cell / f;
      if (!fs::is_regular_file(png)) continue;
      // Under their own names: each .gp reads its .dat by name.
      const std::string name = report::CopyFigure(png, out / "figures" / "best");
      md += fmt::format("![{}](figures/best/{})\n\n", png.stem().string(), name);
    }
  }
}

void SweepReport(const fs::path& dir, const fs::path& out, const Log& log) {
  const Collected col = CollectSweep({dir}, true);
  const Judged j = Judge(col);
  const size_t n = col.rows.size();
  std::string md;
  const int meeting = OverviewSection(col, j, dir, md);
  CellsSection(col, j, md);
  const int maps = HeatmapsSection(col, j, out, md);
  BestCellSection(col, j, out, md);
  io::WriteFileAtomic(out / "report.md", md);
  log(fmt::format("report: {} cells, {} meet every requirement, {} heatmaps: {}", n, meeting, maps,
                  (out / "report.md").string()));
}

}  // namespace

void WriteSweepReport(const fs::path& dir, const fs::path& out, const Log& log) {
  if (!fs::is_regular_file(dir / "sweep.json"))
    throw InputError(fmt::format("'{}' is not a sweep folder (no sweep.json)", dir.string()));
  io::CreateOutputFolder(out);
  SweepReport(dir, out, log);
}

}  // namespace twin::validation::sweep
