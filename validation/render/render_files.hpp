// `mscs-twin render`'s work: frames of a scene with their exact ground truth, as files. Reads the
// scene (YAML and --set overrides); writes out_dir/run.json and frame_NNNN/ (sim/frame_io.hpp: the
// views' images and labels, depth z in each camera's frame in mm, disparity in px, the left
// view's ground-truth cloud in the left camera frame, poses cam_left_from_<object> in mm), and
// with --bag the frames as a ROS bag. The command line (validation/cli/render_command.cpp) parses
// into RenderArgs and calls RunRender; `bench render` uses WithBackend.
#pragma once

#include <filesystem>
#include <optional>
#include <string>

#include "validation/log.hpp"
#include "validation/scene_args.hpp"

namespace twin::validation {

struct RenderArgs {
  SceneArgs scene;
  std::filesystem::path out_dir;
  std::optional<int> frames;  // default: the scene's frame count
  std::optional<int> threads;
  bool resume = false;     // keep finished frames of an interrupted run of the same settings
  bool overwrite = false;  // replace the render a folder holds (else such a folder is refused)
  // --backend embree|gl and --gl-context egl|osmesa: shorthands for --set render.backend=...
  // and --set render.gl_context=... (appended to the overrides, so they win).
  std::optional<std::string> backend, gl_context;
  // --bag FILE (.mcap or .bag): the finished render as a bag too (`bag`'s defaults), written
  // after the last frame. Its name is checked before any frame is rendered.
  std::filesystem::path bag;
};

// `scene` with the backend options appended to its overrides.
SceneArgs WithBackend(SceneArgs scene, const std::optional<std::string>& backend,
                      const std::optional<std::string>& gl_context);

// Renders every frame into out_dir/frame_NNNN/, each frame folder made atomically (written
// under a temporary name, then renamed). All input is checked before anything is written. A
// folder that holds a render (run.json) is refused unless `resume` (same scene, overrides, frames
// and seed: its finished frames are kept, a killed run's partial folders removed) or
// `overwrite` (its frames and run.json removed first, so a kill midway leaves none of them).
// Returns the number of frames rendered (skipped ones excluded).
int RunRender(const RenderArgs& args, const Log& log);

}  // namespace twin::validation
