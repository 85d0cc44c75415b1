// `register`'s work on two PLY clouds: register_files.hpp says what it reads and writes.
#include "validation/registration/register_files.hpp"

#include <cstdlib>
#include <memory>
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/register.hpp"
#include "validation/threads.hpp"

namespace twin::validation {

void FinishRegistrationOptions(pipeline::RegistrationOptions* o,
                               const std::vector<double>& nominal_deg) {
  if (nominal_deg.size() != 3) throw InputError("--nominal-rotation-deg takes 3 angles");
  if (o->constraint.enabled)
    o->constraint.nominal = geom::RotationXyzDeg({nominal_deg[0], nominal_deg[1], nominal_deg[2]});
  o->Check();
}

nlohmann::json RegistrationResultJson(const pipeline::RegistrationResult& r,
                                      const pipeline::RegistrationOptions& o) {
  const pipeline::UsedSettings& u = r.used;
  const pipeline::OrientationConstraint& c = o.constraint;
  Eigen::Isometry3d nominal = Eigen::Isometry3d::Identity();
  nominal.linear() = c.nominal;
  return {{"success", r.success},
          {"ambiguous", r.ambiguous},
          {"reason", r.reason},
          {"target_from_source", geom::MatrixJson(r.target_from_source)},
          {"initial_target_from_source", geom::MatrixJson(r.initial_target_from_source)},
          {"fitness", r.fitness},
          {"inlier_rmse_mm", r.inlier_rmse_mm},
          {"iterations", {{"ransac", r.ransac_iterations}, {"icp", r.icp_iterations}}},
          {"correspondences", r.correspondences},
          {"ransac_inliers", r.ransac_inliers},
          {"starts_tried", r.starts_tried},
          {"roi",
           {{"points", r.roi_points}, {"fitness", r.roi_fitness}, {"wide_start_won", r.roi_wide}}},
          {"points", {{"source", r.source_points}, {"target", r.target_points}}},
          // What success was checked against, and the second opinion (register.hpp).
          {"verification",
           {{"min_fitness", o.min_fitness},
            {"max_inlier_rmse_mm", u.max_rmse_mm},
            {"second_opinion", pipeline::SecondOpinionName(r.second_opinion)},
            {"second_fitness", r.second_fitness},
            {"second_inlier_rmse_mm", r.second_inlier_rmse_mm},
            {"second_distance_mm", r.second_distance_mm},
            {"second_rejection", r.second_rejection},
            {"second_origin", r.second_origin},
            {"second_colour_agreement", r.second_colour_agreement},
            {"conditioning", r.conditioning},
            {"colour_agreement", r.colour_agreement},
            {"geometric_last_reach", r.geometric_last_reach},
            {"second_target_from_source", geom::MatrixJson(r.second_target_from_source)},
            {"agreement_mm", u.agreement_mm},
            {"constraint",
             {{"enabled", c.enabled},
              {"nominal", geom::MatrixJson(nominal)},
              {"max_twist_deg", c.max_twist_deg},
              {"max_tilt_deg", c.max_tilt_deg}}}}},
          // The settings used, given or derived from the model (mm).
          {"used",
           {{"descriptor", pipeline::DescriptorName(u.descriptor)},
            {"icp_same_class", u.icp_same_class},
            {"voxel_mm", u.voxel_mm},
            {"normal_radius_mm", u.normal_radius_mm},
            {"feature_radius_mm", u.feature_radius_mm},
            {"icp_voxel_mm", u.icp_voxel_mm},
            {"icp_normal_radius_mm", u.icp_normal_radius_mm},
            {"icp_gradient_neighbours", u.icp_gradient_neighbours},
            {"inlier_mm", u.inlier_mm},
            {"verify_reach_mm", u.verify_reach_mm},
            {"icp_max_correspondence_mm", u.icp_max_correspondence_mm},
            {"roi_max_correspondence_mm", u.roi_max_correspondence_mm},
            {"roi_wide_max_correspondence_mm", u.roi_wide_max_correspondence_mm},
            {"icp_geometric_scale_mm", u.icp_geometric_scale_mm},
            {"target_viewpoint",
             {u.target_viewpoint.x(), u.target_viewpoint.y(), u.target_viewpoint.z()}},
            {"model_extent_mm", u.model_extent_mm},
            {"model_spacing_mm", u.model_spacing_mm}}},
          {"time_ms", {{"ransac", r.ransac_ms}, {"icp", r.icp_ms}, {"total", r.total_ms}}}};
}

void RunRegister(const RegisterArgs& a, const Log& print, const Log& log) {
  LimitThreads(a.threads);
  const io::ColoredCloud target = pipeline::ReadPly(a.cloud);
  const io::ColoredCloud source = pipeline::ReadPly(a.model);
  pipeline::RegistrationOptions o = a.options;
  FinishRegistrationOptions(&o, a.nominal_rotation_deg);
  // The model's own checks (too few points, non-finite points, labels) are the pipeline's; the
  // message gains the file's name.
  std::unique_ptr<pipeline::PreparedModel> model;
  try {
    model = std::make_unique<pipeline::PreparedModel>(source, o.model);
  } catch (const InputError& e) {
    throw InputError(fmt::format("'{}': {}", a.model.string(), e.what()));
  }
  const pipeline::RegistrationResult r = pipeline::Register(*model, target, o);
  nlohmann::json j = RegistrationResultJson(r, o);
  j["cloud"] = a.cloud.string();
  j["model"] = a.model.string();
  j["frames"] =
      "target_from_source maps model (source) coordinates into the cloud's (target) frame, mm";
  if (!a.json.empty()) io::WriteJsonAtomic(a.json, j);
  print(j.dump(2));
  if (r.ambiguous) {
    log("mscs-twin: register: " + r.reason + "; both poses are in the result");
    std::exit(3);
  }
}

}  // namespace twin::validation
