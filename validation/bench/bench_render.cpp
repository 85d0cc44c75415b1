#include <algorithm>
#include <chrono>
#include <nlohmann/json.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/bench/bench.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {

using report::Median;
using report::Seconds;

void BenchOptions::Check() const {
  if (repeats < 1)
    throw InputError(fmt::format("BenchOptions.repeats must be >= 1, got {}", repeats));
  if (json.empty()) throw InputError("BenchOptions.json is empty");
  if (threads && (*threads < 0 || *threads > sim::kMaxThreads))
    throw InputError(
        fmt::format("BenchOptions.threads must be in [0, {}], got {}", sim::kMaxThreads, *threads));
}

void RunBenchRender(const sim::Scene& base, const BenchOptions& args, const Log& log) {
  args.Check();
  sim::Scene scene = base;
  scene.render.samples_per_pixel = 1;  // the benchmark's definition
  if (args.threads) scene.render.threads = *args.threads;
  auto renderer = sim::MakeRenderer(scene);
  const sim::Intrinsics& in = renderer->rig().intrinsics(sim::Side::kLeft);
  const double rays = 2.0 * in.width_px * in.height_px;
  // Warm-up: BVH build, page faults, caches.
  sim::Frame frame;
  renderer->Render(0, &frame);
  renderer->TraceRawPrimaryRays(0);
  const bool soa = renderer->TraceRawPrimaryRaysSoa(0).has_value();
  std::vector<double> full, raw, raw_soa;
  size_t hits = 0;
  // Interleaved so that machine noise hits all alike.
  for (int i = 0; i < args.repeats; ++i) {
    full.push_back(Seconds([&] { renderer->Render(0, &frame); }));
    raw.push_back(Seconds([&] { hits = renderer->TraceRawPrimaryRays(0); }));
    if (soa) raw_soa.push_back(Seconds([&] { hits = *renderer->TraceRawPrimaryRaysSoa(0); }));
  }
  const double full_s = Median(full), raw_s = Median(raw);
  const bool gl = scene.render.backend == sim::RenderBackend::kGl;
  const std::string backend =
      gl ? fmt::format("gl ({})",
                       scene.render.gl_context == sim::GlContext::kEgl ? "egl" : "osmesa")
         : "embree";
  nlohmann::json j;
  j["render"] = {{"backend", backend},
                 {"pairs_per_s", 1.0 / full_s},
                 {"raw_rays_per_s", rays / raw_s},
                 {"ratio_to_raw", full_s / raw_s},
                 {"median_ms", full_s * 1e3},
                 {"raw_median_ms", raw_s * 1e3},
                 {"width", in.width_px},
                 {"height", in.height_px},
                 {"repeats", args.repeats},
                 {"threads", scene.render.threads},
                 {"hit_fraction", hits / rays},
                 {"scene", scene.source}};
  // The same rays as separate arrays (the layout the render traces): a second, lower floor.
  const double soa_s = soa ? Median(raw_soa) : 0;
  if (soa) {
    j["render"]["raw_soa_median_ms"] = soa_s * 1e3;
    j["render"]["ratio_to_raw_soa"] = full_s / soa_s;
  }
  io::WriteJsonAtomic(args.json, j);
  // For gl, "raw" is both views rasterised, finished and read back (rays: their pixels).
  log(fmt::format(
      "render [{}]: {:.1f} pairs/s ({:.1f} ms median of {}), raw {} {:.2f} M/s ({:.1f} ms), "
      "ratio {:.2f}",
      backend, 1.0 / full_s, full_s * 1e3, args.repeats, gl ? "raster" : "rays", rays / raw_s / 1e6,
      raw_s * 1e3, full_s / raw_s));
  if (soa) {
    log(fmt::format("render [{}]: raw rays as separate arrays {:.1f} ms, ratio {:.2f}", backend,
                    soa_s * 1e3, full_s / soa_s));
  }
}

}  // namespace twin::validation
