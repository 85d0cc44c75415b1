// `mscs-twin register`: any two PLY point clouds, no twin involved.
#include <nlohmann/json.hpp>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/register.hpp"
#include "validation/cli/cli.hpp"
#include "validation/experiments/registration.hpp"

namespace twin::validation {
namespace {

struct RegisterArgs {
  std::filesystem::path cloud, model, json;  // cloud: target (B); model: source (A)
  pipeline::RegistrationOptions options;
  std::vector<double> nominal_rotation_deg = {180, 0, 0};  // extrinsic x, y, z
};

nlohmann::json ResultJson(const pipeline::RegistrationResult& r) {
  return {{"success", r.success},
          {"reason", r.reason},
          {"target_from_source", geom::MatrixJson(r.target_from_source)},
          {"initial_target_from_source", geom::MatrixJson(r.initial_target_from_source)},
          {"fitness", r.fitness},
          {"inlier_rmse_mm", r.inlier_rmse_mm},
          {"iterations", {{"ransac", r.ransac_iterations}, {"icp", r.icp_iterations}}},
          {"correspondences", r.correspondences},
          {"ransac_inliers", r.ransac_inliers},
          {"starts_tried", r.starts_tried},
          {"points", {{"source", r.source_points}, {"target", r.target_points}}},
          {"time_ms", {{"ransac", r.ransac_ms}, {"icp", r.icp_ms}, {"total", r.total_ms}}}};
}

// Prints the result as JSON and writes it to `json` when given. A failed registration is a
// result (success false, reason), exit code 0.
void RunRegister(const RegisterArgs& a, const Log& print) {
  const io::ColoredCloud target = pipeline::ReadPly(a.cloud);
  const io::ColoredCloud source = pipeline::ReadPly(a.model);
  pipeline::RegistrationOptions o = a.options;
  if (a.nominal_rotation_deg.size() != 3) throw InputError("--nominal-rotation-deg takes 3 angles");
  o.ransac.constraint.nominal = geom::RotationXyzDeg(
      {a.nominal_rotation_deg[0], a.nominal_rotation_deg[1], a.nominal_rotation_deg[2]});
  pipeline::RegistrationResult r;
  if (source.points_mm.size() < 10) {
    r.reason = fmt::format("too few points: the model '{}' has {}", a.model.string(),
                           source.points_mm.size());
  } else {
    const pipeline::PreparedModel model(source, o);
    r = pipeline::Register(model, target, o);
  }
  nlohmann::json j = ResultJson(r);
  j["cloud"] = a.cloud.string();
  j["model"] = a.model.string();
  j["frames"] =
      "target_from_source maps model (source) coordinates into the cloud's (target) frame, mm";
  if (!a.json.empty()) io::WriteJsonAtomic(a.json, j);
  print(j.dump(2));
}

}  // namespace
}  // namespace twin::validation

namespace twin::validation::cli {

void AddRegisterCommand(CLI::App& app, const Sinks& sinks, Commands* out) {
  auto a = std::make_shared<RegisterArgs>();
  auto method = std::make_shared<std::string>();
  // Each flag writes into `given`; after parsing, the preset is built and only the flags the user
  // gave are applied over it.
  auto given = std::make_shared<pipeline::RegistrationOptions>();
  auto roi = std::make_shared<std::vector<double>>();
  CLI::App* cmd = app.add_subcommand(
      "register", "Register a model cloud to a coloured cloud (RANSAC + colored ICP)");
  cmd->add_option("--cloud", a->cloud, "Target cloud (PLY), e.g. the masked Cloud B")->required();
  cmd->add_option("--model", a->model, "Source cloud (PLY), e.g. the model's Cloud A")->required();
  cmd->add_option("--json", a->json, "Also write the result here");
  cmd->add_option("--method", *method,
                  "Preset: R, R+Cs, R+Co or R+Cs+Co (the options below override it)");
  auto& g = *given;
  std::vector<std::pair<CLI::Option*, std::function<void(pipeline::RegistrationOptions&)>>> apply;
  auto flag = [&](CLI::Option* opt, std::function<void(pipeline::RegistrationOptions&)> f) {
    apply.emplace_back(opt, std::move(f));
  };
  flag(cmd->add_flag("!--no-same-class", g.ransac.same_class,
                     "RANSAC correspondences between any classes"),
       [given](auto& o) { o.ransac.same_class = given->ransac.same_class; });
  flag(cmd->add_flag("!--any-class-icp", g.icp.same_class,
                     "ICP correspondences between any classes (nearest point)"),
       [given](auto& o) { o.icp.same_class = given->icp.same_class; });
  flag(cmd->add_flag("!--geometric", g.icp.colored, "Point-to-plane ICP, no colour term"),
       [given](auto& o) { o.icp.colored = given->icp.colored; });
  flag(cmd->add_flag("--constrain", g.ransac.constraint.enabled,
                     "Bound the orientation (see --nominal-rotation-deg)"),
       [given](auto& o) { o.ransac.constraint.enabled = given->ransac.constraint.enabled; });
  flag(cmd->add_option("--nominal-rotation-deg", a->nominal_rotation_deg,
                       "Expected rotation target_from_source, extrinsic x y z (180 0 0)")
           ->expected(3),
       [](auto&) {});
  flag(cmd->add_option("--max-twist-deg", g.ransac.constraint.max_twist_deg,
                       "Bound on the rotation about the target's z axis"),
       [given](auto& o) {
         o.ransac.constraint.max_twist_deg = given->ransac.constraint.max_twist_deg;
       });
  flag(cmd->add_option("--max-tilt-deg", g.ransac.constraint.max_tilt_deg,
                       "Bound on the tilt of the z axis"),
       [given](auto& o) {
         o.ransac.constraint.max_tilt_deg = given->ransac.constraint.max_tilt_deg;
       });
  flag(cmd->add_option(
              "--roi-mm", *roi,
              "x y z r: refine last on the cloud within r of (x, y, z) in the model's frame")
           ->expected(4),
       [roi](auto& o) {
         if (!((*roi)[3] > 0)) throw InputError("--roi-mm: the radius must be > 0");
         o.roi_center_mm = {(*roi)[0], (*roi)[1], (*roi)[2]};
         o.roi_radius_mm = (*roi)[3];
       });
  flag(cmd->add_option("--voxel-mm", g.ransac.voxel_mm, "RANSAC grid (mm)"),
       [given](auto& o) { o.ransac.voxel_mm = given->ransac.voxel_mm; });
  flag(cmd->add_option("--feature-radius-mm", g.ransac.feature_radius_mm, "FPFH radius (mm)"),
       [given](auto& o) { o.ransac.feature_radius_mm = given->ransac.feature_radius_mm; });
  flag(cmd->add_option("--ransac-iterations", g.ransac.iterations, "Hypotheses drawn"),
       [given](auto& o) { o.ransac.iterations = given->ransac.iterations; });
  flag(cmd->add_option("--seed", g.ransac.seed, "RANSAC seed"),
       [given](auto& o) { o.ransac.seed = given->ransac.seed; });
  flag(cmd->add_option("--icp-voxel-mm", g.icp_voxel_mm, "ICP grid (mm)"),
       [given](auto& o) { o.icp_voxel_mm = given->icp_voxel_mm; });
  flag(cmd->add_option("--lambda-geometric", g.icp.lambda_geometric,
                       "Colored ICP weight of the geometric term"),
       [given](auto& o) { o.icp.lambda_geometric = given->icp.lambda_geometric; });
  out->push_back({cmd, [a, method, apply, sinks] {
                    a->options =
                        method->empty() ? pipeline::RegistrationOptions{} : MethodOptions(*method);
                    for (const auto& [opt, f] : apply) {
                      if (opt->count() > 0) f(a->options);
                    }
                    RunRegister(*a, sinks.print);
                  }});
}

}  // namespace twin::validation::cli
