#include "validation/ci/ci_runner.hpp"

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/frame_io.hpp"
#include "sim/params.hpp"
#include "sim/renderer.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/hash.hpp"
#include "validation/scene_args.hpp"
#include "validation/score/score_files.hpp"
#include "validation/specimens/skull_files.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

fs::path Resolve(const fs::path& base, const fs::path& p) { return p.is_relative() ? base / p : p; }

std::string Substitute(std::string s, const std::map<std::string, std::string>& vars) {
  std::string out;
  for (size_t i = 0; i < s.size();) {
    if (s[i] == '{') {
      const size_t j = s.find('}', i);
      if (j != std::string::npos) {
        const auto it = vars.find(s.substr(i + 1, j - i - 1));
        if (it != vars.end()) {
          out += it->second;
          i = j + 1;
          continue;
        }
      }
    }
    out += s[i++];
  }
  return out;
}

// Runs `command` with /bin/sh in its own process group, stdout and stderr to `log_file`; kills
// the group after `timeout_s`. Returns the exit status, or -1 on timeout.
int RunShell(const std::string& command, const fs::path& log_file, double timeout_s) {
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    setpgid(0, 0);
    const int in = open("/dev/null", O_RDONLY);  // a command that reads stdin must not hang
    if (in >= 0) {
      dup2(in, 0);
      close(in);
    }
    const int fd = open(log_file.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    if (fd >= 0) {
      dup2(fd, 1);
      dup2(fd, 2);
      close(fd);
    }
    execl("/bin/sh", "sh", "-c", command.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  setpgid(pid, pid);
  const auto t0 = std::chrono::steady_clock::now();
  int status = 0;
  while (true) {
    const pid_t r = waitpid(pid, &status, WNOHANG);
    if (r == pid) break;
    if (r < 0 && errno != EINTR) {
      kill(-pid, SIGKILL);
      throw std::runtime_error(fmt::format("waitpid failed ({})", std::strerror(errno)));
    }
    if (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() > timeout_s) {
      kill(-pid, SIGKILL);
      while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
      }
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  kill(-pid, SIGKILL);  // what the command left running in the background goes with it
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  return 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
}

// A dotted path into a score's JSON (disparity.bad_1.of_all); NaN when absent or null.
double Lookup(const nlohmann::json& j, const std::string& path) {
  const nlohmann::json* node = &j;
  size_t start = 0;
  while (start <= path.size()) {
    const size_t dot = path.find('.', start);
    const std::string key = path.substr(start, dot == std::string::npos ? dot : dot - start);
    if (!node->is_object() || !node->contains(key)) return kNan;
    node = &(*node)[key];
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  return node->is_number() ? node->get<double>() : kNan;
}

// Invalid UTF-8 (a path or a parser's message quoting raw bytes) becomes '?', so the report stays
// well-formed under its UTF-8 declaration.
std::string ValidUtf8(const std::string& s) {
  std::string out;
  for (size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    const size_t n = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
    bool ok = n > 0 && i + n <= s.size() && !(n == 2 && c < 0xc2);
    for (size_t k = 1; ok && k < n; ++k) ok = (static_cast<unsigned char>(s[i + k]) >> 6) == 2;
    if (ok) {
      out.append(s, i, n);
      i += n;
    } else {
      out += '?';
      ++i;
    }
  }
  return out;
}

std::string XmlEscape(const std::string& text) {
  std::string out;
  for (char c : ValidUtf8(text)) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&apos;";
        break;
      default:
        // XML 1.0 allows no control characters other than tab, newline and return.
        if (static_cast<unsigned char>(c) >= 0x20 || c == '\t' || c == '\n' || c == '\r') out += c;
    }
  }
  return out;
}

std::string Bound(const CiThreshold& t) {
  if (t.min && t.max) return fmt::format("in [{}, {}]", *t.min, *t.max);
  if (t.min) return fmt::format(">= {}", *t.min);
  return fmt::format("<= {}", *t.max);
}

// The rendered frames (and calibration, model) of a scenario: built once per scene hash.
struct Rendered {
  fs::path dir, sequence, calib, calib_pinhole, model;
};

void FillCache(const CiScenario& s, const fs::path& tmp, bool calibrate);

Rendered RenderScenario(const CiScenario& s, const fs::path& cache, bool calibrate,
                        const Log& log) {
  // The scene text (the built-in one's too), its variants, and this program: another build may
  // render differently. Files a scene names (meshes, CT volumes, skull folders) are not hashed:
  // their paths are, and `--cache` with a fresh folder renders anew.
  std::string key = s.scene.empty() ? std::string(sim::DefaultSceneText()) : io::ReadFile(s.scene);
  for (const std::string& o : s.overrides) key += "\n--set " + o;
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  const auto exe_size = ec ? 0 : fs::file_size(self, ec);
  const auto exe_time = ec ? 0 : fs::last_write_time(self, ec).time_since_epoch().count();
  key += fmt::format("\nframes {}\nskull {} {}\ncalibrate {}\nprogram {} {}\nformat 1", s.frames,
                     s.skull_seed ? fmt::format("{}", *s.skull_seed) : "none",
                     s.skull_folder.string(), calibrate, exe_size, exe_time);
  const std::string hash = fmt::format("{:016x}", Fnv1a(key));
  Rendered r;
  r.dir = cache / hash;
  r.sequence = r.dir / "frames";
  r.calib = r.dir / "calib_linear.yaml";
  r.calib_pinhole = r.dir / "calib_pinhole.yaml";
  r.model = s.skull_seed ? r.dir / "model" : s.skull_folder;
  if (fs::is_regular_file(r.dir / "complete.json")) {
    log(fmt::format("ci: {}: frames from the cache ({})", s.name, r.dir.string()));
    return r;
  }
  const fs::path tmp = cache / fmt::format(".{}.partial.{}", hash, static_cast<long>(getpid()));
  fs::remove_all(tmp);
  fs::create_directories(tmp / "frames");
  try {
    FillCache(s, tmp, calibrate);
  } catch (...) {
    fs::remove_all(tmp, ec);
    throw;
  }
  // Another runner may have filled the same entry meanwhile: then its frames are used.
  fs::rename(tmp, r.dir, ec);
  if (ec) {
    fs::remove_all(tmp);
    if (!fs::is_regular_file(r.dir / "complete.json"))
      throw std::runtime_error(fmt::format("cannot fill the cache entry {}", r.dir.string()));
  }
  log(fmt::format("ci: {}: rendered {} frame(s) into the cache ({})", s.name, s.frames,
                  r.dir.string()));
  return r;
}

void FillCache(const CiScenario& s, const fs::path& tmp, bool calibrate) {
  SceneArgs args;
  if (!s.scene.empty()) args.scene = s.scene;
  args.overrides = s.overrides;
  const sim::Scene scene = LoadSceneArgs(args);
  auto renderer = sim::MakeRenderer(scene);
  for (int i = 0; i < s.frames; ++i) {
    const fs::path d = tmp / "frames" / fmt::format("frame_{:04d}", i);
    fs::create_directory(d);
    sim::WriteFrame(d, scene, renderer->rig(), renderer->Render(i));
  }
  if (calibrate) Calibrate(scene, {}, tmp, Pinhole::kBoardsAndStage, [](const std::string&) {});
  if (s.skull_seed) {
    SkullArgs k;
    k.seed = *s.skull_seed;
    k.out_dir = tmp / "model";
    RunSkull(k, [](const std::string&) {});
  }
  io::WriteJsonAtomic(tmp / "complete.json", {{"frames", s.frames}, {"scenario", s.name}});
}

// A value as one shell word: single-quoted, with ' as '\''.
std::string ShellQuote(const std::string& v) {
  std::string q = "'";
  for (char c : v) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

// The placeholders' values, absolute; `quoted` for a shell command line ({out}/x.tiff stays one
// word: '/abs/out'/x.tiff).
std::map<std::string, std::string> Vars(const Rendered& r, const fs::path& out, int i,
                                        const fs::path& suite_dir, bool quoted) {
  const fs::path f = fs::absolute(r.sequence / fmt::format("frame_{:04d}", i));
  std::error_code ec;
  fs::path self = fs::read_symlink("/proc/self/exe", ec);
  auto abs = [](const fs::path& p) { return p.empty() ? std::string() : fs::absolute(p).string(); };
  std::map<std::string, std::string> v = {
      {"left", (f / "left.png").string()},
      {"right", (f / "right.png").string()},
      {"labels", (f / "labels_left.png").string()},
      {"frame", f.string()},
      {"calib", abs(r.calib)},
      {"calib_pinhole", abs(r.calib_pinhole)},
      {"model", abs(r.model)},
      {"sequence", abs(r.sequence)},
      {"out", abs(out)},
      {"suite_dir", abs(suite_dir)},
      {"mscs_twin", ec ? std::string("mscs-twin") : self.string()}};
  if (quoted) {
    for (auto& [k, value] : v) value = ShellQuote(value);
  }
  v["index"] = fmt::format("{}", i);
  return v;
}

// Runs the scenario's command(s) and score; returns the score's JSON. Throws std::runtime_error
// (or InputError) with the reason when a command or the score fails.
nlohmann::json RunScenario(const CiScenario& s, const Rendered& r, const fs::path& out,
                           const fs::path& suite_dir, const Log& log) {
  const fs::path log_file = out / "command.log";
  const int runs = s.per_frame ? s.frames : 1;
  std::vector<fs::path> estimates;
  std::vector<bool> run_ok;
  int failed_runs = 0;
  std::string last_failure;
  for (int i = 0; i < runs; ++i) {
    const fs::path o = s.per_frame ? out / fmt::format("frame_{:04d}", i) : out;
    fs::create_directories(o);
    const int index = s.per_frame ? i : s.frame;
    const std::string cmd = Substitute(s.command, Vars(r, o, index, suite_dir, true));
    io::WriteFileAtomic(o / "command.sh", cmd + "\n");
    const int rc = RunShell(cmd, log_file, s.timeout_s);
    if (rc != 0) {
      ++failed_runs;
      last_failure = rc < 0 ? fmt::format("timed out after {} s", s.timeout_s)
                            : fmt::format("exited with status {}", rc);
      if (!s.per_frame || s.score != "registration")
        throw std::runtime_error(
            fmt::format("the command {} (log: {})", last_failure, log_file.string()));
    }
    run_ok.push_back(rc == 0);
    estimates.push_back(Substitute(s.estimate, Vars(r, o, index, suite_dir, false)));
  }
  if (s.per_frame && failed_runs > 0)
    log(fmt::format("ci: {}: {} of {} runs failed ({})", s.name, failed_runs, runs, last_failure));
  const Log quiet = [&](const std::string& line) { log("ci: " + s.name + ": " + line); };
  if (s.score == "registration") {
    nlohmann::json list = nlohmann::json::array();
    for (int i = 0; i < runs; ++i) {
      nlohmann::json e = {{"frame", s.per_frame ? i : s.frame}, {"target_from_source", nullptr}};
      if (run_ok[i] && fs::is_regular_file(estimates[i])) {  // a failed run's pose is not used
        const nlohmann::json j = io::ReadJson(estimates[i]);
        if (j.contains("poses")) {
          list = j["poses"];  // one file for the whole sequence
          break;
        }
        if (j.value("success", true) && j.contains("target_from_source"))
          e["target_from_source"] = j["target_from_source"];
      }
      list.push_back(e);
    }
    io::WriteJsonAtomic(out / "poses.json", {{"poses", list}});
    ScoreRegistrationArgs a;
    a.sequence = r.sequence;
    a.estimates = out / "poses.json";
    a.model_dir = r.model;
    a.frame_of = s.frame_of.empty() ? "cam_left" : s.frame_of;
    if (a.frame_of != "cam_left") a.calib = r.calib;
    a.json = out / "score.json";
    return RunScoreRegistration(a, quiet);
  }
  ScoreImageArgs a;
  a.frame = r.sequence / fmt::format("frame_{:04d}", s.frame);
  a.estimate = estimates[s.per_frame ? s.frame : 0];
  a.json = out / "score.json";
  a.sign = s.sign;
  if (!s.frame_of.empty()) a.frame_of = s.frame_of;
  a.offset = s.offset;
  a.scale = s.scale;
  if (!fs::exists(a.estimate))
    throw std::runtime_error(fmt::format("the command wrote no {}", a.estimate.string()));
  if (s.score == "disparity") return RunScoreDisparity(a, quiet);
  if (s.score == "depth") return RunScoreDepth(a, quiet);
  return RunScoreSegmentation(a, quiet);
}

}  // namespace

CiSuite LoadCiSuite(const fs::path& file) {
  if (!fs::is_regular_file(file))
    throw InputError(fmt::format("CI suite '{}' does not exist", file.string()));
  const sim::Params p(sim::ParseYaml(io::ReadFile(file), file.string()), file.string());
  const fs::path base = file.parent_path();
  CiSuite suite;
  suite.source = file.string();
  suite.cache_dir = Resolve(base, p.GetString("cache_dir", "ci_cache"));
  const double default_timeout = p.GetDouble("timeout_s", 600);
  p.CheckRange("timeout_s", default_timeout, 1, 86400);
  std::set<std::string> names;
  for (const sim::Params& q : p.List("scenarios")) {
    CiScenario s;
    s.name = q.RequireString("name");
    if (s.name.empty() || s.name[0] == '.' ||
        s.name.find_first_not_of(
            "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.") !=
            std::string::npos)
      q.Fail("name", "must be letters, digits, _ - and . not first (it names a folder)");
    if (!names.insert(s.name).second) q.Fail("name", "'" + s.name + "' is used twice");
    if (q.Has("scene")) {
      s.scene = Resolve(base, q.RequireString("scene"));
      if (!fs::is_regular_file(s.scene))
        q.Fail("scene", fmt::format("names '{}', which does not exist", s.scene.string()));
    }
    s.overrides = q.GetStrings("set");
    s.frames = q.GetInt("frames", 1);
    q.CheckRange("frames", s.frames, 1, 100000);
    if (q.Has("skull_seed")) {
      s.skull_seed = q.GetInt("skull_seed", 0);
      q.CheckRange("skull_seed", *s.skull_seed, 0, 2147483647);
    }
    if (q.Has("skull_folder")) s.skull_folder = Resolve(base, q.RequireString("skull_folder"));
    s.command = q.RequireString("command");
    s.per_frame = q.GetBool("per_frame", false);
    s.timeout_s = q.GetDouble("timeout_s", default_timeout);
    q.CheckRange("timeout_s", s.timeout_s, 1, 86400);
    const sim::Params sc = q.Child("score");
    s.score = sc.RequireString("type");
    if (s.score != "disparity" && s.score != "depth" && s.score != "registration" &&
        s.score != "segmentation")
      sc.Fail("type",
              "must be disparity, depth, registration or segmentation; got '" + s.score + "'");
    s.estimate = sc.RequireString("estimate");
    s.frame = sc.GetInt("frame", 0);
    sc.CheckRange("frame", s.frame, 0, s.frames - 1);
    s.sign = sc.GetString("sign", s.sign);
    s.frame_of = sc.GetString("frame_of", "");
    s.offset = sc.GetString("offset", "");
    s.scale = sc.GetDouble("scale", 0);
    for (const sim::Params& t : q.List("thresholds")) {
      CiThreshold th;
      th.metric = t.RequireString("metric");
      th.min = t.GetOptionalDouble("min");
      th.max = t.GetOptionalDouble("max");
      if (!th.min && !th.max) t.Fail("metric", "a threshold needs min or max");
      s.thresholds.push_back(th);
    }
    if (s.thresholds.empty()) q.Fail("thresholds", "a scenario needs at least one threshold");
    suite.scenarios.push_back(s);
  }
  if (suite.scenarios.empty()) p.Fail("scenarios", "the suite has no scenarios");
  p.CheckAllKeysUsed();
  return suite;
}

std::vector<CiCheck> RunCiSuite(const CiSuite& suite, const CiOptions& o, const Log& log) {
  if (o.out_dir.empty()) throw InputError("ci: --out is required");
  for (const std::string& n : o.only) {
    if (std::none_of(suite.scenarios.begin(), suite.scenarios.end(),
                     [&](const CiScenario& s) { return s.name == n; }))
      throw InputError(fmt::format("{}: no scenario '{}'", suite.source, n));
  }
  const fs::path cache = o.cache_dir.empty() ? suite.cache_dir : o.cache_dir;
  fs::create_directories(cache);
  fs::create_directories(o.out_dir);
  std::vector<CiCheck> checks;
  for (const CiScenario& s : suite.scenarios) {
    if (!o.only.empty() && std::find(o.only.begin(), o.only.end(), s.name) == o.only.end())
      continue;
    const auto t0 = std::chrono::steady_clock::now();
    const fs::path out = o.out_dir / s.name;
    fs::remove_all(out);
    fs::create_directories(out);
    nlohmann::json score;
    std::string error;
    try {
      const bool calibrate =
          s.command.find("{calib") != std::string::npos ||
          (s.score == "registration" && !s.frame_of.empty() && s.frame_of != "cam_left");
      if (s.score == "registration" && !s.skull_seed && s.skull_folder.empty())
        throw InputError("a registration scenario needs skull_seed or skull_folder");
      const Rendered r = RenderScenario(s, cache, calibrate, log);
      log(fmt::format("ci: {}: running the command{}", s.name,
                      s.per_frame ? fmt::format(" on {} frames", s.frames) : ""));
      score = RunScenario(s, r, out, fs::absolute(fs::path(suite.source)).parent_path(), log);
    } catch (const std::exception& e) {
      error = e.what();
      log(fmt::format("ci: {}: FAILED: {}", s.name, error));
    }
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    for (const CiThreshold& t : s.thresholds) {
      CiCheck c;
      c.scenario = s.name;
      c.metric = t.metric;
      c.min = t.min;
      c.max = t.max;
      c.seconds = seconds / s.thresholds.size();
      c.value = error.empty() ? Lookup(score, t.metric) : kNan;
      if (!error.empty()) {
        c.message = fmt::format("{}: {}: not measured: {}", s.name, t.metric, error);
      } else if (!std::isfinite(c.value)) {
        c.message = fmt::format("{}: {}: no such finite figure in the score ({})", s.name, t.metric,
                                (out / "score.json").string());
      } else {
        c.passed = (!t.min || c.value >= *t.min) && (!t.max || c.value <= *t.max);
        c.message = fmt::format("{}: {} = {:.6g}, threshold {}: {}", s.name, t.metric, c.value,
                                Bound(t), c.passed ? "passed" : "FAILED");
      }
      log("ci: " + c.message);
      checks.push_back(c);
    }
  }
  if (!o.junit.empty()) io::WriteFileAtomic(o.junit, JunitXml(checks, suite.source));
  if (!o.markdown.empty()) io::WriteFileAtomic(o.markdown, MarkdownSummary(checks, suite.source));
  return checks;
}

std::string JunitXml(const std::vector<CiCheck>& checks, const std::string& suite_name) {
  std::map<std::string, std::vector<const CiCheck*>> by;
  std::vector<std::string> order;
  for (const CiCheck& c : checks) {
    if (!by.count(c.scenario)) order.push_back(c.scenario);
    by[c.scenario].push_back(&c);
  }
  size_t failures = 0, errors = 0;
  double total = 0;
  for (const CiCheck& c : checks) {
    total += c.seconds;
    if (!c.passed) (std::isfinite(c.value) ? failures : errors)++;
  }
  std::string x = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  x += fmt::format(
      "<testsuites name=\"{}\" tests=\"{}\" failures=\"{}\" errors=\"{}\" time=\"{:.3f}\">\n",
      XmlEscape("mscs-twin ci " + suite_name), checks.size(), failures, errors, total);
  for (const std::string& name : order) {
    const auto& cs = by[name];
    size_t f = 0, e = 0;
    double t = 0;
    for (const CiCheck* c : cs) {
      t += c->seconds;
      if (!c->passed) (std::isfinite(c->value) ? f : e)++;
    }
    x += fmt::format(
        "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{}\" errors=\"{}\" time=\"{:.3f}\">\n",
        XmlEscape(name), cs.size(), f, e, t);
    for (const CiCheck* c : cs) {
      x += fmt::format("    <testcase classname=\"{}\" name=\"{}\" time=\"{:.3f}\"",
                       XmlEscape(name), XmlEscape(c->metric), c->seconds);
      if (c->passed) {
        x += fmt::format(">\n      <system-out>{}</system-out>\n    </testcase>\n",
                         XmlEscape(c->message));
      } else {
        const char* tag = std::isfinite(c->value) ? "failure" : "error";
        x +=
            fmt::format(">\n      <{} message=\"{}\" type=\"threshold\">{}</{}>\n    </testcase>\n",
                        tag, XmlEscape(c->message), XmlEscape(c->message), tag);
      }
    }
    x += "  </testsuite>\n";
  }
  x += "</testsuites>\n";
  return x;
}

std::string MarkdownSummary(const std::vector<CiCheck>& checks, const std::string& suite_name) {
  size_t passed = 0;
  for (const CiCheck& c : checks) passed += c.passed;
  std::string m = fmt::format("## mscs-twin ci: {}\n\n{} of {} checks passed.\n\n", suite_name,
                              passed, checks.size());
  m += "| scenario | metric | value | threshold | result |\n|---|---|---|---|---|\n";
  for (const CiCheck& c : checks) {
    CiThreshold t{c.metric, c.min, c.max};
    m += fmt::format("| {} | `{}` | {} | {} | {} |\n", c.scenario, c.metric,
                     std::isfinite(c.value) ? fmt::format("{:.6g}", c.value) : "n/a", Bound(t),
                     c.passed ? "pass" : (std::isfinite(c.value) ? "**FAIL**" : "**ERROR**"));
  }
  return m;
}

bool RunCiCommand(const std::filesystem::path& suite_file, CiOptions o, const Log& log,
                  const Log& print) {
  if (o.out_dir.empty()) o.out_dir = "out/ci";
  const CiSuite suite = LoadCiSuite(suite_file);
  const std::vector<CiCheck> checks = RunCiSuite(suite, o, log);
  size_t failed = 0;
  for (const CiCheck& c : checks) {
    if (!c.passed) {
      ++failed;
      print("FAIL " + c.message);
    }
  }
  print(fmt::format("ci: {} of {} checks passed ({})", checks.size() - failed, checks.size(),
                    suite.source));
  return failed == 0;
}

}  // namespace twin::validation
