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

// The scene file, else the built-in default scene (scenes/default.yaml, compiled in). `threads`
// (a command's --threads) is the override render.threads=N, checked by the scene reader like any
// other; it is not one of `overrides`, which run files record (the images do not depend on it).
sim::Scene LoadSceneArgs(const SceneArgs& a, std::optional<int> threads = std::nullopt);
// The scene file, else the built-in 105-frame skull sequence (scenes/skull_sequence.yaml).
sim::Scene LoadSequenceArgs(const SceneArgs& a, std::optional<int> threads = std::nullopt);
// `overrides` with render.threads=N appended when `threads` is given.
std::vector<std::string> WithThreads(std::vector<std::string> overrides,
                                     std::optional<int> threads);

}  // namespace twin::validation
