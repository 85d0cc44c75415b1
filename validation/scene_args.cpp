#include "validation/scene_args.hpp"

namespace twin::validation {

sim::Scene LoadSceneArgs(const SceneArgs& a) {
  return a.scene ? sim::LoadScene(*a.scene, a.overrides) : sim::LoadDefaultScene(a.overrides);
}

sim::Scene LoadSequenceArgs(const SceneArgs& a) {
  return a.scene ? sim::LoadScene(*a.scene, a.overrides) : sim::LoadSequenceScene(a.overrides);
}

}  // namespace twin::validation
