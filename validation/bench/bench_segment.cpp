// The segmenter's benchmark: one 960x540 frame of the skull sequence segmented, and the whole
// chain per frame (row alignment + SGBM + segmentation + Cloud B + RANSAC + colored ICP) with the
// model prepared once, as a live system runs it.

#include <memory>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/registration/presets.hpp"
#include "pipeline/registration/register.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "sim/specimen.hpp"
#include "validation/bench/bench.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
using report::Median;
using report::Seconds;

void RunBenchSegment(const sim::Scene& scene, const std::filesystem::path& model_file,
                     const BenchOptions& a, const Log& log) {
  a.Check();
  const pipeline::Segmenter segmenter =
      pipeline::Segmenter::Load(model_file, a.threads.value_or(0));
  const int skull_index = SkullIndex(scene);
  pipeline::SgbmOptions sgbm;
  const Calibrations cal = Calibrate(scene, sgbm, {}, Pinhole::kNone, [](const std::string&) {});
  sim::Frame frame;
  RenderPair(scene, 0, &frame);
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const io::ColoredCloud model = CloudA(*scene.objects[skull_index].specimen->surface, 0.05);
  const pipeline::RegistrationOptions o = pipeline::RegistrationPreset("R+Cs+Co");
  const pipeline::PreparedModel prepared(model, o);

  std::vector<double> seg_ms, scheme_ms, stereo_ms, register_ms;
  pipeline::RegistrationResult r;
  size_t points = 0;
  for (int i = 0; i < a.repeats + 1; ++i) {
    seg_ms.push_back(1e3 * Seconds([&] { segmenter.Segment(frame.left().rgb); }));
    cv::Mat labels, d;
    double stereo = 0, reg = 0;
    const double all =
        1e3 * Seconds([&] {
          stereo = 1e3 * Seconds([&] {
                     d = pipeline::ComputeDisparity(
                         pipeline::ToGray8(frame.left().rgb, "left"),
                         align.Apply(pipeline::ToGray8(frame.right().rgb, "right")), sgbm);
                   });
          labels = segmenter.Segment(frame.left().rgb);
          const io::ColoredCloud b = pipeline::MaskedCloud(cal.linear, d, labels, {true, true});
          points = b.points_mm.size();
          reg = 1e3 * Seconds([&] { r = pipeline::Register(prepared, b, o); });
        });
    if (i == 0) {  // warm-up
      seg_ms.clear();
      continue;
    }
    scheme_ms.push_back(all);
    stereo_ms.push_back(stereo);
    register_ms.push_back(reg);
  }
  const sim::StereoRig rig(scene.rig);
  double rms = 0;
  const Eigen::Isometry3d gt = TruthInLm({RigCameras::Of(rig), cal.linear, true},
                                         frame.cam_left_from_object[skull_index], model, &rms);
  const geom::PoseError e = geom::PoseErrorOf(r.target_from_source, gt);
  nlohmann::json j;
  j["segment"] = {{"ms", Median(seg_ms)},
                  {"width", frame.left().rgb.cols},
                  {"height", frame.left().rgb.rows},
                  {"threads", a.threads.value_or(0)},
                  {"repeats", a.repeats}};
  j["scheme"] = {{"ms", Median(scheme_ms)},
                 {"stereo_ms", Median(stereo_ms)},
                 {"register_ms", Median(register_ms)},
                 {"cloud_b_points", points},
                 {"success", r.success},
                 {"e_t_mm", e.t_mm},
                 {"e_r_deg", e.r_deg}};
  io::WriteJsonAtomic(a.json, j);
  log(
      fmt::format("segment: {:.1f} ms median per {}x{} frame; scheme (stereo {:.1f} + segment + "
                  "Cloud B + register {:.1f}): {:.1f} ms; e_t {:.3f} mm, e_r {:.2f} deg ({})",
                  Median(seg_ms), frame.left().rgb.cols, frame.left().rgb.rows, Median(stereo_ms),
                  Median(register_ms), Median(scheme_ms), e.t_mm, e.r_deg,
                  r.success ? "registered" : "failed: " + r.reason));
}

}  // namespace twin::validation
