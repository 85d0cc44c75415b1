#include "validation/view/x_server.hpp"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <thread>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

// Last: Xlib defines macros (None, Status, Bool, Success) that other headers use as names.
#include <X11/Xlib.h>

namespace twin::validation::view {
namespace fs = std::filesystem;

namespace {

std::string ReadSmallFile(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// The last non-empty line Xvfb wrote, for the error message.
std::string LastLine(const std::string& text) {
  std::string last;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    line.erase(0, line.find_first_not_of(" \t\r"));
    line.erase(line.find_last_not_of(" \t\r") + 1);
    if (!line.empty()) last = line;
  }
  return last.empty() ? "no message" : last;
}

// Waits for the child up to `timeout_s`; true when it was reaped.
bool WaitExit(pid_t pid, double timeout_s, int* status) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  for (;;) {
    const pid_t r = ::waitpid(pid, status, WNOHANG);
    if (r == pid || (r < 0 && errno == ECHILD)) return true;
    if (std::chrono::steady_clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

void Stop(pid_t pid) {
  int status = 0;
  ::kill(pid, SIGTERM);
  if (!WaitExit(pid, 3.0, &status)) {
    ::kill(pid, SIGKILL);
    WaitExit(pid, 3.0, &status);
  }
}

}  // namespace

std::unique_ptr<XConnection> XConnection::Open(const std::string& name) {
  Display* d = XOpenDisplay(name.empty() ? nullptr : name.c_str());
  if (d == nullptr) return nullptr;
  const char* env = std::getenv("DISPLAY");
  return std::unique_ptr<XConnection>(new XConnection(d, name.empty() ? (env ? env : "") : name));
}

XConnection::~XConnection() { XCloseDisplay(static_cast<Display*>(display_)); }

std::string FindXvfb() {
  const char* path = std::getenv("PATH");
  std::istringstream dirs(path ? path : "/usr/bin:/bin");
  for (std::string dir; std::getline(dirs, dir, ':');) {
    if (dir.empty()) continue;
    const std::string candidate = dir + "/Xvfb";
    if (::access(candidate.c_str(), X_OK) == 0) return candidate;
  }
  throw InputError(
      "Xvfb not found on PATH: an off-screen snapshot needs an X server (Debian's VTK renders "
      "through GLX only); install the Debian package xvfb, or set DISPLAY to a running one");
}

std::unique_ptr<Xvfb> Xvfb::Start(int width, int height, double timeout_s) {
  const std::string exe = FindXvfb();
  // Xvfb picks a free display number itself and writes it to a pipe once it accepts clients
  // (-displayfd): choosing one here raced with other processes starting theirs at the same
  // moment (two viewers could both see :99 free, and one then talked to the other's server).
  char log_name[] = "/tmp/mscs-twin-xvfb-XXXXXX";
  const int log_fd = ::mkstemp(log_name);
  if (log_fd < 0)
    throw std::runtime_error(
        fmt::format("cannot create a log file for Xvfb: {}", std::strerror(errno)));
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0) {
    ::close(log_fd);
    ::unlink(log_name);
    throw std::runtime_error(fmt::format("cannot start Xvfb: pipe: {}", std::strerror(errno)));
  }
  // Everything the child needs is built before fork: it only calls async-signal-safe functions.
  // The write end is moved to fd 3 in the child (not close-on-exec there).
  std::vector<std::string> args = {
      exe,         "-displayfd", "3", "-screen", "0", fmt::format("{}x{}x24", width, height),
      "-nolisten", "tcp"};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  if (pid < 0) {
    ::close(log_fd);
    ::close(fds[0]);
    ::close(fds[1]);
    ::unlink(log_name);
    throw std::runtime_error(fmt::format("cannot start Xvfb: fork: {}", std::strerror(errno)));
  }
  if (pid == 0) {
    ::prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (::getppid() != parent) ::_exit(126);  // the parent died before prctl
    const int null_fd = ::open("/dev/null", O_RDWR);
    ::dup2(null_fd, 0);
    ::dup2(null_fd, 1);
    ::dup2(log_fd, 2);
    ::dup2(fds[1], 3);  // dup2 clears close-on-exec on the copy
    // Its own process group: a Ctrl-C meant for the viewer reaches it only through the parent.
    ::setpgid(0, 0);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  ::close(log_fd);
  ::close(fds[1]);
  // The display number, then a newline; EOF when Xvfb exits first.
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  std::string got;
  bool eof = false;
  while (got.find('\n') == std::string::npos && !eof) {
    const double left =
        std::chrono::duration<double>(end - std::chrono::steady_clock::now()).count();
    if (left <= 0) {
      ::close(fds[0]);
      Stop(pid);
      ::unlink(log_name);
      throw std::runtime_error(
          fmt::format("Xvfb did not come up within {} s (no display number)", timeout_s));
    }
    pollfd p{fds[0], POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left * 1000) + 1) <= 0) continue;
    char buf[32];
    const ssize_t n = ::read(fds[0], buf, sizeof buf);
    if (n > 0)
      got.append(buf, static_cast<size_t>(n));
    else if (n == 0 || errno != EINTR)
      eof = true;
  }
  ::close(fds[0]);
  char* rest = nullptr;
  const long number = std::strtol(got.c_str(), &rest, 10);
  if (!eof && rest != got.c_str() && number >= 0)
    return std::unique_ptr<Xvfb>(new Xvfb(pid, static_cast<int>(number), log_name));
  int status = 0;
  if (!WaitExit(pid, 3.0, &status)) Stop(pid);
  const std::string log = ReadSmallFile(log_name);
  ::unlink(log_name);
  throw std::runtime_error(fmt::format("Xvfb exited ({}): {}",
                                       WIFEXITED(status)
                                           ? fmt::format("status {}", WEXITSTATUS(status))
                                           : fmt::format("signal {}", WTERMSIG(status)),
                                       LastLine(log)));
}

Xvfb::~Xvfb() {
  Stop(pid_);
  ::unlink(log_.c_str());
}

OffscreenDisplay DisplayFor(int width, int height, const Log& log) {
  const char* env = std::getenv("DISPLAY");
  const std::string user = env ? env : "";
  OffscreenDisplay d;
  if (!user.empty()) d.x = XConnection::Open(user);
  if (d.x) return d;
  d.xvfb = Xvfb::Start(width, height);
  log(fmt::format(
      "view: {}: started Xvfb {} (pid {})",
      user.empty() ? "DISPLAY unset" : fmt::format("cannot open the X display '{}'", user),
      d.xvfb->name(), static_cast<long>(d.xvfb->pid())));
  // The socket exists; the server may take a moment more to accept.
  for (int i = 0; i < 100 && !d.x; ++i) {
    d.x = XConnection::Open(d.xvfb->name());
    if (!d.x) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  if (!d.x) throw std::runtime_error(fmt::format("cannot connect to Xvfb {}", d.xvfb->name()));
  return d;
}

}  // namespace twin::validation::view
