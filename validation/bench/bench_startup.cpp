// The start-up benchmark: how long a command takes before it does any work (this program printing
// a command's help), against the bare cost of starting a process (/bin/true), and what libtorch
// adds to the commands that segment (a 64 x 64 image through `segment`), each a child process,
// the three interleaved.

#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/bench/bench.hpp"
#include "validation/report/stats.hpp"

extern char** environ;

namespace twin::validation {
namespace fs = std::filesystem;
using report::Median;

namespace {

// Wall time of one child process, stdout and stderr to /dev/null; throws when it fails.
double RunMs(const std::vector<std::string>& argv) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  posix_spawn_file_actions_t files;
  posix_spawn_file_actions_init(&files);
  posix_spawn_file_actions_addopen(&files, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&files, 2, "/dev/null", O_WRONLY, 0);
  const auto t0 = std::chrono::steady_clock::now();
  pid_t pid = 0;
  const int err = posix_spawn(&pid, args[0], &files, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&files);
  if (err != 0) throw InputError(fmt::format("bench startup: cannot start {}", argv[0]));
  int status = 0;
  while (waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) throw InputError(fmt::format("bench startup: lost {}", argv[0]));
  }
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw InputError(
        fmt::format("bench startup: `{}` failed (status {})", fmt::join(argv, " "), status));
  return ms;
}

}  // namespace

void StartupBenchOptions::Check() const {
  if (repeats < 1) throw InputError(fmt::format("--repeats must be >= 1, got {}", repeats));
  if (json.empty()) throw InputError("--json is required");
  if (!fs::is_regular_file(model))
    throw InputError(fmt::format("--model '{}' does not exist", model.string()));
}

void RunBenchStartup(const StartupBenchOptions& o, const Log& log) {
  o.Check();
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec) throw InputError("bench startup: cannot find this program (/proc/self/exe)");
  // The segment command's input and output, in a folder of its own removed at the end.
  std::string tmpl = (fs::temp_directory_path() / "mscs-twin-startup-XXXXXX").string();
  if (mkdtemp(tmpl.data()) == nullptr)
    throw InputError("bench startup: cannot make a temporary folder");
  const fs::path dir = tmpl;
  struct Remove {
    fs::path p;
    ~Remove() {
      std::error_code e;
      fs::remove_all(p, e);
    }
  } remove{dir};
  cv::Mat image(64, 64, CV_8UC3);
  cv::randu(image, 0, 255);
  const std::string png = (dir / "image.png").string();
  if (!cv::imwrite(png, image)) throw InputError("bench startup: cannot write " + png);
  const std::vector<std::string> bare = {"/bin/true"}, help = {self.string(), "render", "--help"},
                                 segment = {self.string(), "segment",
                                            "--model",     o.model.string(),
                                            "--image",     png,
                                            "--out",       (dir / "labels.png").string()};
  for (const auto* argv : {&bare, &help, &segment}) (void)RunMs(*argv);  // warm the file cache
  std::vector<double> bare_ms, help_ms, segment_ms;
  for (int i = 0; i < o.repeats; ++i) {
    bare_ms.push_back(RunMs(bare));
    help_ms.push_back(RunMs(help));
    segment_ms.push_back(RunMs(segment));
  }
  const double b = Median(bare_ms), h = Median(help_ms), s = Median(segment_ms);
  const nlohmann::json j = {{"startup",
                             {{"ms", h},
                              {"bare_process_ms", b},
                              {"ratio_to_bare_process", h / b},
                              {"segment_64px_ms", s},
                              {"segment_over_startup_ms", s - h},
                              {"repeats", o.repeats}}}};
  io::WriteJsonAtomic(o.json, j);
  log(fmt::format(
      "bench startup: {:.0f} ms to a command's help ({:.1f}x a bare process's {:.1f} ms); "
      "segmenting a 64x64 image {:.0f} ms, {:.0f} ms more (libtorch and the model)",
      h, h / b, b, s, s - h));
}

}  // namespace twin::validation
