// Sweep files: reading one strictly, the cells of its grid and random draws, each cell's
// scene overrides and their checks.
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <map>
#include <random>
#include <set>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/presets.hpp"
#include "sim/params.hpp"
#include "sim/rig.hpp"
#include "sim/scene.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/hash.hpp"
#include "validation/sweep/figures.hpp"
#include "validation/sweep/sweep.hpp"
#include "validation/sweep/sweep_internal.hpp"

namespace twin::validation::sweep {
namespace fs = std::filesystem;
namespace {

// Bumped when a cell's figures change meaning, so that old records are not reused.
constexpr int kCellVersion = 4;

fs::path Resolve(const fs::path& base, const fs::path& p) { return p.is_relative() ? base / p : p; }

std::string Assignment(const std::string& key, const std::string& value) {
  return key + "=" + value;
}

}  // namespace

const std::vector<std::string> kExperiments = {"step_height", "resolution", "depth_map",
                                               "registration", "speed"};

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

}  // namespace twin::validation::sweep
