#include "validation/sweep/slurm.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::validation::slurm {
namespace fs = std::filesystem;
namespace {

std::string Substitute(std::string s, const SlurmOptions& o) {
  auto replace = [&](const std::string& from, const std::string& to) {
    for (size_t i = s.find(from); i != std::string::npos; i = s.find(from, i + to.size()))
      s.replace(i, from.size(), to);
  };
  replace("{task}", "${SLURM_ARRAY_TASK_ID}");
  // The array's size, not $SLURM_ARRAY_TASK_COUNT: a task resubmitted alone (--array=3) must
  // still run its own shard of the same n.
  replace("{tasks}", std::to_string(o.array_size));
  replace("{cpus}", std::to_string(o.cpus_per_task));
  return s;
}

// Quoted, except the ${SLURM_...} that Substitute put in, which bash has to expand.
std::string Word(const std::string& w, const SlurmOptions& o) {
  const std::string s = Substitute(w, o);
  const std::string vars[2] = {"${SLURM_ARRAY_TASK_ID}", "${SLURM_ARRAY_TASK_COUNT}"};
  std::string out;
  size_t i = 0;
  while (i < s.size()) {
    size_t j = std::string::npos, len = 0;
    for (const std::string& v : vars) {
      const size_t k = s.find(v, i);
      if (k < j) {
        j = k;
        len = v.size();
      }
    }
    const std::string lit = s.substr(i, j == std::string::npos ? std::string::npos : j - i);
    if (!lit.empty()) out += ShellQuote(lit);
    if (j == std::string::npos) break;
    out.push_back('"');
    out += s.substr(j, len);
    out.push_back('"');
    i = j + len;
  }
  return out.empty() ? "''" : out;
}

std::string Header(const SlurmJob& j, const std::string& name, const std::string& log_pattern) {
  const SlurmOptions& o = j.options;
  std::string s = "#!/bin/bash\n# Written by mscs-twin; submit with sbatch.\n";
  s += fmt::format("#SBATCH --job-name={}\n", name);
  s += fmt::format("#SBATCH --output={}\n", (j.dir / "logs" / log_pattern).string());
  s += fmt::format("#SBATCH --chdir={}\n", fs::current_path().string());
  s += fmt::format("#SBATCH --cpus-per-task={}\n", o.cpus_per_task);
  if (!o.partition.empty()) s += fmt::format("#SBATCH --partition={}\n", o.partition);
  if (!o.time_limit.empty()) s += fmt::format("#SBATCH --time={}\n", o.time_limit);
  return s;
}

// Runs argv, returns its stdout; throws InputError with its stderr when it fails.
std::string Run(const std::vector<std::string>& args) {
  int out[2], err[2];
  if (pipe(out) != 0 || pipe(err) != 0) throw std::runtime_error("pipe failed");
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    dup2(out[1], 1);
    dup2(err[1], 2);
    close(out[0]);
    close(err[0]);
    std::vector<std::string> a = args;
    std::vector<char*> argv;
    for (std::string& s : a) argv.push_back(s.data());
    argv.push_back(nullptr);
    execvp(argv[0], argv.data());
    std::fprintf(stderr, "cannot run %s: %s\n", argv[0], std::strerror(errno));
    _exit(127);
  }
  close(out[1]);
  close(err[1]);
  auto drain = [](int fd) {
    std::string s;
    char buf[4096];
    for (ssize_t n; (n = read(fd, buf, sizeof buf)) > 0 || (n < 0 && errno == EINTR);)
      if (n > 0) s.append(buf, static_cast<size_t>(n));
    close(fd);
    return s;
  };
  const std::string o = drain(out[0]), e = drain(err[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    std::string msg = e;
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == '\r')) msg.pop_back();
    for (char& c : msg)
      if (c == '\n') c = ' ';
    throw InputError(fmt::format("{} failed: {}", args[0], msg.empty() ? "no message" : msg));
  }
  return o;
}

bool OnPath(const std::string& name) {
  const char* env = std::getenv("PATH");
  std::string path = env ? env : "";
  size_t b = 0;
  while (b <= path.size()) {
    const size_t e = std::min(path.find(':', b), path.size());
    const std::string dir = path.substr(b, e - b);
    b = e + 1;
    if (!dir.empty() && access((fs::path(dir) / name).c_str(), X_OK) == 0) return true;
  }
  return false;
}

std::string JobId(const std::string& parsable) {
  std::string id = parsable.substr(0, parsable.find_first_of(";\n"));
  if (id.empty() || id.find_first_not_of("0123456789") != std::string::npos)
    throw InputError(fmt::format("sbatch gave no job id: '{}'", parsable));
  return id;
}

}  // namespace

std::string ShellQuote(const std::string& w) {
  if (!w.empty() && w.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
                                        "0123456789_-+./:=,@%") == std::string::npos)
    return w;
  std::string s(1, '\'');
  for (char c : w) {
    if (c == '\'') {
      s.append("'\\''");
    } else {
      s.push_back(c);
    }
  }
  s.push_back('\'');
  return s;
}

fs::path SelfPath() { return fs::read_symlink("/proc/self/exe"); }

void CheckSlurmOptions(const SlurmOptions& o) {
  if (o.array_size < 1 || o.array_size > 100000)
    throw InputError(fmt::format("--array-size must be 1..100000, got {}", o.array_size));
  if (o.cpus_per_task < 1 || o.cpus_per_task > 1024)
    throw InputError(fmt::format("--cpus-per-task must be 1..1024, got {}", o.cpus_per_task));
  for (const std::string* s : {&o.partition, &o.time_limit})
    if (s->find_first_of(" \t\n'\"\\$`;") != std::string::npos)
      throw InputError(fmt::format("Slurm option '{}' has characters sbatch does not take", *s));
  if (!o.dry_run && !OnPath("sbatch"))
    throw InputError(
        "sbatch not found on PATH (not a Slurm login node?); --dry-run writes the scripts only");
}

void SubmitSlurm(const SlurmJob& j, const Log& log) {
  CheckSlurmOptions(j.options);
  // #SBATCH lines take no quoting, and sbatch expands % in --output.
  for (const fs::path& p : {j.dir, fs::current_path()})
    if (p.string().find_first_of(" \t\n%'\"\\$`") != std::string::npos)
      throw InputError(fmt::format(
          "Slurm: '{}' has a space, %, quote or $ that #SBATCH lines cannot carry", p.string()));
  fs::create_directories(j.dir / "logs");
  const SlurmOptions& o = j.options;
  std::string array = Header(j, j.name, j.name + "_%a.out");
  array += fmt::format("#SBATCH --array=0-{}\nset -euo pipefail\n", o.array_size - 1);
  array += "exec";
  for (const std::string& w : j.task_command) {
    array.push_back(' ');
    array += Word(w, o);
  }
  array += "\n";
  std::string merge = Header(j, j.name + "-merge", j.name + "_merge.out");
  merge += "set -euo pipefail\nexec";
  for (const std::string& w : j.merge_command) {
    merge.push_back(' ');
    merge += Word(w, o);
  }
  merge += "\n";
  const fs::path a = j.dir / "array.sbatch", m = j.dir / "merge.sbatch";
  io::WriteFileAtomic(a, array);
  io::WriteFileAtomic(m, merge);
  chmod(a.c_str(), 0755);
  chmod(m.c_str(), 0755);
  if (o.dry_run) {
    log(fmt::format("slurm: wrote {} and {}; submit with:", a.string(), m.string()));
    log(fmt::format("  id=$(sbatch --parsable {}) && sbatch --dependency=afterok:$id {}",
                    a.string(), m.string()));
    return;
  }
  std::string id;
  try {
    id = JobId(Run({"sbatch", "--parsable", a.string()}));
  } catch (const InputError&) {
    // Nothing was submitted: the scripts go too (--dry-run keeps them).
    fs::remove(a);
    fs::remove(m);
    std::error_code ec;
    fs::remove(j.dir / "logs", ec);
    fs::remove(j.dir, ec);
    throw;
  }
  const std::string mid =
      JobId(Run({"sbatch", "--parsable", "--dependency=afterok:" + id, m.string()}));
  log(
      fmt::format("slurm: submitted array job {} ({} tasks) and merge job {} (after it succeeds); "
                  "logs in {}",
                  id, o.array_size, mid, (j.dir / "logs").string()));
}

}  // namespace twin::validation::slurm
