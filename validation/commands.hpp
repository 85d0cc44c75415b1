// The CLI's commands as functions, so tests can call them without a process.
#pragma once

#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace twin::validation {

struct SceneArgs {
  std::optional<std::filesystem::path> scene;  // empty: the built-in default scene
  std::vector<std::string> overrides;          // "--set key.path=value"
};

struct RenderArgs {
  SceneArgs scene;
  std::filesystem::path out_dir;
  std::optional<int> frames;  // default: the scene's frame count
  std::optional<int> threads;
  bool resume = false;  // keep finished frames of an interrupted run
};

// Progress lines go to `log` (the CLI passes stderr).
using Log = std::function<void(const std::string&)>;

// Renders every frame into out_dir/frame_NNNN/, each frame folder made atomically (written
// under a temporary name, then renamed). All input is checked before anything is written.
// Returns the number of frames rendered (skipped ones excluded).
int RunRender(const RenderArgs& args, const Log& log);

struct BenchRenderArgs {
  SceneArgs scene;
  std::filesystem::path json;
  int repeats = 15;
  std::optional<int> threads;
};

// Renders the scene repeatedly at 1 sample per pixel and writes the figures to `json`.
void RunBenchRender(const BenchRenderArgs& args, const Log& log);

}  // namespace twin::validation
