// The locate benchmark: bregma and lambda on a one-megapixel photograph (a real one from
// assets/real_skull_photos, resized to 1024 x 1024, its scale with it), against the segmenter's
// pass alone on the image locate segments, in the same process.

#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/landmarks/locate.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "validation/bench/bench.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
using report::Median;
using report::Seconds;

void LocateBenchOptions::Check() const {
  if (repeats < 1) throw InputError(fmt::format("--repeats must be >= 1, got {}", repeats));
  if (threads < 0) throw InputError("--threads must be >= 0");
  if (!(pixel_um > 0)) throw InputError(fmt::format("--pixel-um must be > 0, got {}", pixel_um));
  if (!(size_px >= 64 && size_px <= 8192))
    throw InputError(fmt::format("--size must be in [64, 8192], got {}", size_px));
  if (json.empty()) throw InputError("--json is required");
}

void RunBenchLocate(const LocateBenchOptions& o, const Log& log) {
  o.Check();
  const pipeline::Segmenter model = pipeline::Segmenter::Load(o.model, o.threads);
  const cv::Mat photo = io::ReadImage(o.image, 1 /*IMREAD_COLOR*/);
  cv::Mat image;
  cv::resize(photo, image, cv::Size(o.size_px, o.size_px), 0, 0, cv::INTER_CUBIC);
  const double um = o.pixel_um * photo.cols / o.size_px;
  const pipeline::LocateOptions lo;
  // The image locate segments: shrunk to the working scale when finer.
  const double k = std::min(1.0, um / lo.working_pixel_um);
  cv::Mat work = image;
  if (k < 1) cv::resize(image, work, cv::Size(), k, k, cv::INTER_AREA);
  pipeline::LocateResult r = pipeline::Locate(image, um, model, lo);  // warm-up
  std::vector<double> locate_ms, segment_ms;
  for (int i = 0; i < o.repeats; ++i) {
    locate_ms.push_back(1000 * Seconds([&] { r = pipeline::Locate(image, um, model, lo); }));
    segment_ms.push_back(1000 * Seconds([&] { (void)model.Segment(work); }));
  }
  const double lm = Median(locate_ms), sm = Median(segment_ms);
  nlohmann::json j = {{"locate",
                       {{"ms", lm},
                        {"segment_ms", sm},
                        {"ratio_to_segment", lm / sm},
                        {"megapixels", image.total() / 1e6},
                        {"pixel_um", um},
                        {"segmented_px", {work.cols, work.rows}},
                        {"found", r.success},
                        {"repeats", o.repeats}}}};
  io::WriteJsonAtomic(o.json, j);
  log(fmt::format(
      "bench locate: {:.1f} ms per {:.2f} MP image at {:.1f} µm (segmenter alone "
      "{:.1f} ms on {}x{}; {:.2f}x); both found: {}",
      lm, image.total() / 1e6, um, sm, work.cols, work.rows, lm / sm, r.success ? "yes" : "no"));
}

}  // namespace twin::validation
