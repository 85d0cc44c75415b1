// `mscs-twin render`'s work, for the command line and the tests: render_files.hpp says what it
// reads and writes.
#include "validation/render/render_files.hpp"

#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/frame_io.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/bag/frame_bag.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

namespace {

// A killed run's half-written frames (temporary folders of processes that are gone) and, when
// overwriting, the old render's frames: a kill midway must not leave old frames that a later
// --resume of the new run.json would keep.
void RemoveOldFrames(const fs::path& out_dir, bool overwrite) {
  for (const fs::directory_entry& e : fs::directory_iterator(out_dir)) {
    const std::string name = e.path().filename().string();
    const size_t partial = name.find(".partial.");
    if (name.rfind(".frame_", 0) == 0 && partial != std::string::npos) {
      if (io::WriterIsGone(std::strtol(name.c_str() + partial + 9, nullptr, 10)))
        fs::remove_all(e.path());
    } else if (overwrite && name.rfind("frame_", 0) == 0 && e.is_directory()) {
      fs::remove_all(e.path());
    }
  }
}

}  // namespace

SceneArgs WithBackend(SceneArgs scene, const std::optional<std::string>& backend,
                      const std::optional<std::string>& gl_context) {
  if (backend) scene.overrides.push_back(fmt::format("render.backend={}", *backend));
  if (gl_context) scene.overrides.push_back(fmt::format("render.gl_context={}", *gl_context));
  return scene;
}

int RunRender(const RenderArgs& args, const Log& log) {
  const SceneArgs scene_args = WithBackend(args.scene, args.backend, args.gl_context);
  const sim::Scene scene = LoadSceneArgs(scene_args, args.threads);
  for (const std::string& w : scene.warnings) log("warning: " + w);
  const int frames = args.frames.value_or(scene.frames);
  if (frames < 1) throw InputError(fmt::format("--frames must be >= 1, got {}", frames));
  for (const sim::SceneObject& o : scene.objects) {
    if (o.stage_heights_mm.size() > 1 && static_cast<int>(o.stage_heights_mm.size()) != frames) {
      throw InputError(
          fmt::format("{}: object '{}' has {} stage heights but {} frames were asked for",
                      scene.source, o.name, o.stage_heights_mm.size(), frames));
    }
  }
  auto renderer = sim::MakeRenderer(scene);
  if (args.out_dir.empty()) throw InputError("--out is required");
  if (!args.bag.empty()) bag::FormatOf(args.bag);
  if (args.resume && args.overwrite)
    throw InputError("--resume and --overwrite exclude each other");

  nlohmann::json run = {{"scene", scene.source},
                        {"overrides", scene_args.overrides},
                        {"frames", frames},
                        {"seed", scene.seed}};
  if (scene.fps) run["fps"] = *scene.fps;  // for `bag` (absent: 15)
  const fs::path run_file = args.out_dir / "run.json";
  if (fs::exists(run_file)) {
    if (!args.resume && !args.overwrite)
      throw InputError(fmt::format(
          "'{}' holds a render (run.json): --resume finishes it, --overwrite replaces it",
          args.out_dir.string()));
    if (args.resume && io::ReadJson(run_file) != run)
      throw InputError(fmt::format(
          "'{}' holds a render of other settings (run.json: scene, overrides, frames, seed); "
          "--resume needs the same ones (--overwrite replaces it)",
          args.out_dir.string()));
  }
  {
    // The frames still to render must fit on the output's disk.
    int kept = 0;
    if (args.resume && fs::is_directory(args.out_dir)) {
      for (int i = 0; i < frames; ++i)
        kept += fs::is_directory(args.out_dir / fmt::format("frame_{:04d}", i)) ? 1 : 0;
    }
    const int w = scene.rig.sensor.width_px / std::max(scene.rig.sensor.binning, 1),
              h = scene.rig.sensor.height_px / std::max(scene.rig.sensor.binning, 1);
    io::CheckFreeDisk(args.out_dir, (frames - kept) * sim::RenderFrameBytes(scene.rig),
                      fmt::format("render: {} frames of {}x{}", frames - kept, w, h),
                      io::HumanBytes(sim::RenderFrameBytes(scene.rig)) + " a frame");
  }
  io::CreateOutputFolder(args.out_dir);
  io::RemoveStaleTemporaries(args.out_dir);
  RemoveOldFrames(args.out_dir, args.overwrite);
  if (args.overwrite) fs::remove(run_file);
  io::WriteJsonAtomic(run_file, run);
  int rendered = 0;
  // --bag: each frame's messages as it is written (a kept frame's from its folder); the bag is
  // renamed into place after the last.
  std::unique_ptr<bag::BagWriter> writer;
  const double fps = scene.fps.value_or(kDefaultFps);
  uint64_t messages = 0;
  if (!args.bag.empty()) {
    writer = bag::BagWriter::Open(args.bag);
  }
  auto to_bag = [&](int i, const FrameData& data) {
    for (const bag::BagMessage& m : FrameMessages(data, FrameStampNs(i, fps), i == 0)) {
      writer->Write(m);
      ++messages;
    }
  };
  for (int i = 0; i < frames; ++i) {
    const fs::path final_dir = args.out_dir / fmt::format("frame_{:04d}", i);
    if (args.resume && fs::is_directory(final_dir)) {
      log(fmt::format("frame {}/{}: kept from an earlier run", i + 1, frames));
      if (writer) to_bag(i, ReadFrameFolder(final_dir));
      continue;
    }
    const auto t0 = std::chrono::steady_clock::now();
    const sim::Frame frame = renderer->Render(i);
    const fs::path tmp_dir =
        args.out_dir / fmt::format(".frame_{:04d}.partial.{}", i, static_cast<long>(::getpid()));
    fs::remove_all(tmp_dir);
    fs::create_directory(tmp_dir);
    sim::WriteFrame(tmp_dir, scene, renderer->rig(), frame);
    fs::remove_all(final_dir);
    fs::rename(tmp_dir, final_dir);
    if (writer) to_bag(i, FrameDataOf(scene, renderer->rig(), frame));
    ++rendered;
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    log(fmt::format("frame {}/{} -> {} ({:.2f} s)", i + 1, frames, final_dir.string(), s));
  }
  if (writer) {
    writer->Close();
    log(fmt::format("bag: {} frames, {} messages at {} fps -> {}", frames, messages, fps,
                    args.bag.string()));
  }
  return rendered;
}

}  // namespace twin::validation
