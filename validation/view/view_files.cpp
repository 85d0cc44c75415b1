// `mscs-twin view`'s work, for the command line and `report`: view_files.hpp says what it reads
// and writes.
#include "validation/view/view_files.hpp"

#include <pcl/console/print.h>

#include <chrono>
#include <cstdlib>
#include <memory>
#include <regex>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/view/viewer.hpp"
#include "validation/view/x_server.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
namespace {

// "WxH" in pixels.
std::pair<int, int> ParseSize(const std::string& s) {
  static const std::regex re(R"(([0-9]{1,5})x([0-9]{1,5}))");
  std::smatch m;
  if (!std::regex_match(s, m, re))
    throw InputError(fmt::format("--size '{}': expected WIDTHxHEIGHT in pixels, e.g. 960x540", s));
  return {std::stoi(m[1]), std::stoi(m[2])};
}

// --layers rgb,cloud_b,estimate,truth,second: the layers shown at the start.
void ParseLayers(const std::string& list, bool shown[view::kLayerKinds]) {
  for (int k = 0; k < view::kLayerKinds; ++k) shown[k] = false;
  std::stringstream ss(list);
  for (std::string word; std::getline(ss, word, ',');) {
    bool known = false;
    for (int k = 0; k < view::kLayerKinds; ++k) {
      if (word == view::LayerName(static_cast<view::LayerKind>(k))) shown[k] = known = true;
    }
    if (!known) {
      throw InputError(fmt::format(
          "--layers: unknown layer '{}' (rgb, cloud_b, estimate, truth, second)", word));
    }
  }
}

}  // namespace

void RunView(const ViewArgs& a, const Log& log, const Log& print) {
  // PCL (the PLY reader) prints its own lines about a broken file before the reader's error
  // names it: one line is the CLI's rule, and this process reads nothing else with PCL.
  pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);
  view::RenderOptions o;
  o.camera = a.camera;
  if (!a.size.empty()) std::tie(o.width, o.height) = ParseSize(a.size);
  if (!a.layers.empty()) ParseLayers(a.layers, o.shown);
  o.point_size_px = a.point_size_px;
  if (!(o.point_size_px >= 0 && o.point_size_px <= 64))
    throw InputError(fmt::format("--point-size {} is not in [0, 64]", o.point_size_px));
  o.legend = a.legend;
  if (!a.snapshot.empty()) {
    if (a.snapshot.extension() != ".png")
      throw InputError(
          fmt::format("--snapshot '{}': the file must end in .png", a.snapshot.string()));
    const fs::path parent = a.snapshot.has_parent_path() ? a.snapshot.parent_path() : ".";
    std::error_code ec;
    if (!fs::is_directory(parent, ec))
      throw InputError(
          fmt::format("--snapshot '{}': no folder '{}'", a.snapshot.string(), parent.string()));
  }
  const view::ViewScene s = view::LoadViewScene(a.in);
  o.Check(s);
  const int width = o.width > 0 ? o.width : (s.left ? s.left->width : 960);
  const int height = o.height > 0 ? o.height : (s.left ? s.left->height : 540);
  // The display, before anything is printed: a failure is one line. The window needs the
  // user's; a snapshot uses it when it opens, else an Xvfb of its own, stopped on the way out.
  const char* env = std::getenv("DISPLAY");
  const std::string display = env ? env : "";
  view::OffscreenDisplay d;
  if (a.snapshot.empty()) {
    if (!display.empty()) d.x = view::XConnection::Open(display);
    if (!d.x) {
      throw InputError(fmt::format(
          "view: {}: the window needs an X display (--snapshot FILE.png renders off-screen "
          "without one)",
          display.empty() ? "DISPLAY is unset"
                          : fmt::format("cannot open the X display '{}'", display)));
    }
  } else {
    d = view::DisplayFor(width, height, log);
  }

  for (const view::Layer& l : s.layers) {
    const int k = static_cast<int>(l.kind);
    log(fmt::format("view: {} {} ({} points{}): {}", k + 1, view::Title(l),
                    l.cloud.points_mm.size(), o.shown[k] ? "" : ", hidden", l.source));
  }
  for (const std::string& n : s.notes) log("view: note: " + n);
  const std::string camera = o.camera.empty() ? (s.left ? "left" : "top") : o.camera;
  if (s.left) {
    log(
        fmt::format("view: left camera {}x{}, f = ({:.1f}, {:.1f}) px, principal point ({:.1f}, "
                    "{:.1f}) px, from {}",
                    s.left->width, s.left->height, s.left->fx, s.left->fy, s.left->cx, s.left->cy,
                    s.left->source));
  } else if (o.camera.empty()) {
    log("view: no left camera calibration (calib_pinhole.yaml with result.json or "
        "calib_linear.yaml): a fitted view from the cameras' side");
  }
  if (a.snapshot.empty()) {
    view::RunWindow(s, o, d.display(), print);
    return;
  }
  const auto t0 = std::chrono::steady_clock::now();
  view::WriteSnapshot(s, o, d.display(), a.snapshot);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  log(fmt::format("view: snapshot {} ({}x{}, camera {}, {:.2f} s)", a.snapshot.string(), width,
                  height, camera, secs));
}

std::string ReportSnapshot(const fs::path& dir, const fs::path& png, const Log& log) {
  pcl::console::setVerbosityLevel(pcl::console::L_ALWAYS);  // as in RunView
  view::ViewInputs in;
  in.dir = dir;
  const view::ViewScene s = view::LoadViewScene(in);
  view::RenderOptions o;
  o.legend = true;
  o.Check(s);
  const int width = s.left ? s.left->width : 960;
  const int height = s.left ? s.left->height : 540;
  const view::OffscreenDisplay d = view::DisplayFor(width, height, log);
  view::WriteSnapshot(s, o, d.display(), png);
  std::string layers;
  for (const view::Layer& l : s.layers) {
    layers += fmt::format("{}{} (`{}`)", layers.empty() ? "" : ", ", view::Title(l),
                          l.file.filename().string());
  }
  log(fmt::format("report: view snapshot {} ({}x{})", png.string(), width, height));
  return fmt::format("{}; {}", layers,
                     s.left ? "seen by the left microscope camera"
                            : "a fitted view from the cameras' side (no left camera calibration)");
}

std::string ViewFooter() {
  std::string keys;
  for (const std::string& k : view::KeyHelp()) keys += "  " + k + "\n";
  return "A render folder (run.json, frame_NNNN/): frame --frame's gt_cloud_left.ply in its\n"
         "colours (1) and labels (2), seen by its left camera (cameras.json), in the left camera\n"
         "frame. Any other folder: files read from DIR (a layer whose files are absent is not\n"
         "shown):\n"
         "  1 RGB cloud     cloud.ply (reconstruct); desheared into Cloud B's frame lm' when\n"
         "                  disparity.tiff and calib_linear.yaml (DIR or --calib) are there\n"
         "  2 Cloud B       cloud_b.ply (reconstruct --labels) or cloud_b_frame0.ply (experiment\n"
         "                  registration), in the label colours of assets/labels.json\n"
         "  3 estimate      the model placed by the estimated pose, in white: register.json or "
         "the\n"
         "                  one *.json holding target_from_source (register --json), else\n"
         "                  estimates/same_skull_<method>.json (experiment, frame 0); the model\n"
         "                  is --model, the \"model\" the register result names, "
         "cloud_a_<case>.ply\n"
         "                  (experiment) or cloud_a.ply\n"
         "  4 truth         cloud_a_same_skull.ply placed by truth.json (experiment, frame 0), "
         "yellow\n"
         "  left camera     calib_pinhole.yaml (K1) and result.json's lm_to_camera (experiment),\n"
         "                  or calib_pinhole.yaml with calib_linear.yaml (fitted); in DIR or "
         "--calib\n"
         "Cameras: left (the left microscope camera: a snapshot looks like its image; the default\n"
         "when calibrated), top (fitted, from the cameras' side; the default otherwise), oblique,\n"
         "side. A snapshot uses $DISPLAY when it opens, else starts Xvfb (Debian package xvfb).\n"
         "Keys in the window:\n" +
         keys;
}

}  // namespace twin::validation
