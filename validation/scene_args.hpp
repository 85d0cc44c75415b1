// How a command names its scene: a YAML file or a built-in one, plus `--set` overrides.
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "sim/scene.hpp"

namespace twin::validation {

struct SceneArgs {
  std::optional<std::filesystem::path> scene;  // empty: a built-in scene
  std::vector<std::string> overrides;          // "--set key.path=value"
};

// The scene file, else the built-in default scene (scenes/default.yaml, compiled in).
sim::Scene LoadSceneArgs(const SceneArgs& a);
// The scene file, else the built-in 105-frame skull sequence (scenes/skull_sequence.yaml).
sim::Scene LoadSequenceArgs(const SceneArgs& a);

}  // namespace twin::validation
