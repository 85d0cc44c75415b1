// `mscs-twin register`: any two PLY point clouds, no twin involved.
#include <memory>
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
  int threads = 0;                                         // OpenCV's and TBB's; 0: all cores
};

nlohmann::json ResultJson(const pipeline::RegistrationResult& r,
                          const pipeline::RegistrationOptions& o) {
  const pipeline::UsedSettings& u = r.used;
  const pipeline::OrientationConstraint& c = o.constraint;
  Eigen::Isometry3d nominal = Eigen::Isometry3d::Identity();
  nominal.linear() = c.nominal;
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

// Prints the result as JSON and writes it to `json` when given. A failed registration is a
// result (success false, reason), exit code 0.
void RunRegister(const RegisterArgs& a, const Log& print) {
  cli::LimitThreads(a.threads);
  const io::ColoredCloud target = pipeline::ReadPly(a.cloud);
  const io::ColoredCloud source = pipeline::ReadPly(a.model);
  pipeline::RegistrationOptions o = a.options;
  if (a.nominal_rotation_deg.size() != 3) throw InputError("--nominal-rotation-deg takes 3 angles");
  if (o.constraint.enabled) {
    o.constraint.nominal = geom::RotationXyzDeg(
        {a.nominal_rotation_deg[0], a.nominal_rotation_deg[1], a.nominal_rotation_deg[2]});
  }
  o.Check();
  // The model's own checks (too few points, non-finite points, labels) are the pipeline's; the
  // message gains the file's name.
  std::unique_ptr<pipeline::PreparedModel> model;
  try {
    model = std::make_unique<pipeline::PreparedModel>(source, o.model);
  } catch (const InputError& e) {
    throw InputError(fmt::format("'{}': {}", a.model.string(), e.what()));
  }
  const pipeline::RegistrationResult r = pipeline::Register(*model, target, o);
  nlohmann::json j = ResultJson(r, o);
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
  auto descriptor = std::make_shared<std::string>("auto");
  auto no_same_class = std::make_shared<bool>(true);
  std::vector<std::pair<CLI::Option*, std::function<void(pipeline::RegistrationOptions&)>>> apply;
  auto flag = [&](CLI::Option* opt, std::function<void(pipeline::RegistrationOptions&)> f) {
    apply.emplace_back(opt, std::move(f));
  };
  flag(cmd->add_option("--descriptor", *descriptor,
                       "RANSAC descriptors: auto (label context when both clouds carry labels, "
                       "else FPFH), label-context or fpfh")
           ->check(CLI::IsMember({"auto", "label-context", "fpfh"})),
       [descriptor](auto& o) {
         o.model.descriptor = *descriptor == "fpfh"            ? pipeline::Descriptor::kFpfh
                              : *descriptor == "label-context" ? pipeline::Descriptor::kLabelContext
                                                               : pipeline::Descriptor::kAuto;
       });
  flag(cmd->add_flag("!--no-same-class", *no_same_class,
                     "RANSAC correspondences between any classes (as --descriptor fpfh)"),
       [no_same_class /* keeps the flag's storage alive */](auto& o) {
         o.model.descriptor = pipeline::Descriptor::kFpfh;
       });
  flag(cmd->add_flag("!--any-class-icp", g.icp.same_class,
                     "ICP correspondences between any classes (nearest point; default: within "
                     "each class when both clouds carry labels)"),
       [](auto& o) { o.icp_classes = pipeline::ClassRule::kOff; });
  flag(cmd->add_flag("!--geometric", g.icp.colored, "Point-to-plane ICP, no colour term"),
       [given](auto& o) { o.icp.colored = given->icp.colored; });
  // The orientation constraint: off unless asked for (by any of these, or a method preset); it
  // bounds the RANSAC hypotheses and the final pose.
  flag(cmd->add_flag("--constrain", g.constraint.enabled,
                     "Bound the orientation (see --nominal-rotation-deg)"),
       [](auto& o) { o.constraint.enabled = true; });
  flag(cmd->add_option("--nominal-rotation-deg", a->nominal_rotation_deg,
                       "Expected rotation target_from_source, extrinsic x y z (180 0 0); "
                       "implies --constrain")
           ->expected(3),
       [](auto& o) { o.constraint.enabled = true; });
  flag(cmd->add_option("--max-twist-deg", g.constraint.max_twist_deg,
                       "Bound on the rotation about the target's z axis (30); implies --constrain"),
       [given](auto& o) {
         o.constraint.enabled = true;
         o.constraint.max_twist_deg = given->constraint.max_twist_deg;
       });
  flag(cmd->add_option("--max-tilt-deg", g.constraint.max_tilt_deg,
                       "Bound on the tilt of the z axis (20); implies --constrain"),
       [given](auto& o) {
         o.constraint.enabled = true;
         o.constraint.max_tilt_deg = given->constraint.max_tilt_deg;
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
  // Lengths: derived from the model when not given (register.hpp, "Scale"); the JSON reports
  // what was used.
  flag(cmd->add_option("--voxel-mm", g.model.voxel_mm, "RANSAC grid (mm; default: derived)"),
       [given](auto& o) { o.model.voxel_mm = given->model.voxel_mm; });
  flag(cmd->add_option("--feature-radius-mm", g.model.feature_radius_mm,
                       "Descriptor radius (mm; default: derived)"),
       [given](auto& o) { o.model.feature_radius_mm = given->model.feature_radius_mm; });
  flag(cmd->add_option("--normal-radius-mm", g.model.normal_radius_mm,
                       "FPFH normal radius (mm; default: derived)"),
       [given](auto& o) { o.model.normal_radius_mm = given->model.normal_radius_mm; });
  flag(cmd->add_option("--icp-voxel-mm", g.model.icp_voxel_mm, "ICP grid (mm; default: derived)"),
       [given](auto& o) { o.model.icp_voxel_mm = given->model.icp_voxel_mm; });
  flag(
      cmd->add_option("--icp-gradient-neighbours", g.model.icp_gradient_neighbours,
                      "Colour gradients of the ICP target from this many nearest points (0: 16, "
                      "-1: all within the normal radius)"),
      [given](auto& o) { o.model.icp_gradient_neighbours = given->model.icp_gradient_neighbours; });
  flag(cmd->add_option("--inlier-mm", g.ransac.inlier_mm,
                       "RANSAC inlier distance (mm; default: derived)"),
       [given](auto& o) { o.ransac.inlier_mm = given->ransac.inlier_mm; });
  flag(cmd->add_option("--ransac-iterations", g.ransac.iterations, "Hypotheses drawn"),
       [given](auto& o) { o.ransac.iterations = given->ransac.iterations; });
  flag(cmd->add_option("--seed", g.ransac.seed, "RANSAC seed"),
       [given](auto& o) { o.ransac.seed = given->ransac.seed; });
  flag(cmd->add_option("--lambda-geometric", g.icp.lambda_geometric,
                       "Colored ICP weight of the geometric term"),
       [given](auto& o) { o.icp.lambda_geometric = given->icp.lambda_geometric; });
  flag(cmd->add_option("--min-fitness", g.min_fitness,
                       "Share of the cloud's points on the model a success needs (0.5)"),
       [given](auto& o) { o.min_fitness = given->min_fitness; });
  AddThreadsOption(cmd, &a->threads);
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
