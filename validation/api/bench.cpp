#include "validation/api/bench.hpp"

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::bench {

Bench::Bench(sim::Scene scene)
    : scene_(std::make_shared<const sim::Scene>(std::move(scene))),
      renderer_(sim::MakeRenderer(*scene_)) {}

Bench Bench::FromFile(const std::filesystem::path& scene, const std::vector<std::string>& o) {
  return Bench(sim::LoadScene(scene, o));
}
Bench Bench::FromString(const std::string& yaml, const std::vector<std::string>& o) {
  return Bench(sim::ParseScene(yaml, "scene text", std::filesystem::current_path(), o));
}
Bench Bench::Default(const std::vector<std::string>& o) { return Bench(sim::LoadDefaultScene(o)); }
Bench Bench::SkullSequence(const std::vector<std::string>& o) {
  return Bench(sim::LoadSequenceScene(o));
}

sim::Frame Bench::Render(int i) const {
  if (i < 0 || i >= scene_->frames)
    throw InputError(fmt::format("frame {} is not in the scene's 0..{}", i, scene_->frames - 1));
  sim::Frame f;
  const std::lock_guard<std::mutex> lock(*mutex_);
  renderer_->Render(i, &f);
  return f;
}

validation::FrameTruth Bench::Truth(const sim::Frame& frame) const {
  return validation::FrameTruth::Of(*scene_, renderer_->rig(), frame);
}

}  // namespace twin::bench
