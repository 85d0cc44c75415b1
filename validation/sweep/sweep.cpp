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
#include "validation/sweep/sweep_internal.hpp"

namespace twin::validation::sweep {
namespace fs = std::filesystem;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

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
double CellBytes(const SweepConfig& c, const sim::RigOptions& rig) {
  constexpr double kPerExperiment = 1e6, kRegistrationClouds = 4e6, kFloatMapsOverFrame = 12.0 / 52;
  const size_t runs = c.experiments.empty() ? kExperiments.size() : c.experiments.size();
  double bytes = kPerExperiment * static_cast<double>(runs);
  if (c.Runs("depth_map")) bytes += (1 + kFloatMapsOverFrame) * sim::RenderFrameBytes(rig);
  if (c.Runs("registration")) bytes += kRegistrationClouds;
  return bytes;
}

}  // namespace

bool CellDoneIn(const fs::path& out_dir, const Cell& cell) {
  const nlohmann::json r = ReadRecord(RecordPath(out_dir, cell.hash));
  return !r.is_null() && r["status"] == "ok";
}

void CheckSweepDisk(const SweepConfig& c, const std::vector<Cell>& todo, const fs::path& out_dir) {
  // The rig is all the estimate needs: each cell's scene head (CheckCells has read every scene
  // in full already).
  const std::string base = SceneText(c.scene, false);
  double bytes = 0;
  for (const Cell& cell : todo)
    bytes +=
        CellBytes(c, sim::ParseSceneHead(base, CellLabel(cell), CellOverrides(c, cell, false)).rig);
  io::CheckFreeDisk(out_dir, bytes, fmt::format("sweep: {} cells", todo.size()),
                    io::HumanBytes(bytes / std::max<double>(todo.size(), 1)) + " a cell");
}

namespace {

// This shard's cells still to run, and what earlier runs left of the others.
struct ShardTodo {
  std::vector<Cell> todo;
  std::vector<fs::path> retried;  // their old records, removed once the run starts
  int done_before = 0, failed_before = 0, mine = 0;
};

// This shard's cells still to run (records of an earlier run kept), read before anything is
// written.
ShardTodo FindTodo(const SweepOptions& o, const std::vector<Cell>& cells) {
  ShardTodo t;
  for (const Cell& cell : cells) {
    if (cell.index % o.shards != o.shard) continue;
    ++t.mine;
    const nlohmann::json r = ReadRecord(RecordPath(o.out_dir, cell.hash));
    if (!r.is_null() && (r["status"] == "ok" || !o.retry_failed)) {
      ++t.done_before;
      t.failed_before += r["status"] != "ok";
      continue;
    }
    if (!r.is_null()) t.retried.push_back(RecordPath(o.out_dir, cell.hash));
    t.todo.push_back(cell);
  }
  return t;
}

// Creates and locks the output folder, writes sweep.json, and clears what an earlier run left
// half-written and the retried cells' records.
void PrepareOutFolder(const SweepOptions& o, const SweepConfig& c, const std::vector<Cell>& cells,
                      const std::vector<fs::path>& retried) {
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
  // A retried cell's old record goes first: a rerun that dies must not leave it standing.
  for (const fs::path& r : retried) fs::remove(r);
}

double Elapsed(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

// The cells running as child processes, and the run's counts.
struct Pool {
  const SweepOptions& o;
  const std::vector<Cell>& todo;
  const int threads;
  std::vector<Running> running{};
  size_t next = 0;
  int finished = 0, failed = 0;
  double busy_s = 0;
  std::chrono::steady_clock::time_point t0{};
  struct sigaction old_int {
  }, old_term{};
};

void InstallSignals(Pool& p) {
  struct sigaction sa {};
  sa.sa_handler = OnSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, &p.old_int);
  sigaction(SIGTERM, &sa, &p.old_term);
}

void RestoreSignals(const Pool& p) {
  sigaction(SIGINT, &p.old_int, nullptr);
  sigaction(SIGTERM, &p.old_term, nullptr);
}

// Ends the cells still running and restores the signal handlers.
void StopRunning(const Pool& p) {
  for (const Running& r : p.running) kill(r.pid, SIGTERM);
  for (const Running& r : p.running) waitpid(r.pid, nullptr, 0);
  RestoreSignals(p);
}

std::string Eta(const Pool& p) {
  if (p.finished == 0) return std::string("?");
  const double per_cell = p.busy_s / p.finished;
  double left = 0;
  for (const Running& r : p.running) left += std::max(0.0, per_cell - Elapsed(r.start));
  left += per_cell * static_cast<double>(p.todo.size() - p.next);
  return Duration(left / p.o.jobs);
}

void Bar(const Pool& p) {
  if (!p.o.progress_bar) return;
  const int total = static_cast<int>(p.todo.size());
  const int width = 30, filled = total ? width * p.finished / total : width;
  std::fprintf(stderr, "\r[%s%s] %d/%d cells, %zu running, %s elapsed, %s left   ",
               std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(),
               p.finished, total, p.running.size(), Duration(Elapsed(p.t0)).c_str(),
               Eta(p).c_str());
  std::fflush(stderr);
}

// A cell that ended: an interruption, a cell that could not start (throws), or a record (written
// here as a failure when the cell left none), logged.
void FinishCell(Pool& p, const Running& r, int status, const Log& log) {
  const SweepOptions& o = p.o;
  const bool signalled = WIFSIGNALED(status);
  const int sig = signalled ? WTERMSIG(status) : 0;
  if (signalled && (sig == SIGINT || sig == SIGTERM)) {
    g_interrupted = true;  // Ctrl-C reached the cells first: an interruption, not a failure
    return;
  }
  const fs::path log_file = o.out_dir / "logs" / (r.cell.hash + ".log");
  nlohmann::json rec = ReadRecord(RecordPath(o.out_dir, r.cell.hash));
  if (rec.is_null() && !signalled && (WEXITSTATUS(status) == 127 || WEXITSTATUS(status) == 2)) {
    // The cell could not start (the program is gone, the config changed): no failure to keep.
    StopRunning(p);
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
  ++p.finished;
  p.busy_s += Elapsed(r.start);
  const std::string st = rec["status"].get<std::string>();
  if (st != "ok") ++p.failed;
  if (o.progress_bar) std::fprintf(stderr, "\r%*s\r", 100, "");
  std::string why;
  if (st != "ok")
    for (const auto& [k, v] : rec["errors"].items())
      why += fmt::format("; {}: {}", k, v.get<std::string>());
  log(fmt::format("sweep: {} {} in {:.1f} s ({}/{}, {} left){}", CellLabel(r.cell), st,
                  Elapsed(r.start), p.finished, p.todo.size(), Eta(p), why));
}

// Runs the cells, o.jobs at a time, until all have finished or the run is interrupted.
void RunPool(Pool& p, const Log& log) {
  const SweepOptions& o = p.o;
  while ((p.next < p.todo.size() || !p.running.empty()) && !g_interrupted) {
    while (p.running.size() < static_cast<size_t>(o.jobs) && p.next < p.todo.size()) {
      const Cell& cell = p.todo[p.next++];
      p.running.push_back({cell,
                           StartCell(o, cell, p.threads, o.out_dir / "logs" / (cell.hash + ".log")),
                           std::chrono::steady_clock::now()});
    }
    int status = 0;
    const pid_t pid = waitpid(-1, &status, WNOHANG);
    if (pid <= 0) {
      Bar(p);
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      continue;
    }
    const auto it = std::find_if(p.running.begin(), p.running.end(),
                                 [&](const Running& r) { return r.pid == pid; });
    if (it == p.running.end()) continue;
    const Running r = *it;
    p.running.erase(it);
    // An interruption sets g_interrupted, which ends the loop.
    FinishCell(p, r, status, log);
  }
}

}  // namespace

int RunSweep(const SweepOptions& o, const Log& log) {
  if (o.jobs < 1 || o.jobs > 256)
    throw InputError(fmt::format("--jobs must be 1..256, got {}", o.jobs));
  if (o.threads < 0) throw InputError("--threads must be >= 0");
  const SweepConfig c = LoadSweepConfig(o.config);
  const std::vector<Cell> cells = ExpandCells(c);
  CheckCells(c, cells);
  const ShardTodo t = FindTodo(o, cells);
  const std::vector<Cell>& todo = t.todo;
  CheckSweepDisk(c, todo, o.out_dir);
  PrepareOutFolder(o, c, cells, t.retried);
  const int cores = std::max(1u, std::thread::hardware_concurrency());
  const int threads = o.threads > 0 ? o.threads : std::max(1, cores / o.jobs);
  log(fmt::format(
      "sweep: {} cells{}, {} of them done ({} failed, {}), {} to run, {} at a time "
      "with {} thread(s) each",
      t.mine, o.shards > 1 ? fmt::format(" in shard {}/{}", o.shard, o.shards) : "", t.done_before,
      t.failed_before, o.retry_failed ? "retried" : "kept; --retry-failed reruns them", todo.size(),
      o.jobs, threads));
  Pool p{o, todo, threads};
  g_interrupted = false;
  InstallSignals(p);
  p.t0 = std::chrono::steady_clock::now();
  RunPool(p, log);
  if (g_interrupted) {
    StopRunning(p);
    if (o.progress_bar) std::fprintf(stderr, "\n");
    throw InputError(fmt::format(
        "sweep interrupted: {} cells finished in this run; the same command runs the {} left",
        p.finished, todo.size() - p.finished));
  }
  RestoreSignals(p);
  if (o.progress_bar) std::fprintf(stderr, "\n");
  log(fmt::format("sweep: {} cells run in {} ({:.2f} cells/min), {} failed; {} of {} in '{}'",
                  p.finished, Duration(Elapsed(p.t0)),
                  p.finished > 0 ? p.finished / (Elapsed(p.t0) / 60) : 0.0, p.failed,
                  t.done_before + p.finished, t.mine, o.out_dir.string()));
  return p.failed + t.failed_before;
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
