#include "pipeline/io/files.hpp"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::io {

std::string TempName(const std::filesystem::path& path) {
  static std::atomic<unsigned> counter{0};
  return fmt::format("{}.tmp.{}.{}", path.string(), static_cast<long>(::getpid()), counter++);
}

void WriteFileAtomic(const std::filesystem::path& path, std::string_view bytes) {
  const std::string tmp = TempName(path);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) {
    throw InputError(fmt::format("cannot write '{}': {}", path.string(), std::strerror(errno)));
  }
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      const int err = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      throw InputError(fmt::format("cannot write '{}': {}", path.string(), std::strerror(err)));
    }
    done += static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw InputError(fmt::format("cannot write '{}': {}", path.string(), std::strerror(err)));
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw InputError(fmt::format("cannot write '{}': {}", path.string(), std::strerror(err)));
  }
}

void WriteJsonAtomic(const std::filesystem::path& path, const nlohmann::json& value) {
  // Strings come from users (paths, names): a byte that is not UTF-8 is written as U+FFFD rather
  // than failing the write.
  WriteFileAtomic(path, value.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) + "\n");
}

void CreateOutputFolder(const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) {
    throw InputError(
        fmt::format("cannot create output folder '{}': {}", dir.string(), ec.message()));
  }
}

std::string HumanBytes(double bytes) {
  static const char* units[] = {"B", "kB", "MB", "GB", "TB", "PB", "EB"};
  int u = 0;
  while (bytes >= 1000 && u < 6) {
    bytes /= 1000;
    ++u;
  }
  return u == 0 ? fmt::format("{:.0f} B", bytes) : fmt::format("{:.1f} {}", bytes, units[u]);
}

void CheckFreeDisk(const std::filesystem::path& out, double bytes, const std::string& what,
                   const std::string& how) {
  std::filesystem::path dir = std::filesystem::absolute(out);
  std::error_code ec;
  while (!std::filesystem::is_directory(dir, ec) && dir.has_parent_path() &&
         dir.parent_path() != dir)
    dir = dir.parent_path();
  const std::filesystem::space_info s = std::filesystem::space(dir, ec);
  if (ec) return;  // unknown: nothing to check against
  if (bytes > static_cast<double>(s.available)) {
    throw InputError(fmt::format("{} need about {} ({}), but '{}' has {} free", what,
                                 HumanBytes(bytes), how, dir.string(),
                                 HumanBytes(static_cast<double>(s.available))));
  }
}

double MemoryLimitMb(double given) {
  if (given > 0) return given;
  if (const char* env = std::getenv("MSCS_TWIN_MAX_MEMORY_MB"); env != nullptr && *env != '\0') {
    char* end = nullptr;
    const double v = std::strtod(env, &end);
    if (*end != '\0' || !(v > 0) || !std::isfinite(v))
      throw InputError(fmt::format(
          "MSCS_TWIN_MAX_MEMORY_MB='{}': not a memory limit in MB (a number > 0)", env));
    return v;
  }
  const long pages = ::sysconf(_SC_PHYS_PAGES), page = ::sysconf(_SC_PAGE_SIZE);
  if (pages <= 0 || page <= 0) return 1e9;
  return 0.8 * static_cast<double>(pages) * static_cast<double>(page) / 1e6;
}

bool WriterIsGone(long pid) {
  return pid > 0 && pid != static_cast<long>(::getpid()) &&
         ::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH;
}

void RemoveStaleTemporaries(const std::filesystem::path& dir) {
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return;
  for (const std::filesystem::directory_entry& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    const size_t at = name.rfind(".tmp.");
    if (at == std::string::npos || !e.is_regular_file(ec)) continue;
    const char* p = name.c_str() + at + 5;
    char* end = nullptr;
    const long pid = std::strtol(p, &end, 10);
    if (end == p || *end != '.' || !WriterIsGone(pid)) continue;
    std::filesystem::remove(e.path(), ec);
  }
}

std::string ReadFile(const std::filesystem::path& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    throw InputError(fmt::format("cannot read '{}': it is a folder, not a file", path.string()));
  std::ifstream in(path, std::ios::binary);
  if (!in)
    throw InputError(fmt::format("cannot read '{}': no such file or not readable", path.string()));
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

nlohmann::json ReadJson(const std::filesystem::path& path) {
  const std::string text = ReadFile(path);
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw InputError(fmt::format("'{}' is not valid JSON: {}", path.string(), e.what()));
  }
}

bool IsFile(const std::filesystem::path& path) {
  std::error_code ec;
  return std::filesystem::is_regular_file(path, ec);
}

bool Exists(const std::filesystem::path& path) {
  std::error_code ec;
  return std::filesystem::exists(path, ec);
}

std::string RunIsolated(const std::function<std::string()>& work, const std::string& what,
                        double seconds) {
  int fds[2];
  if (pipe(fds) != 0) throw std::runtime_error(fmt::format("{}: pipe: {}", what, strerror(errno)));
  // The child's stderr goes to an unlinked file: passed on when it succeeds, dropped when it
  // fails (an assertion's text, a sanitizer's report), which the one InputError line replaces.
  FILE* err = std::tmpfile();
  const pid_t pid = fork();
  if (pid < 0) {
    close(fds[0]);
    close(fds[1]);
    if (err != nullptr) std::fclose(err);
    throw std::runtime_error(fmt::format("{}: fork: {}", what, strerror(errno)));
  }
  if (pid == 0) {
    close(fds[0]);
    // A crash ends the child with its signal, for the parent to report: no inherited handler
    // (a sanitizer's or a fuzzer's) reports it as the parent's own.
    for (int sig : {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT}) signal(sig, SIG_DFL);
    if (err != nullptr) dup2(fileno(err), STDERR_FILENO);
    std::string out;
    try {
      out = work();
      out.insert(out.begin(), 'R');
    } catch (const InputError& e) {
      out = fmt::format("E{}", e.what());
    } catch (const std::exception& e) {
      out = fmt::format("X{}", e.what());
    }
    for (size_t at = 0; at < out.size();) {
      const ssize_t n = write(fds[1], out.data() + at, out.size() - at);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) _exit(3);
      at += static_cast<size_t>(n);
    }
    _exit(0);  // no atexit handlers, no destructors of the parent's state
  }
  close(fds[1]);
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::milliseconds(static_cast<int64_t>(1000 * seconds));
  std::string in;
  bool timed_out = false;
  for (char buf[65536];;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now());
    pollfd p{fds[0], POLLIN, 0};
    const int ready = left.count() > 0 ? poll(&p, 1, static_cast<int>(left.count())) : 0;
    if (ready < 0 && errno == EINTR) continue;
    if (ready <= 0) {
      timed_out = true;
      kill(pid, SIGKILL);
      break;
    }
    const ssize_t n = read(fds[0], buf, sizeof buf);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    in.append(buf, static_cast<size_t>(n));
  }
  close(fds[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  const bool ok = !timed_out && WIFEXITED(status) && WEXITSTATUS(status) == 0 && !in.empty();
  if (err != nullptr) {
    if (ok) {
      std::rewind(err);
      char buf[4096];
      for (size_t n; (n = std::fread(buf, 1, sizeof buf, err)) > 0;) std::fwrite(buf, 1, n, stderr);
    }
    std::fclose(err);
  }
  if (timed_out)
    throw InputError(fmt::format("{}: the reader did not finish in {:.0f} s", what, seconds));
  if (WIFSIGNALED(status))
    throw InputError(fmt::format("{}: the reader crashed on it ({}): a malformed file", what,
                                 strsignal(WTERMSIG(status))));
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0 || in.empty())
    throw InputError(fmt::format("{}: the reader failed on it (exit status {})", what,
                                 WIFEXITED(status) ? WEXITSTATUS(status) : -1));
  if (in[0] == 'E') throw InputError(in.substr(1));
  if (in[0] == 'X') throw InputError(fmt::format("{}: {}", what, in.substr(1)));
  in.erase(0, 1);  // in place: a CT volume's answer can be hundreds of MB
  return in;
}

}  // namespace twin::io
