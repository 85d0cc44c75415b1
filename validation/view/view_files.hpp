// `mscs-twin view DIR`'s work: a run folder (view_scene.hpp: its clouds and poses in Cloud B's
// frame lm', mm) in a VTK window, or rendered off-screen to an 8-bit RGB PNG; and `report`'s
// snapshot of an experiment folder. The window needs the user's X display; a snapshot uses it
// when it can be opened and otherwise starts its own Xvfb (Debian's VTK renders through GLX
// only). The command line (validation/cli/view_command.cpp) parses into ViewArgs and calls these.
// In the library twin_view; no VTK header here.
#pragma once

#include <filesystem>
#include <string>

#include "validation/log.hpp"
#include "validation/view/view_scene.hpp"

namespace twin::validation {

struct ViewArgs {
  view::ViewInputs in;
  std::filesystem::path snapshot;
  std::string camera, size, layers;
  double point_size_px = 0;
  bool legend = false;
};

// The window (returns when it is closed; `print` gets the key list), or with `snapshot` the PNG.
// Throws InputError for bad options or inputs, before a window opens or a file is written.
void RunView(const ViewArgs& a, const Log& log, const Log& print);

// `mscs-twin report`'s view of an experiment folder: every layer with the legend, from the left
// microscope camera when calibrated. Returns the caption: the layers and the camera.
std::string ReportSnapshot(const std::filesystem::path& dir, const std::filesystem::path& png,
                           const Log& log);

// `view --help`'s footer: the files each layer is read from, the cameras and the window's keys.
std::string ViewFooter();

}  // namespace twin::validation
