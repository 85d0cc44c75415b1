#include "validation/scene_args.hpp"

#include "fmt/format.h"

namespace twin::validation {

std::vector<std::string> WithThreads(std::vector<std::string> overrides,
                                     std::optional<int> threads) {
  if (threads) overrides.push_back(fmt::format("render.threads={}", *threads));
  return overrides;
}

sim::Scene LoadSceneArgs(const SceneArgs& a, std::optional<int> threads) {
  const std::vector<std::string> o = WithThreads(a.overrides, threads);
  return a.scene ? sim::LoadScene(*a.scene, o) : sim::LoadDefaultScene(o);
}

sim::Scene LoadSequenceArgs(const SceneArgs& a, std::optional<int> threads) {
  const std::vector<std::string> o = WithThreads(a.overrides, threads);
  return a.scene ? sim::LoadScene(*a.scene, o) : sim::LoadSequenceScene(o);
}

}  // namespace twin::validation
