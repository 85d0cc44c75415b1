// X displays for the viewer. Debian's VTK 9.1 renders only through GLX (no EGL, no OSMesa), so
// even an off-screen snapshot needs an X server: the user's, or an Xvfb this process starts.
// Xlib stays inside x_server.cpp (its macros clash with other headers).
#pragma once

#include <sys/types.h>

#include <memory>
#include <string>

#include "fmt/format.h"
#include "validation/log.hpp"

namespace twin::validation::view {

// An open connection to an X display; closed when destroyed (after every VTK window on it).
class XConnection {
 public:
  // nullptr when the display cannot be opened. `name`: ":N", or empty for $DISPLAY.
  static std::unique_ptr<XConnection> Open(const std::string& name);
  ~XConnection();
  XConnection(const XConnection&) = delete;
  XConnection& operator=(const XConnection&) = delete;
  void* display() const { return display_; }  // Xlib's Display*
  const std::string& name() const { return name_; }

 private:
  XConnection(void* display, std::string name) : display_(display), name_(std::move(name)) {}
  void* display_;
  std::string name_;
};

// An Xvfb server started by this process on a display number it picks itself: `Xvfb -displayfd
// FD -screen 0 WxHx24 -nolisten tcp`, ready once it has written the number. Destroying it stops it
// (SIGTERM, then SIGKILL after 3 s) and waits for it; it also dies with this process
// (PR_SET_PDEATHSIG), so a crash or a kill leaves no server behind.
class Xvfb {
 public:
  // Throws InputError when Xvfb is not on PATH (Debian package xvfb), std::runtime_error when
  // it exits or does not come up within `timeout_s`.
  static std::unique_ptr<Xvfb> Start(int width, int height, double timeout_s = 10);
  ~Xvfb();
  Xvfb(const Xvfb&) = delete;
  Xvfb& operator=(const Xvfb&) = delete;
  int number() const { return number_; }
  // fmt, not ":" + std::string: GCC 12's -Wrestrict false positive where this is inlined.
  std::string name() const { return fmt::format(":{}", number_); }
  pid_t pid() const { return pid_; }

 private:
  Xvfb(pid_t pid, int number, std::string log) : pid_(pid), number_(number), log_(std::move(log)) {}
  pid_t pid_;
  int number_;
  std::string log_;  // its stderr
};

// The Xvfb executable on PATH; throws InputError, naming the Debian package, when there is none.
std::string FindXvfb();

// A display to render off-screen on. The Xvfb is declared first so that the connection to it
// closes before it stops.
struct OffscreenDisplay {
  std::unique_ptr<Xvfb> xvfb;  // null on the user's display
  std::unique_ptr<XConnection> x;
  void* display() const { return x->display(); }
};

// $DISPLAY when it opens, else an Xvfb of width x height started here (logged: "view: ...:
// started Xvfb :N (pid P)") and connected to. Throws as Xvfb::Start does, and std::runtime_error
// when the started server does not accept the connection.
OffscreenDisplay DisplayFor(int width, int height, const Log& log);

}  // namespace twin::validation::view
