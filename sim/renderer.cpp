#include "sim/renderer.hpp"

namespace twin::sim {

std::unique_ptr<Renderer> MakeRenderer(const Scene& scene) {
  switch (scene.render.backend) {
    case RenderBackend::kGl:
      return MakeGlRenderer(scene);
    case RenderBackend::kEmbree:
      break;
  }
  return MakeEmbreeRenderer(scene);
}

}  // namespace twin::sim
