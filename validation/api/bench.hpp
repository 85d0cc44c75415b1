// The bench in-process, for a lab's own C++ tests (find_package(MscsTwin) -> MscsTwin::validation):
// load a scene, render frame i to memory with its exact ground truth, score an estimate.
// Frames and units: DESIGN.md; images are the left/right views at the rig's resolution, depth is
// z in each camera's frame (mm), disparity x_left - x_right (px) of the left view's pixels.
#pragma once

#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/score/score.hpp"

namespace twin::bench {

class Bench {
 public:
  // A scene YAML file or text, with "key.path=value" overrides (as `--set`). Throws InputError
  // naming the file and key for a bad scene.
  static Bench FromFile(const std::filesystem::path& scene,
                        const std::vector<std::string>& overrides = {});
  static Bench FromString(const std::string& yaml, const std::vector<std::string>& overrides = {});
  // The built-in default scene (the dome on the plate) and the 105-frame skull sequence.
  static Bench Default(const std::vector<std::string>& overrides = {});
  static Bench SkullSequence(const std::vector<std::string>& overrides = {});

  const sim::Scene& scene() const { return *scene_; }
  const sim::StereoRig& rig() const { return renderer_->rig(); }
  int frames() const { return scene_->frames; }
  // Frame i (0 <= i < frames()): both views and their exact ground truth. Byte-identical for
  // any thread count. Calls are serialised (the renderer is shared by copies of a Bench).
  sim::Frame Render(int i) const;
  // The ground truth the scores use, the same numbers as `render` writes to files.
  validation::FrameTruth Truth(const sim::Frame& frame) const;

 private:
  explicit Bench(sim::Scene scene);
  std::shared_ptr<const sim::Scene> scene_;
  std::shared_ptr<sim::Renderer> renderer_;
  std::shared_ptr<std::mutex> mutex_ = std::make_shared<std::mutex>();
};

}  // namespace twin::bench
