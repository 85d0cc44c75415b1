// `mscs-twin render`: frames of a scene with their exact ground truth, as files.
#pragma once

#include <filesystem>
#include <optional>

#include "validation/cli/scene_args.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct RenderArgs {
  SceneArgs scene;
  std::filesystem::path out_dir;
  std::optional<int> frames;  // default: the scene's frame count
  std::optional<int> threads;
  bool resume = false;  // keep finished frames of an interrupted run
};

// Renders every frame into out_dir/frame_NNNN/, each frame folder made atomically (written
// under a temporary name, then renamed). All input is checked before anything is written.
// Returns the number of frames rendered (skipped ones excluded).
int RunRender(const RenderArgs& args, const Log& log);

}  // namespace twin::validation
