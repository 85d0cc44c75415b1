// The registration benchmark: one frame of the skull sequence, the model prepared once; and ICP
// alone against Open3D's colored ICP at equal, class-blind settings.

#include <tbb/global_control.h>

#include <memory>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/registration/presets.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/skull.hpp"
#include "sim/specimen.hpp"
#include "validation/bench/bench.hpp"
#include "validation/bench/open3d_reference.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {
using report::Median;
using report::Seconds;

void RunBenchRegister(const sim::Scene& scene, const BenchOptions& a, const Log& log) {
  a.Check();
  const int skull_index = SkullIndex(scene);
  pipeline::SgbmOptions sgbm;
  const Calibrations cal = Calibrate(scene, sgbm, {}, Pinhole::kNone, [](const std::string&) {});
  sim::Frame frame;
  RenderPair(scene, 0, &frame);
  const cv::Mat d = pipeline::ComputeDisparity(
      pipeline::ToGray8(frame.left().rgb, "left"),
      pipeline::MakeRowAlignment(cal.linear).Apply(pipeline::ToGray8(frame.right().rgb, "right")),
      sgbm);
  const io::ColoredCloud b =
      pipeline::MaskedCloud(cal.linear, d, frame.left().labels, {true, true});
  const io::ColoredCloud model = CloudA(*scene.objects[skull_index].specimen->surface, 0.05);
  const pipeline::RegistrationOptions o = pipeline::RegistrationPreset("R+Cs+Co");
  std::unique_ptr<pipeline::PreparedModel> prepared;
  const double prep_s =
      Seconds([&] { prepared = std::make_unique<pipeline::PreparedModel>(model, o); });
  // Each repeat also runs the same call on one TBB thread, interleaved so that both see the same
  // machine: RANSAC's hypotheses and ICP's blocks are what runs in parallel, so this is the
  // baseline of their speed-up.
  std::vector<double> total, ransac, icp, total_1;
  pipeline::RegistrationResult r;
  for (int i = 0; i < a.repeats + 1; ++i) {
    r = pipeline::Register(*prepared, b, o);
    double one_thread_ms = 0;
    {
      tbb::global_control one(tbb::global_control::max_allowed_parallelism, 1);
      one_thread_ms = pipeline::Register(*prepared, b, o).total_ms;
    }
    if (i == 0) continue;  // warm-up
    total.push_back(r.total_ms);
    ransac.push_back(r.ransac_ms);
    icp.push_back(r.icp_ms);
    total_1.push_back(one_thread_ms);
  }
  const double speedup = Median(total_1) / Median(total);
  const sim::StereoRig rig(scene.rig);
  double rms = 0;
  const Eigen::Isometry3d gt = TruthInLm({RigCameras::Of(rig), cal.linear, true},
                                         frame.cam_left_from_object[skull_index], model, &rms);

  // ICP alone, ours and Open3D's, on the same thinned clouds from the same RANSAC start: both
  // class-blind (Open3D has no class rule), same lambda, stages and iterations. Target normals
  // and gradients are prepared outside the timing for both (ours once per model).
  pipeline::RegistrationOptions blind = o;
  blind.icp.same_class = false;
  blind.icp.geometric_scale_mm = o.icp_geometric_scale_mm;
  const io::ColoredCloud fine_b = pipeline::VoxelDownsample(b, o.model.icp_voxel_mm);
  const io::ColoredCloud fine_a = pipeline::VoxelDownsample(model, o.model.icp_voxel_mm);
  std::unique_ptr<pipeline::IcpTarget> target_holder;
  const double target_prep_ms = 1e3 * Seconds([&] {
                                  target_holder = std::make_unique<pipeline::IcpTarget>(
                                      fine_a, o.model.icp_normal_radius_mm, o.model.viewpoint,
                                      pipeline::IcpGradientNeighbours(o.model));
                                });
  const pipeline::IcpTarget& icp_target = *target_holder;
  const Eigen::Isometry3d start = r.initial_target_from_source.inverse();  // model_from_cloud
  std::vector<double> ours_ms;
  Eigen::Isometry3d ours = start;
  for (int i = 0; i < a.repeats; ++i) {
    ours_ms.push_back(1e3 * Seconds([&] {
                        ours = pipeline::RunIcpStages(fine_b, icp_target, start, blind.icp,
                                                      blind.icp_max_correspondence_mm)
                                   .target_from_source;
                      }));
  }
  std::vector<double> o3d_ms;
  Open3dIcpResult o3d;
  for (int i = 0; i < a.repeats; ++i) {
    o3d = Open3dColoredIcp(fine_b, fine_a, start, blind.icp_max_correspondence_mm,
                           blind.icp.max_iterations, blind.icp.lambda_geometric,
                           o.model.icp_normal_radius_mm, o.model.viewpoint);
    if (!o3d.available) break;
    o3d_ms.push_back(o3d.ms);
  }
  // Errors of a model_from_cloud pose against the truth (lm'_from_skull).
  auto pose_errors = [&](const Eigen::Isometry3d& model_from_cloud) {
    return geom::PoseErrorOf(model_from_cloud.inverse(), gt);
  };
  const auto [ours_t, ours_r] = pose_errors(ours);
  const geom::PoseError full = geom::PoseErrorOf(r.target_from_source, gt);
  nlohmann::json j;
  j["register"] = {{"ms", Median(total)},
                   {"ms_one_thread", Median(total_1)},
                   {"speedup_over_one_thread", speedup},
                   {"icp_iterations", r.icp_iterations},
                   {"ransac_ms", Median(ransac)},
                   {"icp_ms", Median(icp)},
                   {"model_prepare_ms", prep_s * 1e3},
                   {"success", r.success},
                   {"second_opinion", pipeline::SecondOpinionName(r.second_opinion)},
                   {"e_t_mm", full.t_mm},
                   {"e_r_deg", full.r_deg},
                   {"cloud_points", b.points_mm.size()},
                   {"model_points", model.points_mm.size()},
                   {"repeats", a.repeats},
                   {"method", "R+Cs+Co"},
                   {"icp_only_class_blind_ms", Median(ours_ms)},
                   {"icp_target_prepare_ms", target_prep_ms},
                   {"icp_only_class_blind_e_t_mm", ours_t},
                   {"icp_only_class_blind_e_r_deg", ours_r}};
  if (o3d.available) {
    const auto [o3d_t, o3d_r] = pose_errors(o3d.target_from_source);
    j["register"]["open3d_ms"] = Median(o3d_ms);
    j["register"]["ratio_vs_open3d"] = Median(o3d_ms) / Median(ours_ms);
    // Open3D rebuilds its target tree and colour gradients in every call: counted against ours
    // with our target preparation (once per model) added.
    j["register"]["ratio_vs_open3d_with_target_prep"] =
        Median(o3d_ms) / (Median(ours_ms) + target_prep_ms);
    j["register"]["open3d_e_t_mm"] = o3d_t;
    j["register"]["open3d_e_r_deg"] = o3d_r;
    log(fmt::format(
        "ICP alone, class-blind: ours {:.1f} ms (e_t {:.3f} mm, e_r {:.2f} deg), Open3D "
        "{:.1f} ms (e_t {:.3f} mm, e_r {:.2f} deg): Open3D / ours {:.2f} ({:.2f} with our "
        "target preparation, {:.0f} ms)",
        Median(ours_ms), ours_t, ours_r, Median(o3d_ms), o3d_t, o3d_r,
        Median(o3d_ms) / Median(ours_ms), Median(o3d_ms) / (Median(ours_ms) + target_prep_ms),
        target_prep_ms));
  } else {
    j["register"]["open3d"] = "not built in (optional: install libopen3d-dev and rebuild)";
  }
  io::WriteJsonAtomic(a.json, j);
  log(
      fmt::format("register: {:.1f} ms median (RANSAC {:.1f}, ICP {:.1f}; one thread {:.1f} ms, "
                  "{:.2f}x); model prepared once in {:.0f} ms; e_t {:.3f} mm, e_r {:.2f} deg",
                  Median(total), Median(ransac), Median(icp), Median(total_1), speedup,
                  prep_s * 1e3, full.t_mm, full.r_deg));
}

}  // namespace twin::validation
