#include "validation/sweep/sweep.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <tbb/global_control.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <random>
#include <set>
#include <thread>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/presets.hpp"
#include "sim/params.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/hash.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/stats.hpp"
#include "validation/sweep/figures.hpp"

namespace twin::validation::sweep {
namespace fs = std::filesystem;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
// Bumped when a cell's figures change meaning, so that old records are not reused.
constexpr int kCellVersion = 4;
const std::vector<std::string> kExperiments = {"step_height", "resolution", "depth_map",
                                               "registration", "speed"};

fs::path Resolve(const fs::path& base, const fs::path& p) { return p.is_relative() ? base / p : p; }

std::string SceneText(const fs::path& file, bool sequence) {
  if (file.empty()) return sequence ? sim::SequenceSceneText() : sim::DefaultSceneText();
  return io::ReadFile(file);
}

bool IsNumber(const std::string& s, double* v) {
  if (s.empty()) return false;
  char* end = nullptr;
  const double d = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size() || !std::isfinite(d)) return false;
  *v = d;
  return true;
}

nlohmann::json ParamValue(const std::string& v) {
  double d = 0;
  if (IsNumber(v, &d)) return d;
  if (v == "true" || v == "false") return v == "true";
  return v;
}

std::string Assignment(const std::string& key, const std::string& value) {
  return key + "=" + value;
}

fs::path CellsDir(const fs::path& out) { return out / "cells"; }

// An error as one line, without the cell's temporary folder (its pid would make merged bytes
// differ from run to run).
std::string OneLine(std::string s, const fs::path& dir = {}) {
  if (!dir.empty())
    for (size_t i = s.find(dir.string()); i != std::string::npos; i = s.find(dir.string(), i))
      s.replace(i, dir.string().size(), "<cell>");
  for (char& ch : s)
    if (ch == '\n' || ch == '\r') ch = ' ';
  while (!s.empty() && s.back() == ' ') s.pop_back();
  return s;
}
fs::path RecordPath(const fs::path& out, const std::string& hash) {
  return CellsDir(out) / (hash + ".json");
}

// A record, or null when absent or unreadable (a file cut short is rerun, not trusted).
nlohmann::json ReadRecord(const fs::path& file) {
  if (!io::IsFile(file)) return nullptr;
  try {
    nlohmann::json j = nlohmann::json::parse(io::ReadFile(file));
    // Every field the merge and the report read, of its type, and the hash the name says.
    const bool whole = j.is_object() && j.value("hash", "") == file.stem().string() &&
                       j.contains("status") && j["status"].is_string() && j.contains("index") &&
                       j["index"].is_number_integer() && j.contains("params") &&
                       j["params"].is_object() && j.contains("figures") &&
                       j["figures"].is_object() && j.contains("errors") && j["errors"].is_object();
    if (!whole) return nullptr;
    if (!j.contains("timings") || !j["timings"].is_object())
      j["timings"] = nlohmann::json::object();
    for (const auto& [k, v] : j["errors"].items())
      if (!v.is_string()) return nullptr;
    return j;
  } catch (const std::exception&) {
  }
  return nullptr;
}

nlohmann::json Snapshot(const SweepConfig& c, const std::vector<Cell>& cells) {
  nlohmann::json axes = nlohmann::json::array();
  for (const Axis& a : c.grid) axes.push_back({{"key", a.key}, {"values", a.values}});
  nlohmann::json random = nlohmann::json::array();
  for (const RandomRange& r : c.random)
    random.push_back({{"key", r.key}, {"min", r.min}, {"max", r.max}});
  nlohmann::json list = nlohmann::json::array();
  for (const Cell& cell : cells) {
    nlohmann::json params = nlohmann::json::object();
    nlohmann::json order = nlohmann::json::array();
    for (const auto& [k, v] : cell.params) {
      params[k] = ParamValue(v);
      order.push_back(k);
    }
    list.push_back({{"index", cell.index}, {"hash", cell.hash}, {"params", params}});
  }
  nlohmann::json req = nlohmann::json::array();
  for (const Requirement& r : c.requirements) {
    nlohmann::json j = {{"name", r.name}, {"metric", r.metric}};
    if (r.min) j["min"] = *r.min;
    if (r.max) j["max"] = *r.max;
    req.push_back(j);
  }
  return {{"settings_hash", c.text_hash},
          {"axes", axes},
          {"random", random},
          {"cells", list},
          {"requirements", req},
          {"best", {{"metric", c.best_metric}, {"goal", c.best_minimise ? "min" : "max"}}}};
}

std::atomic<bool> g_interrupted{false};
void OnSignal(int) { g_interrupted = true; }

std::string LastLine(const fs::path& log) {
  std::ifstream in(log);
  std::string line, last;
  while (std::getline(in, line))
    if (!line.empty()) last = line;
  return last;
}

}  // namespace

bool Requirement::Met(double v) const {
  return std::isfinite(v) && (!min || v >= *min) && (!max || v <= *max);
}

bool SweepConfig::Runs(const std::string& e) const {
  return experiments.empty() ||
         std::find(experiments.begin(), experiments.end(), e) != experiments.end();
}

std::string NormaliseValue(const std::string& text) {
  double d = 0;
  if (!IsNumber(text, &d)) return text;
  if (d == 0) d = 0;  // -0
  return fmt::format("{:.12g}", d);
}

SweepConfig LoadSweepConfig(const fs::path& file) {
  if (!io::IsFile(file))
    throw InputError(fmt::format("sweep config '{}' does not exist", file.string()));
  const std::string text = io::ReadFile(file);
  const sim::Params p(sim::ParseYaml(text, file.string()), file.string());
  const fs::path base = file.parent_path();
  SweepConfig c;
  c.source = file.string();
  for (const char* k : {"scene", "sequence"}) {
    if (!p.Has(k)) continue;
    const fs::path f = Resolve(base, p.RequireString(k));
    if (!io::IsFile(f)) p.Fail(k, fmt::format("names '{}', which does not exist", f.string()));
    (std::string(k) == "scene" ? c.scene : c.sequence) = f;
  }
  c.set = p.GetStrings("set");
  for (const std::string& s : c.set)
    if (s.find('=') == std::string::npos) p.Fail("set", "'" + s + "' is not key=value");
  std::set<std::string> keys;
  auto check_key = [&](const sim::Params& q, const std::string& key) {
    if (key.empty() ||
        key.find_first_not_of("abcdefghijklmnopqrstuvwxyz0123456789_.[]") != std::string::npos)
      q.Fail("key", "'" + key + "' is not a scene key path (like rig.baseline_mm)");
  };
  for (const sim::Params& q : p.List("grid")) {
    Axis a;
    a.key = q.RequireString("key");
    check_key(q, a.key);
    if (!keys.insert(a.key).second) q.Fail("key", "'" + a.key + "' is swept twice");
    std::set<std::string> seen;
    for (const std::string& v : q.GetStrings("values")) {
      a.values.push_back(NormaliseValue(v));
      if (!seen.insert(a.values.back()).second) q.Fail("values", "'" + v + "' is given twice");
    }
    if (a.values.empty()) q.Fail("values", "axis '" + a.key + "' has no values");
    c.grid.push_back(a);
  }
  const sim::Params r = p.Child("random");
  c.random_count = r.GetInt("count", 0);
  r.CheckRange("count", c.random_count, 0, 100000);
  const int seed = r.GetInt("seed", 1);
  r.CheckRange("seed", seed, 0, 2147483647);
  c.random_seed = static_cast<uint64_t>(seed);
  std::set<std::string> random_keys;
  for (const sim::Params& q : r.List("ranges")) {
    RandomRange rr;
    rr.key = q.RequireString("key");
    check_key(q, rr.key);
    if (!random_keys.insert(rr.key).second) q.Fail("key", "'" + rr.key + "' is drawn twice");
    const std::optional<double> lo = q.GetOptionalDouble("min"), hi = q.GetOptionalDouble("max");
    if (!lo || !hi) q.Fail("min", "a random range needs min and max");
    if (!(*lo < *hi)) q.Fail("max", fmt::format("must be > min ({} <= {})", *hi, *lo));
    rr.min = *lo;
    rr.max = *hi;
    c.random.push_back(rr);
  }
  if (c.random_count > 0 && c.random.empty())
    r.Fail("ranges", "random.count > 0 needs at least one range");
  const sim::Params f = p.Child("follow");
  c.follow_specimen = f.GetBool("specimen", c.follow_specimen);
  c.follow_focus = f.GetBool("focus", c.follow_focus);
  c.follow_exposure = f.GetBool("exposure", c.follow_exposure);
  keys.insert(random_keys.begin(), random_keys.end());
  if (c.follow_focus && keys.count("rig.lens.magnification"))
    f.Fail("focus", "sets rig.lens.magnification per cell: turn it off to sweep the magnification");
  if (c.follow_exposure && keys.count("render.exposure"))
    f.Fail("exposure", "sets render.exposure per cell: turn it off to sweep the exposure");
  if (c.follow_specimen && keys.count("offset_mm"))
    f.Fail("specimen", "sets offset_mm per cell: turn it off to sweep the offset");
  const sim::Params cell = p.Child("cell");
  c.experiments = cell.GetStrings("experiments");
  for (const std::string& e : c.experiments)
    if (std::find(kExperiments.begin(), kExperiments.end(), e) == kExperiments.end())
      cell.Fail("experiments", "unknown experiment '" + e +
                                   "' (step_height, resolution, depth_map, registration, speed)");
  c.captures = cell.GetInt("captures", c.captures);
  cell.CheckRange("captures", c.captures, 2, 1000);
  c.registration_frames = cell.GetInt("registration_frames", c.registration_frames);
  cell.CheckRange("registration_frames", c.registration_frames, 1, 100000);
  c.registration_method = cell.GetString("registration_method", c.registration_method);
  try {
    (void)pipeline::RegistrationPreset(c.registration_method);
  } catch (const InputError& e) {
    cell.Fail("registration_method", e.what());
  }
  c.speed_repeats = cell.GetInt("speed_repeats", c.speed_repeats);
  cell.CheckRange("speed_repeats", c.speed_repeats, 1, 1000);
  for (const sim::Params& q : p.List("requirements")) {
    Requirement req;
    req.metric = q.RequireString("metric");
    if (!IsFigure(req.metric))
      q.Fail("metric", "'" + req.metric + "' is not a cell figure (" + FigureList() + ")");
    req.name = q.GetString("name", req.metric);
    req.min = q.GetOptionalDouble("min");
    req.max = q.GetOptionalDouble("max");
    if (!req.min && !req.max) q.Fail("metric", "a requirement needs min or max");
    if (req.min && req.max && *req.min > *req.max) q.Fail("max", "must be >= min");
    c.requirements.push_back(req);
  }
  const sim::Params best = p.Child("best");
  c.best_metric = best.GetString("metric", c.best_metric);
  if (!IsFigure(c.best_metric))
    best.Fail("metric", "'" + c.best_metric + "' is not a cell figure (" + FigureList() + ")");
  const std::string goal = best.GetString("goal", "min");
  if (goal != "min" && goal != "max") best.Fail("goal", "must be min or max; got '" + goal + "'");
  c.best_minimise = goal == "min";
  p.CheckAllKeysUsed();
  if (c.grid.empty() && c.random_count == 0)
    p.Fail("grid", "the sweep has no cells: give grid axes or random.count > 0");
  // What every cell's figures depend on besides its own parameters; the requirements and the
  // criterion only read the figures, so editing them reruns nothing.
  nlohmann::json settings = {
      {"version", kCellVersion},
      {"scene", fmt::format("{:016x}", Fnv1a(SceneText(c.scene, false)))},
      {"sequence", fmt::format("{:016x}", Fnv1a(SceneText(c.sequence, true)))},
      {"set", c.set},
      {"follow", {c.follow_specimen, c.follow_focus, c.follow_exposure}},
      {"experiments", c.experiments},
      {"captures", c.captures},
      {"registration_frames", c.registration_frames},
      {"registration_method", c.registration_method},
      {"speed_repeats", c.speed_repeats}};
  c.text_hash = fmt::format("{:016x}", Fnv1a(settings.dump()));
  return c;
}

std::vector<Cell> ExpandCells(const SweepConfig& c) {
  std::vector<Cell> cells;
  size_t n = c.grid.empty() ? 0 : 1;
  for (const Axis& a : c.grid) {
    if (n > 1000000 / a.values.size())
      throw InputError(fmt::format("{}: the grid has more than 1e6 cells", c.source));
    n *= a.values.size();
  }
  for (size_t i = 0; i < n; ++i) {
    Cell cell;
    size_t rest = i;
    std::vector<std::pair<std::string, std::string>> p(c.grid.size());
    for (size_t k = c.grid.size(); k-- > 0;) {  // the last axis varies fastest
      p[k] = {c.grid[k].key, c.grid[k].values[rest % c.grid[k].values.size()]};
      rest /= c.grid[k].values.size();
    }
    cell.params = p;
    cells.push_back(cell);
  }
  std::mt19937_64 gen(c.random_seed);
  std::set<std::vector<std::pair<std::string, std::string>>> drawn;
  for (const Cell& g : cells) drawn.insert(g.params);
  for (int i = 0; i < c.random_count; ++i) {
    Cell cell;
    // Rounded draws can repeat (a narrow range, many draws): draw again, a bounded number of times.
    for (int attempt = 0;; ++attempt) {
      cell.params.clear();
      for (const RandomRange& r : c.random) {
        const double u = static_cast<double>(gen() >> 11) * 0x1.0p-53;  // portable, unlike <random>
        const double v =
            std::clamp(std::stod(fmt::format("{:.6g}", r.min + u * (r.max - r.min))), r.min, r.max);
        cell.params.push_back({r.key, NormaliseValue(fmt::format("{:.6g}", v))});
      }
      if (drawn.insert(cell.params).second) break;
      if (attempt == 999)
        throw InputError(
            fmt::format("{}: random.count {} is more than the ranges hold at 6 significant digits",
                        c.source, c.random_count));
    }
    cells.push_back(cell);
  }
  std::map<std::string, int> seen;
  for (size_t i = 0; i < cells.size(); ++i) {
    Cell& cell = cells[i];
    cell.index = static_cast<int>(i);
    std::vector<std::pair<std::string, std::string>> sorted = cell.params;
    std::sort(sorted.begin(), sorted.end());
    nlohmann::json key = {{"settings", c.text_hash}, {"params", sorted}};
    cell.hash = fmt::format("{:016x}", Fnv1a(key.dump()));
    const auto [it, fresh] = seen.emplace(cell.hash, cell.index);
    if (!fresh)
      throw InputError(fmt::format("{}: cells {} and {} have the same parameters", c.source,
                                   it->second, cell.index));
  }
  return cells;
}

std::vector<std::string> CellOverrides(const SweepConfig& c, const Cell& cell, bool sequence) {
  std::vector<std::string> base = c.set;
  std::vector<std::string> out = base;
  for (const auto& [k, v] : cell.params) out.push_back(Assignment(k, v));
  if (!c.follow_specimen && !c.follow_focus && !c.follow_exposure) return out;
  const fs::path& file = sequence ? c.sequence : c.scene;
  const std::string text = SceneText(file, sequence);
  const std::string source =
      file.empty() ? (sequence ? "built-in sequence" : "built-in scene") : file.string();
  const sim::SceneHead h0 = sim::ParseSceneHead(text, source, base);
  const sim::SceneHead h1 = sim::ParseSceneHead(text, source, out);
  const sim::StereoRig r0(h0.rig), r1(h1.rig);
  const double dw0 = r0.convergence_distance_mm() / std::cos(r0.phi_rad());
  const double dw1 = r1.convergence_distance_mm() / std::cos(r1.phi_rad());
  const std::string cell_name = fmt::format("cell {}", cell.index);
  if (c.follow_specimen) {
    if (h0.has_offset)
      throw InputError(
          fmt::format("{}: {} gives offset_mm, which follow.specimen replaces", c.source, source));
    out.push_back(fmt::format("offset_mm=[0, 0, {:.17g}]",
                              r1.convergence_distance_mm() - r0.convergence_distance_mm()));
  }
  if (c.follow_focus) {
    const double f = h1.rig.lens.focal_length_mm;
    if (!(dw1 > 1.5 * f))
      throw InputError(fmt::format(
          "{}: {}: the axes converge {:.1f} mm from the lens, too close to focus a {} mm lens",
          c.source, cell_name, dw1, f));
    out.push_back(fmt::format("rig.lens.magnification={:.17g}", f / (dw1 - f)));
  }
  if (c.follow_exposure)
    out.push_back(fmt::format("render.exposure={:.17g}", h0.exposure * (dw1 / dw0) * (dw1 / dw0)));
  return out;
}

namespace {

sim::Scene LoadCellScene(const SweepConfig& c, const Cell& cell, bool sequence) {
  const std::vector<std::string> ov = CellOverrides(c, cell, sequence);
  const fs::path& file = sequence ? c.sequence : c.scene;
  if (!file.empty()) return sim::LoadScene(file, ov);
  return sequence ? sim::LoadSequenceScene(ov) : sim::LoadDefaultScene(ov);
}

std::string CellLabel(const Cell& cell) {
  std::string s;
  for (const auto& [k, v] : cell.params) s += (s.empty() ? "" : ", ") + k + "=" + v;
  return fmt::format("cell {} ({})", cell.index, s);
}

}  // namespace

void CheckCells(const SweepConfig& c, const std::vector<Cell>& cells) {
  for (const Cell& cell : cells) {
    for (bool seq : {false, true}) {
      if (seq && !c.Runs("registration")) continue;
      try {
        const std::vector<std::string> ov = CellOverrides(c, cell, seq);
        const fs::path& file = seq ? c.sequence : c.scene;
        // The rig, exposure and offset are what cells change; the head reads them strictly
        // without building the skull. The base scene is read in full (it is cheap).
        if (seq)
          (void)sim::ParseSceneHead(SceneText(file, true),
                                    file.empty() ? "built-in sequence" : file.string(), ov);
        else
          (void)LoadCellScene(c, cell, false);
      } catch (const InputError& e) {
        throw InputError(fmt::format("{}: {}: {}", c.source, CellLabel(cell), e.what()));
      }
    }
  }
}

nlohmann::json RunCell(const SweepConfig& c, const Cell& cell, const fs::path& dir, int threads,
                       const Log& log) {
  const auto t0 = std::chrono::steady_clock::now();
  const int n = threads > 0 ? threads : static_cast<int>(std::thread::hardware_concurrency());
  cv::setNumThreads(n);
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, std::max(1, n));
  io::CreateOutputFolder(dir);
  const Log quiet = [&](const std::string& line) { log("  " + line); };
  sim::Scene base = LoadCellScene(c, cell, false);
  base.render.threads = n;
  const sim::StereoRig rig(base.rig);
  Figures fig;
  const RigGeometry g = MeasureRig(rig);
  fig.Set("geometry.baseline_mm", g.baseline_mm);
  fig.Set("geometry.half_angle_deg", g.half_angle_deg);
  fig.Set("geometry.convergence_distance_mm", g.convergence_distance_mm);
  fig.Set("geometry.working_distance_mm", g.working_distance_mm);
  fig.Set("geometry.magnification", g.magnification);
  fig.Set("geometry.fov_width_mm", g.fov_width_mm);
  fig.Set("geometry.fov_height_mm", g.fov_height_mm);
  fig.Set("geometry.pixel_mm", g.pixel_mm);
  fig.Set("geometry.depth_per_px_mm", g.depth_per_px_mm);
  fig.Set("parallax.corner_max_px", g.corner_parallax_px);
  // The stage spans 11 mm around the convergence plane: the search range has to cover it.
  pipeline::SgbmOptions sgbm = c.sgbm;
  const int needed = 16 * static_cast<int>(std::ceil(11.0 / g.depth_per_px_mm / 16));
  if (needed > sgbm.num_disparities) {
    sgbm.num_disparities = needed;
    sgbm.min_disparity = -needed / 2;
  }
  log(
      fmt::format("{}: baseline {:.2f} mm, half-angle {:.2f} deg, converging at {:.1f} mm, m "
                  "{:.4f}, {:.4f} mm/px of disparity; SGBM {} disparities from {}",
                  CellLabel(cell), g.baseline_mm, g.half_angle_deg, g.convergence_distance_mm,
                  g.magnification, g.depth_per_px_mm, sgbm.num_disparities, sgbm.min_disparity));
  auto cal = std::make_shared<Calibrations>(
      Calibrate(base, sgbm, dir, c.Runs("step_height") ? Pinhole::kBoards : Pinhole::kNone, quiet));
  fig.Set("calibration.h_rho_px_per_mm", cal->linear.h_rho_px_per_mm);
  fig.Set("calibration.step_fit_rmse_mm", cal->report["linear"]["step_fit"].value("rmse_mm", kNan));
  if (cal->report.contains("pinhole"))
    fig.Set("calibration.pinhole_rms_px", cal->report["pinhole"].value("rms_px", kNan));
  nlohmann::json errors = nlohmann::json::object();
  nlohmann::json timings = nlohmann::json::object();
  auto run = [&](const std::string& name, const std::function<void()>& f) {
    if (!c.Runs(name)) return;
    try {
      f();
    } catch (const std::exception& e) {
      errors[name] = OneLine(e.what(), dir);
      log(fmt::format("{}: {} failed: {}", CellLabel(cell), name, e.what()));
    }
  };
  ExperimentOptions eo;
  eo.sgbm = sgbm;
  eo.captures = c.captures;
  eo.calibration = cal;
  run("step_height", [&] {
    eo.out_dir = dir / "step_height";
    const StepHeightResult r = RunStepHeight(base, eo, quiet);
    io::WriteJsonAtomic(eo.out_dir / "result.json", ToJson(r));
    fig.Set("step_height.linear.r2", r.linear.r2);
    fig.Set("step_height.linear.rmse_mm", r.linear.rmse_mm);
    fig.Set("step_height.linear.mae_mm", r.linear.mae_mm);
    fig.Set("step_height.pinhole.r2", r.pinhole.r2);
    fig.Set("step_height.pinhole.rmse_mm", r.pinhole.rmse_mm);
    fig.Set("step_height.pinhole.mae_mm", r.pinhole.mae_mm);
  });
  run("resolution", [&] {
    eo.out_dir = dir / "resolution";
    const ResolutionResult r = RunResolution(base, eo, quiet);
    io::WriteJsonAtomic(eo.out_dir / "result.json", ToJson(r));
    fig.Set("resolution.r2", r.fit.r2);
    fig.Set("resolution.rmse_mm", r.fit.rmse_mm);
    fig.Set("resolution.distinguished_fraction",
            r.adjacent_pairs > 0 ? static_cast<double>(r.adjacent_distinguished) / r.adjacent_pairs
                                 : kNan);
  });
  run("depth_map", [&] {
    eo.out_dir = dir / "depth_map";
    const DepthMapResult r = RunDepthMap(base, eo, quiet);
    io::WriteJsonAtomic(eo.out_dir / "result.json", ToJson(r));
    fig.Set("depth_map.rmse_mm", r.rmse_mm);
    fig.Set("depth_map.p95_abs_mm", r.p95_abs_mm);
    fig.Set("depth_map.valid_fraction", r.valid_fraction);
  });
  run("registration", [&] {
    sim::Scene seq = LoadCellScene(c, cell, true);
    seq.render.threads = n;
    RegistrationExperimentOptions ro;
    ro.out_dir = dir / "registration";
    ro.sgbm = sgbm;
    ro.frames = c.registration_frames;
    ro.methods = {c.registration_method};
    const RegistrationExperimentResult r = RunRegistrationExperiment(seq, ro, quiet);
    io::WriteJsonAtomic(ro.out_dir / "result.json", ToJson(r));
    for (const RegistrationCaseResult& k : r.cases) {
      const RegistrationTrack& t = r.Track(k.name, c.registration_method);
      const std::string p = "registration." + k.name + ".";
      fig.Set(p + "e_t_mm", t.successes() ? report::Summarise(t.e_t_mm).mean : kNan);
      fig.Set(p + "e_r_deg", t.successes() ? report::Summarise(t.e_r_deg).mean : kNan);
      fig.Set(p + "registered_fraction",
              r.frames > 0 ? static_cast<double>(t.successes()) / r.frames : kNan);
    }
  });
  run("speed", [&] {
    // The paper's per-frame work (row alignment, SGBM, linear model, compensated coloured
    // cloud), as `bench reconstruct` times it; a clock figure, so it is kept apart.
    const Pair p = RenderPair(base, 0);
    const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal->linear);
    pipeline::SgbmOptions plain = sgbm;
    plain.refine = false;
    auto once = [&] {
      const cv::Mat gl = pipeline::ToGray8(p.left, "left");
      const cv::Mat d =
          pipeline::ComputeDisparity(gl, align.Apply(pipeline::ToGray8(p.right, "right")), plain);
      (void)pipeline::ReconstructCloud(cal->linear, d, p.left, true);
    };
    once();
    std::vector<double> t;
    for (int i = 0; i < c.speed_repeats; ++i) t.push_back(report::Seconds(once));
    timings["speed.reconstruct_fps"] = 1 / report::Median(t);
  });
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  timings["cell_s"] = seconds;
  nlohmann::json params = nlohmann::json::object();
  for (const auto& [k, v] : cell.params) params[k] = ParamValue(v);
  return {
      {"hash", cell.hash},
      {"index", cell.index},
      {"params", params},
      {"status", errors.empty() ? "ok" : "partial"},
      {"figures", fig.ToJson()},
      {"timings", timings},
      {"errors", errors},
      {"overrides",
       {{"scene", CellOverrides(c, cell, false)},
        {"sequence", c.Runs("registration") ? nlohmann::json(CellOverrides(c, cell, true))
                                            : nlohmann::json::array()}}},
      {"sgbm", {{"min_disparity", sgbm.min_disparity}, {"num_disparities", sgbm.num_disparities}}},
      {"threads", n}};
}

void ParseShard(const std::string& text, int* shard, int* shards) {
  const size_t slash = text.find('/');
  double i = 0, n = 0;
  if (slash == std::string::npos || !IsNumber(text.substr(0, slash), &i) ||
      !IsNumber(text.substr(slash + 1), &n) || i != std::floor(i) || n != std::floor(n) || n < 1 ||
      i < 0 || i >= n || n > 100000)
    throw InputError(fmt::format("--shard must be i/n with 0 <= i < n, got '{}'", text));
  *shard = static_cast<int>(i);
  *shards = static_cast<int>(n);
}

namespace {

struct Running {
  Cell cell;
  pid_t pid = 0;
  std::chrono::steady_clock::time_point start;
};

pid_t StartCell(const SweepOptions& o, const Cell& cell, int threads, const fs::path& log_file) {
  // The running binary itself (even if rebuilt or deleted since), and no allocation after fork.
  std::vector<std::string> args = {
      o.self.string(),    "sweep",  "cell",    "--config",  o.config.string(),      "--out",
      o.out_dir.string(), "--cell", cell.hash, "--threads", std::to_string(threads)};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t parent = getpid();
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    // A cell dies with the sweep: a killed sweep leaves no cell running on to race its restart.
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent) _exit(127);
    const int in = open("/dev/null", O_RDONLY);
    if (in >= 0) dup2(in, 0);
    const int fd = open(log_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      dup2(fd, 1);
      dup2(fd, 2);
    }
    execv("/proc/self/exe", argv.data());
    _exit(127);
  }
  return pid;
}

void WriteFailure(const fs::path& out, const Cell& cell, const std::string& error) {
  nlohmann::json params = nlohmann::json::object();
  for (const auto& [k, v] : cell.params) params[k] = ParamValue(v);
  io::WriteJsonAtomic(RecordPath(out, cell.hash), {{"hash", cell.hash},
                                                   {"index", cell.index},
                                                   {"params", params},
                                                   {"status", "failed"},
                                                   {"figures", nlohmann::json::object()},
                                                   {"timings", nlohmann::json::object()},
                                                   {"errors", {{"cell", error}}}});
}

// An exclusive lock on the folder for this process's life (released by the kernel on any exit).
int LockFolder(const fs::path& out) {
  const fs::path lock = out / ".lock";
  // Close-on-exec: a cell or its gnuplot must not keep the lock of a killed sweep.
  const int fd = open(lock.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) throw InputError(fmt::format("cannot create '{}'", lock.string()));
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    if (errno == EWOULDBLOCK)
      throw InputError(fmt::format("another sweep is running in '{}'", out.string()));
    throw InputError(fmt::format("cannot lock '{}': {}", lock.string(), std::strerror(errno)));
  }
  return fd;
}

// What a cell leaves on disk, bytes, at most: depth_map keeps its rendered frame and three float
// maps (12 bytes a pixel against the frame's 52); registration its model clouds and frame 0's
// (1.9 MB measured at the default rig); every experiment a report, plots and a log (under 100 kB
// measured).
double CellBytes(const SweepConfig& c, const sim::Scene& scene) {
  constexpr double kPerExperiment = 1e6, kRegistrationClouds = 4e6, kFloatMapsOverFrame = 12.0 / 52;
  const size_t runs = c.experiments.empty() ? kExperiments.size() : c.experiments.size();
  double bytes = kPerExperiment * static_cast<double>(runs);
  if (c.Runs("depth_map")) bytes += (1 + kFloatMapsOverFrame) * sim::RenderFrameBytes(scene.rig);
  if (c.Runs("registration")) bytes += kRegistrationClouds;
  return bytes;
}

}  // namespace

int RunSweep(const SweepOptions& o, const Log& log) {
  if (o.jobs < 1 || o.jobs > 256)
    throw InputError(fmt::format("--jobs must be 1..256, got {}", o.jobs));
  if (o.threads < 0) throw InputError("--threads must be >= 0");
  const SweepConfig c = LoadSweepConfig(o.config);
  const std::vector<Cell> cells = ExpandCells(c);
  CheckCells(c, cells);
  // The cells still to run must fit on the output's disk: checked before anything is written.
  double bytes = 0;
  int to_run = 0;
  for (const Cell& cell : cells) {
    if (cell.index % o.shards != o.shard) continue;
    const nlohmann::json r = ReadRecord(RecordPath(o.out_dir, cell.hash));
    if (!r.is_null() && (r["status"] == "ok" || !o.retry_failed)) continue;
    bytes += CellBytes(c, LoadCellScene(c, cell, false));
    ++to_run;
  }
  io::CheckFreeDisk(o.out_dir, bytes, fmt::format("sweep: {} cells", to_run),
                    io::HumanBytes(bytes / std::max(to_run, 1)) + " a cell");
  io::CreateOutputFolder(o.out_dir);
  const int lock = LockFolder(o.out_dir);
  (void)lock;
  fs::create_directories(CellsDir(o.out_dir));
  fs::create_directories(o.out_dir / "logs");
  io::WriteJsonAtomic(o.out_dir / "sweep.json", Snapshot(c, cells));
  // What an interrupted run left half-written: never a record, so those cells run again.
  for (const fs::directory_entry& e : fs::directory_iterator(CellsDir(o.out_dir))) {
    const std::string name = e.path().filename().string();
    if (name.find(".partial") != std::string::npos || name.find(".tmp") != std::string::npos)
      fs::remove_all(e.path());
  }
  std::vector<Cell> todo;
  int done_before = 0, failed_before = 0, mine = 0;
  for (const Cell& cell : cells) {
    if (cell.index % o.shards != o.shard) continue;
    ++mine;
    const nlohmann::json r = ReadRecord(RecordPath(o.out_dir, cell.hash));
    if (!r.is_null() && (r["status"] == "ok" || !o.retry_failed)) {
      ++done_before;
      failed_before += r["status"] != "ok";
      continue;
    }
    // A retried cell's old record goes first: a rerun that dies must not leave it standing.
    if (!r.is_null()) fs::remove(RecordPath(o.out_dir, cell.hash));
    todo.push_back(cell);
  }
  const int cores = std::max(1u, std::thread::hardware_concurrency());
  const int threads = o.threads > 0 ? o.threads : std::max(1, cores / o.jobs);
  log(fmt::format(
      "sweep: {} cells{}, {} of them done ({} failed, {}), {} to run, {} at a time "
      "with {} thread(s) each",
      mine, o.shards > 1 ? fmt::format(" in shard {}/{}", o.shard, o.shards) : "", done_before,
      failed_before, o.retry_failed ? "retried" : "kept; --retry-failed reruns them", todo.size(),
      o.jobs, threads));
  g_interrupted = false;
  struct sigaction sa {};
  sa.sa_handler = OnSignal;
  sigemptyset(&sa.sa_mask);
  struct sigaction old_int {
  }, old_term{};
  sigaction(SIGINT, &sa, &old_int);
  sigaction(SIGTERM, &sa, &old_term);
  std::vector<Running> running;
  size_t next = 0;
  int finished = 0, failed = 0;
  double busy_s = 0;
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
  };
  auto eta = [&] {
    if (finished == 0) return std::string("?");
    const double per_cell = busy_s / finished;
    double left = 0;
    for (const Running& r : running) left += std::max(0.0, per_cell - elapsed(r.start));
    left += per_cell * static_cast<double>(todo.size() - next);
    return Duration(left / o.jobs);
  };
  auto bar = [&] {
    if (!o.progress_bar) return;
    const int total = static_cast<int>(todo.size());
    const int width = 30, filled = total ? width * finished / total : width;
    std::fprintf(stderr, "\r[%s%s] %d/%d cells, %zu running, %s elapsed, %s left   ",
                 std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(),
                 finished, total, running.size(), Duration(elapsed(t0)).c_str(), eta().c_str());
    std::fflush(stderr);
  };
  while ((next < todo.size() || !running.empty()) && !g_interrupted) {
    while (running.size() < static_cast<size_t>(o.jobs) && next < todo.size()) {
      const Cell& cell = todo[next++];
      running.push_back({cell,
                         StartCell(o, cell, threads, o.out_dir / "logs" / (cell.hash + ".log")),
                         std::chrono::steady_clock::now()});
    }
    int status = 0;
    const pid_t pid = waitpid(-1, &status, WNOHANG);
    if (pid <= 0) {
      bar();
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      continue;
    }
    const auto it = std::find_if(running.begin(), running.end(),
                                 [&](const Running& r) { return r.pid == pid; });
    if (it == running.end()) continue;
    const Running r = *it;
    running.erase(it);
    const bool signalled = WIFSIGNALED(status);
    const int sig = signalled ? WTERMSIG(status) : 0;
    if (signalled && (sig == SIGINT || sig == SIGTERM)) {
      g_interrupted = true;  // Ctrl-C reached the cells first: an interruption, not a failure
      break;
    }
    const fs::path log_file = o.out_dir / "logs" / (r.cell.hash + ".log");
    nlohmann::json rec = ReadRecord(RecordPath(o.out_dir, r.cell.hash));
    if (rec.is_null() && !signalled && (WEXITSTATUS(status) == 127 || WEXITSTATUS(status) == 2)) {
      // The cell could not start (the program is gone, the config changed): no failure to keep.
      for (const Running& other : running) kill(other.pid, SIGTERM);
      for (const Running& other : running) waitpid(other.pid, nullptr, 0);
      sigaction(SIGINT, &old_int, nullptr);
      sigaction(SIGTERM, &old_term, nullptr);
      throw InputError(fmt::format("sweep stopped: {} did not start: {}", CellLabel(r.cell),
                                   OneLine(LastLine(log_file))));
    }
    if (rec.is_null()) {
      const std::string why =
          signalled
              ? fmt::format("killed by signal {}{}", sig, sig == SIGKILL ? " (out of memory?)" : "")
              : fmt::format("exited with status {}: {}", WEXITSTATUS(status),
                            OneLine(LastLine(log_file)));
      WriteFailure(o.out_dir, r.cell, why);
      rec = ReadRecord(RecordPath(o.out_dir, r.cell.hash));
    }
    ++finished;
    busy_s += elapsed(r.start);
    const std::string st = rec["status"].get<std::string>();
    if (st != "ok") ++failed;
    if (o.progress_bar) std::fprintf(stderr, "\r%*s\r", 100, "");
    std::string why;
    if (st != "ok")
      for (const auto& [k, v] : rec["errors"].items())
        why += fmt::format("; {}: {}", k, v.get<std::string>());
    log(fmt::format("sweep: {} {} in {:.1f} s ({}/{}, {} left){}", CellLabel(r.cell), st,
                    elapsed(r.start), finished, todo.size(), eta(), why));
  }
  if (g_interrupted) {
    for (const Running& r : running) kill(r.pid, SIGTERM);
    for (const Running& r : running) waitpid(r.pid, nullptr, 0);
    sigaction(SIGINT, &old_int, nullptr);
    sigaction(SIGTERM, &old_term, nullptr);
    if (o.progress_bar) std::fprintf(stderr, "\n");
    throw InputError(fmt::format(
        "sweep interrupted: {} cells finished in this run; the same command runs the {} left",
        finished, todo.size() - finished));
  }
  sigaction(SIGINT, &old_int, nullptr);
  sigaction(SIGTERM, &old_term, nullptr);
  if (o.progress_bar) std::fprintf(stderr, "\n");
  log(fmt::format("sweep: {} cells run in {} ({:.2f} cells/min), {} failed; {} of {} in '{}'",
                  finished, Duration(elapsed(t0)),
                  finished > 0 ? finished / (elapsed(t0) / 60) : 0.0, failed,
                  done_before + finished, mine, o.out_dir.string()));
  return failed + failed_before;
}

int RunCellCommand(const fs::path& config, const fs::path& out, const std::string& hash,
                   int threads, const Log& log) {
  const SweepConfig c = LoadSweepConfig(config);
  const std::vector<Cell> cells = ExpandCells(c);
  const auto it =
      std::find_if(cells.begin(), cells.end(), [&](const Cell& x) { return x.hash == hash; });
  if (it == cells.end())
    throw InputError(fmt::format("cell {} is not in '{}' (was it edited during the sweep?)", hash,
                                 config.string()));
  const fs::path final_dir = CellsDir(out) / hash;
  const fs::path tmp = CellsDir(out) / fmt::format("{}.partial.{}", hash, getpid());
  fs::remove_all(tmp);
  nlohmann::json rec;
  try {
    rec = RunCell(c, *it, tmp, threads, log);
  } catch (const std::exception& e) {
    fs::remove_all(tmp);
    WriteFailure(out, *it, OneLine(e.what(), tmp));
    log(fmt::format("cell {} failed: {}", it->index, OneLine(e.what(), tmp)));
    return 1;
  }
  fs::remove_all(final_dir);
  fs::rename(tmp, final_dir);
  io::WriteJsonAtomic(RecordPath(out, hash), rec);  // last: a record means the cell is whole
  return 0;
}

Collected CollectSweep(const std::vector<fs::path>& dirs, bool with_timings) {
  if (dirs.empty()) throw InputError("sweep merge needs at least one sweep folder");
  nlohmann::json snapshot;
  for (const fs::path& d : dirs) {
    const fs::path f = d / "sweep.json";
    if (!io::IsFile(f))
      throw InputError(fmt::format("'{}' is not a sweep folder (no sweep.json)", d.string()));
    nlohmann::json s;
    try {
      s = nlohmann::json::parse(io::ReadFile(f));
    } catch (const std::exception& e) {
      throw InputError(fmt::format("{}: not JSON: {}", f.string(), OneLine(e.what())));
    }
    // What merge and report read, of its type: a damaged file is an error, not a crash.
    auto array = [&](const char* k) { return s.is_object() && s.contains(k) && s[k].is_array(); };
    bool ok = array("cells") && array("axes") && array("random") && array("requirements") &&
              s.contains("best") && s["best"].is_object();
    if (ok) {
      for (const nlohmann::json& cell : s["cells"])
        ok = ok && cell.is_object() && cell.contains("hash") && cell["hash"].is_string() &&
             cell.contains("index") && cell["index"].is_number_integer() &&
             cell.contains("params") && cell["params"].is_object();
      for (const nlohmann::json& a : s["axes"])
        ok = ok && a.is_object() && a.contains("key") && a["key"].is_string() &&
             a.contains("values") && a["values"].is_array();
      for (const nlohmann::json& a : s["axes"])
        for (const nlohmann::json& v : ok ? a["values"] : nlohmann::json::array())
          ok = ok && v.is_string();
      for (const nlohmann::json& a : s["random"])
        ok = ok && a.is_object() && a.contains("key") && a["key"].is_string();
      for (const nlohmann::json& q : s["requirements"])
        ok = ok && q.is_object() && q.contains("metric") && q["metric"].is_string() &&
             (!q.contains("name") || q["name"].is_string()) &&
             (!q.contains("min") || q["min"].is_number()) &&
             (!q.contains("max") || q["max"].is_number());
    }
    if (!ok)
      throw InputError(fmt::format("{}: not a sweep.json written by mscs-twin sweep", f.string()));
    if (snapshot.is_null()) {
      snapshot = s;
    } else if (s["cells"] != snapshot["cells"]) {
      throw InputError(
          fmt::format("'{}' is a shard of another sweep than '{}' (their cells differ)", d.string(),
                      dirs[0].string()));
    }
  }
  std::vector<nlohmann::json> rows;
  std::vector<fs::path> from;
  int missing = 0;
  for (const nlohmann::json& cell : snapshot.at("cells")) {
    const std::string hash = cell["hash"];
    nlohmann::json best;
    fs::path best_dir;
    for (const fs::path& d : dirs) {
      const nlohmann::json r = ReadRecord(RecordPath(d, hash));
      if (r.is_null()) continue;
      if (best.is_null() || (best["status"] != "ok" && r["status"] == "ok")) {
        best = r;
        best_dir = d;
      }
    }
    if (best.is_null()) {
      ++missing;
      best = {{"hash", hash},
              {"index", cell["index"]},
              {"params", cell["params"]},
              {"status", "missing"},
              {"figures", nlohmann::json::object()},
              {"timings", nlohmann::json::object()},
              {"errors", nlohmann::json::object()}};
    }
    if (!with_timings) best.erase("timings");
    best.erase("threads");
    rows.push_back(best);
    from.push_back(best_dir);
  }
  return {snapshot, rows, from, missing};
}

int MergeSweep(const std::vector<fs::path>& dirs, const fs::path& out, bool with_timings,
               const Log& log) {
  Collected all = CollectSweep(dirs, with_timings);
  nlohmann::json& snapshot = all.snapshot;
  const std::vector<nlohmann::json>& rows = all.rows;
  const std::vector<fs::path>& from = all.from;
  io::CreateOutputFolder(out);
  // The merged folder is itself a sweep folder: the records and the cells' plots come along.
  fs::create_directories(CellsDir(out));
  for (size_t i = 0; i < rows.size(); ++i) {
    if (from[i].empty() || fs::equivalent(from[i], out)) continue;
    const std::string hash = rows[i]["hash"];
    const fs::path src = CellsDir(from[i]) / hash, dst = CellsDir(out) / hash;
    fs::remove_all(dst);  // plots first, the record last: a record means a whole cell here too
    if (fs::is_directory(src)) fs::copy(src, dst, fs::copy_options::recursive);
    io::WriteFileAtomic(RecordPath(out, hash), io::ReadFile(RecordPath(from[i], hash)));
  }
  if (dirs.size() > 1 || !fs::equivalent(dirs[0], out))
    io::WriteJsonAtomic(out / "sweep.json", snapshot);
  // Columns: the cell, its parameters in config order, its status, every figure, the clock's.
  std::vector<std::string> param_keys;
  for (const nlohmann::json& a : snapshot["axes"]) param_keys.push_back(a["key"]);
  for (const nlohmann::json& a : snapshot["random"])
    if (std::find(param_keys.begin(), param_keys.end(), a["key"]) == param_keys.end())
      param_keys.push_back(a["key"]);
  std::vector<std::string> header = {"cell", "index"};
  header.insert(header.end(), param_keys.begin(), param_keys.end());
  header.push_back("status");
  for (const std::string& f : FigureNames()) header.push_back(f);
  if (with_timings)
    for (const std::string& f : TimingNames()) header.push_back(f);
  header.push_back("error");
  auto num = [](const nlohmann::json& v) -> std::string {
    if (v.is_number()) return fmt::format("{:.10g}", v.get<double>());
    if (v.is_boolean()) return v.get<bool>() ? "true" : "false";
    if (v.is_string()) return v.get<std::string>();
    return "";
  };
  std::vector<std::vector<std::string>> table;
  for (const nlohmann::json& r : rows) {
    std::vector<std::string> row = {r["hash"], std::to_string(r["index"].get<int>())};
    for (const std::string& k : param_keys)
      row.push_back(r["params"].contains(k) ? num(r["params"][k]) : "");
    row.push_back(r["status"]);
    for (const std::string& f : FigureNames())
      row.push_back(r["figures"].contains(f) ? num(r["figures"][f]) : "");
    if (with_timings)
      for (const std::string& f : TimingNames())
        row.push_back(r["timings"].contains(f) ? num(r["timings"][f]) : "");
    std::string err;
    for (const auto& [k, v] : r["errors"].items())
      err += (err.empty() ? "" : "; ") + k + ": " + v.get<std::string>();
    row.push_back(err);
    table.push_back(row);
  }
  report::WriteCsv(out / "results.csv", header, table);
  snapshot.erase("cells");
  io::WriteJsonAtomic(out / "results.json", {{"sweep", snapshot}, {"cells", rows}});
  log(
      fmt::format("merge: {} cells ({} missing) from {} folder(s) into {}/results.csv and "
                  "results.json",
                  rows.size(), all.missing, dirs.size(), out.string()));
  return static_cast<int>(rows.size());
}

}  // namespace twin::validation::sweep
