#include "validation/report/report.hpp"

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

namespace twin::validation::report {
namespace fs = std::filesystem;
using nlohmann::json;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

Snapshot& SnapshotHook() {
  static Snapshot hook;
  return hook;
}

// Whether `mscs-twin view` has a layer to draw from the folder: its file names (view_scene.hpp;
// the register result under another name than register.json is left out, as no experiment writes
// one). A cheap check, so that folders without layers are not a failed snapshot.
bool HasViewerLayer(const fs::path& d) {
  for (const char* f :
       {"cloud.ply", "cloud_b.ply", "cloud_b_frame0.ply", "register.json", "truth.json"}) {
    if (fs::is_regular_file(d / f)) return true;
  }
  std::error_code ec;
  for (fs::directory_iterator it(d / "estimates", ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind("same_skull_", 0) == 0 && it->path().extension() == ".json") return true;
  }
  return false;
}

std::vector<fs::path> Pngs(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const fs::directory_entry& e : fs::directory_iterator(dir))
    if (e.is_regular_file() && e.path().extension() == ".png") out.push_back(e.path());
  std::sort(out.begin(), out.end());
  return out;
}

bool IsExperimentFolder(const fs::path& d) {
  return fs::is_regular_file(d / "result.json") || !Pngs(d).empty();
}

// Numeric leaves of an experiment's result, by key path; matrices and the calibration reports
// (their own files) are left out.
void Flatten(const json& j, const std::string& path,
             std::vector<std::pair<std::string, std::string>>* out) {
  if (path == "calibration" || path == "lm_to_camera" || path == "lm_to_camera_sheared") return;
  if (j.is_object()) {
    for (const auto& [k, v] : j.items()) Flatten(v, path.empty() ? k : path + "." + k, out);
  } else if (j.is_number_float()) {
    out->push_back({path, fmt::format("{:.6g}", j.get<double>())});
  } else if (j.is_number()) {
    out->push_back({path, std::to_string(j.get<long long>())});
  } else if (j.is_boolean()) {
    out->push_back({path, j.get<bool>() ? "yes" : "no"});
  } else if (j.is_string() && j.get<std::string>().size() < 80) {
    out->push_back({path, j.get<std::string>()});
  } else if (j.is_array() && !j.empty() && j.size() <= 8 &&
             std::all_of(j.begin(), j.end(), [](const json& v) { return v.is_number(); })) {
    std::string s;
    for (const json& v : j) s += (s.empty() ? "" : ", ") + fmt::format("{:.4g}", v.get<double>());
    out->push_back({path, s});
  }
}

std::string ExperimentSection(const fs::path& d, const std::string& title, const fs::path& out,
                              const std::string& sub, const Log& log) {
  std::string md = fmt::format("## {}\n\nFrom `{}`.\n\n", title, d.string());
  if (fs::is_regular_file(d / "result.json")) {
    std::vector<std::pair<std::string, std::string>> rows;
    json result;
    try {
      result = json::parse(io::ReadFile(d / "result.json"));
    } catch (const json::exception& e) {
      throw InputError(fmt::format("{}: not JSON: {}", (d / "result.json").string(), e.what()));
    }
    Flatten(result, "", &rows);
    if (!rows.empty()) {
      md += "| figure | value |\n|---|---|\n";
      for (const auto& [k, v] : rows) md += fmt::format("| `{}` | {} |\n", k, v);
      md += "\n";
    }
  }
  for (const fs::path& png : Pngs(d)) {
    const std::string name = CopyFigure(png, out / sub);
    md += fmt::format("![{}]({}/{})\n\n", png.stem().string(), sub, name);
  }
  if (SnapshotHook() && HasViewerLayer(d)) {
    // A failed snapshot costs the report one line, not the report.
    try {
      fs::create_directories(out / sub);
      const std::string caption = SnapshotHook()(d, out / sub / "view.png", log);
      md += fmt::format("The run in the viewer (`mscs-twin view`): {}.\n\n![view]({}/view.png)\n\n",
                        caption, sub);
    } catch (const std::exception& e) {
      std::string why = e.what();  // one line in report.md
      std::replace(why.begin(), why.end(), '\n', ' ');
      md += fmt::format("The viewer's snapshot could not be made: {}\n\n", why);
      log(fmt::format("report: {}: no view snapshot: {}", d.string(), why));
    }
  }
  return md;
}

void ExperimentReport(const fs::path& dir, const fs::path& out, const Log& log) {
  std::vector<std::pair<fs::path, std::string>> folders;
  if (IsExperimentFolder(dir)) folders.push_back({dir, dir.filename().string()});
  std::vector<fs::path> subs;
  for (const fs::directory_entry& e : fs::directory_iterator(dir))
    if (e.is_directory() && IsExperimentFolder(e.path())) subs.push_back(e.path());
  std::sort(subs.begin(), subs.end());
  for (const fs::path& s : subs) folders.push_back({s, s.filename().string()});
  if (folders.empty())
    throw InputError(fmt::format(
        "'{}' is neither a sweep folder (sweep.json) nor an experiment output (result.json, "
        "figures)",
        dir.string()));
  std::string md = fmt::format("# Report: {}\n\n", dir.string());
  for (size_t i = 0; i < folders.size(); ++i)
    md += ExperimentSection(folders[i].first, folders[i].second, out, fmt::format("figures_{}", i),
                            log);
  io::WriteFileAtomic(out / "report.md", md);
  log(fmt::format("report: {} section(s) in {}", folders.size(), (out / "report.md").string()));
}

}  // namespace

std::string Fmt(double v, int decimals) {
  return std::isfinite(v) ? fmt::format("{:.{}f}", v, decimals) : "–";
}

std::string CopyFigure(const fs::path& png, const fs::path& dir) {
  fs::create_directories(dir);
  for (const char* ext : {".png", ".dat", ".gp"}) {
    const fs::path src = fs::path(png).replace_extension(ext);
    if (fs::is_regular_file(src))
      fs::copy_file(src, dir / src.filename(), fs::copy_options::overwrite_existing);
  }
  return png.filename().string();
}

void SetSnapshot(Snapshot snapshot) { SnapshotHook() = std::move(snapshot); }

void WriteExperimentReport(const fs::path& dir, const fs::path& out, const Log& log) {
  if (!fs::is_directory(dir)) throw InputError(fmt::format("'{}' is not a folder", dir.string()));
  io::CreateOutputFolder(out);
  ExperimentReport(dir, out, log);
}

}  // namespace twin::validation::report
