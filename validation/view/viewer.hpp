// The VTK viewer of a run folder (view_scene.hpp): an interactive window, or a snapshot rendered
// off-screen to a PNG. VTK's headers stay inside viewer.cpp. Both need an open X display
// (x_server.hpp): Debian's VTK renders through GLX only.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "validation/log.hpp"
#include "validation/view/view_scene.hpp"

namespace twin::validation::view {

// Viewpoints: `left`, the left microscope camera (intrinsics and pose from the calibration, so
// a snapshot looks like its image); the fitted ones look at every shown layer: `top` along the
// view frame's +z (from the cameras' side, y down, as the image), `oblique` from 40 degrees
// below the image's bottom edge, `side` along +x (the cameras up).
const std::vector<std::string>& CameraNames();

struct RenderOptions {
  std::string camera;         // empty: left when the folder has it, else top
  int width = 0, height = 0;  // px; 0: the left camera's image size, else 960 x 540
  bool shown[kLayerKinds] = {true, true, true, true, true};  // by LayerKind, at the start
  double point_size_px = 0;  // 0: from each layer's point spacing on screen
  bool legend = false;       // the layer legend in a snapshot (the window always has it)

  // Throws InputError for an unknown camera, `left` without a calibrated left camera, or a
  // size out of [16, 8192].
  void Check(const ViewScene& s) const;
};

// Renders off-screen on `x_display` (Xlib's Display*) and writes an 8-bit RGB PNG atomically.
// Throws InputError naming the file when it cannot be written, std::runtime_error when VTK
// reports an error.
void WriteSnapshot(const ViewScene& s, const RenderOptions& o, void* x_display,
                   const std::filesystem::path& png);

// The interactive window on `x_display`; returns when it is closed. `print` gets the key list.
void RunWindow(const ViewScene& s, const RenderOptions& o, void* x_display, const Log& print);

// The keys of the window, one line each (for --help and the start-up message).
std::vector<std::string> KeyHelp();

}  // namespace twin::validation::view
