// The registration scheme on the twin. Frames: `skull` (the model's), lm (the linear model's
// reconstruction frame: x, y from the left image, z from disparity; sheared by phi) and the
// desheared lm frame (x from the mean of the left and right columns). Registration estimates
// lm_from_skull; the ground truth in lm is the exact cam_left_from_skull pushed through the
// exact projections and the calibrated linear model, then fitted by the best rigid transform.
#include "validation/registration.hpp"

#include <unistd.h>

#include <Eigen/Dense>
#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/registration/frames.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "sim/camera.hpp"
#include "sim/skull.hpp"
#include "validation/open3d_reference.hpp"
#include "validation/report.hpp"
#include "validation/stats.hpp"
#include "validation/twin_calibration.hpp"

namespace twin::validation {

sim::Scene LoadSceneArgs(const SceneArgs& a);

namespace {
namespace fs = std::filesystem;
constexpr double kDeg = std::numbers::pi / 180;

Eigen::Matrix3d RotationXyzDeg(const Eigen::Vector3d& r) {
  // Extrinsic x, then y, then z, as the scene poses.
  return (Eigen::AngleAxisd(r.z() * kDeg, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(r.y() * kDeg, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(r.x() * kDeg, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

nlohmann::json Matrix(const Eigen::Isometry3d& t) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 4; ++r) {
    rows.push_back({t.matrix()(r, 0), t.matrix()(r, 1), t.matrix()(r, 2), t.matrix()(r, 3)});
  }
  return rows;
}

nlohmann::json ResultJson(const pipeline::RegistrationResult& r) {
  return {{"success", r.success},
          {"reason", r.reason},
          {"target_from_source", Matrix(r.target_from_source)},
          {"initial_target_from_source", Matrix(r.initial_target_from_source)},
          {"fitness", r.fitness},
          {"inlier_rmse_mm", r.inlier_rmse_mm},
          {"iterations", {{"ransac", r.ransac_iterations}, {"icp", r.icp_iterations}}},
          {"correspondences", r.correspondences},
          {"ransac_inliers", r.ransac_inliers},
          {"starts_tried", r.starts_tried},
          {"points", {{"source", r.source_points}, {"target", r.target_points}}},
          {"time_ms", {{"ransac", r.ransac_ms}, {"icp", r.icp_ms}, {"total", r.total_ms}}}};
}

double RotationErrorDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return std::acos(std::clamp(((a * b.transpose()).trace() - 1) / 2, -1.0, 1.0)) / kDeg;
}

io::ColoredCloud CloudA(uint64_t seed, double spacing_mm) {
  const sim::LabeledCloud a =
      sim::SampleCloudA(sim::SkullModel(sim::SkullParams::FromSeed(seed)), spacing_mm);
  io::ColoredCloud c;
  c.points_mm = a.points_mm;
  c.labels = a.labels;
  for (uint8_t l : a.labels) c.rgb.push_back(io::LabelColor8(l));
  return c;
}

// Where the linear model puts a left-camera point, given its exact disparity.
struct LmMapper {
  const sim::StereoRig& rig;
  const pipeline::LinearModel& m;
  bool deshear = false;
  bool Map(const Eigen::Vector3d& p_in_left, Eigen::Vector3d* out) const {
    Eigen::Vector2d l, r;
    if (!sim::ProjectToPixel(rig.intrinsics(sim::Side::kLeft), p_in_left, &l)) return false;
    if (!sim::ProjectToPixel(rig.intrinsics(sim::Side::kRight), rig.right_from_left() * p_in_left,
                             &r))
      return false;
    *out = pipeline::LmPoint(m, l.x(), l.y(), l.x() - r.x(), {true, deshear});
    return true;
  }
};

// The best rigid lm_from_skull for the exact mapping of the model's points; `rms` says how far
// the lm frame is from rigid over the skull.
Eigen::Isometry3d TruthInLm(const LmMapper& map, const Eigen::Isometry3d& cam_left_from_skull,
                            const io::ColoredCloud& model, double* rms) {
  std::vector<Eigen::Vector3d> src, dst;
  for (size_t i = 0; i < model.points_mm.size(); i += 7) {
    const Eigen::Vector3d p = model.points_mm[i].cast<double>();
    Eigen::Vector3d q;
    if (map.Map(cam_left_from_skull * p, &q)) {
      src.push_back(p);
      dst.push_back(q);
    }
  }
  Eigen::Matrix3Xd s(3, src.size()), d(3, dst.size());
  for (size_t i = 0; i < src.size(); ++i) {
    s.col(i) = src[i];
    d.col(i) = dst[i];
  }
  Eigen::Isometry3d t;
  t.matrix() = Eigen::umeyama(s, d, false);
  double ss = 0;
  for (size_t i = 0; i < src.size(); ++i) ss += (t * src[i] - dst[i]).squaredNorm();
  *rms = std::sqrt(ss / std::max<size_t>(1, src.size()));
  return t;
}

struct Summary {
  double mean = 0, std = 0, median = 0, max = 0;
};
Summary Summarise(const std::vector<double>& v) {
  Summary s;
  if (v.empty()) return {NAN, NAN, NAN, NAN};
  for (double x : v) s.mean += x / v.size();
  for (double x : v) s.std += (x - s.mean) * (x - s.mean) / std::max<size_t>(1, v.size() - 1);
  s.std = std::sqrt(s.std);
  s.median = Median(v);
  s.max = *std::max_element(v.begin(), v.end());
  return s;
}
nlohmann::json ToJson(const Summary& s) {
  return {{"mean", s.mean}, {"std", s.std}, {"median", s.median}, {"max", s.max}};
}

// Per-frame scores of one method in one case.
struct Track {
  std::vector<double> e_t, e_r, ms, bregma, lambda, rim;
  std::vector<double> cam_e_t, cam_e_r, cam_rim;  // end to end, left camera frame
  std::vector<int> frames;                        // of the successful registrations
  std::vector<std::string> failures;              // "frame N: reason"
};

struct Case {
  std::string name;
  io::ColoredCloud model;
  std::map<std::string, std::unique_ptr<pipeline::PreparedModel>> prepared;
  std::map<std::string, Track> tracks;
  std::vector<Eigen::Vector3d> rim_model;  // the plan on the model, skull frame
  Eigen::Vector3d lambda_model;
  std::unique_ptr<sim::SkullModel> surface;  // the model's analytic surface (for the plan)
};

// The default plan of `mscs-twin skull`: centre (2, -2) mm from bregma, radius 1.5 mm.
const Eigen::Vector2d kCraniotomyCenterMm(2, -2);
constexpr double kCraniotomyRadiusMm = 1.5;

std::vector<Eigen::Vector3d> PlanRim(const sim::SkullModel& s) {
  std::vector<Eigen::Vector3d> rim;
  for (int k = 0; k < 72; ++k) {
    const double a = 5.0 * k * kDeg;
    const double x = kCraniotomyCenterMm.x() + kCraniotomyRadiusMm * std::cos(a),
                 y = kCraniotomyCenterMm.y() + kCraniotomyRadiusMm * std::sin(a);
    rim.emplace_back(x, y, s.OuterHeight(x, y));
  }
  return rim;
}

const char* const kMethods[] = {"R", "R+Cs", "R+Co", "R+Cs+Co"};
// R+Cs+Co on the sheared lm frame, and with class-blind ICP correspondences.
const char* const kVariants[] = {"R+Cs+Co sheared", "R+Cs+Co any-class"};

pipeline::RegistrationOptions VariantOptions(const std::string& name);

// The scene given, else the built-in skull sequence.
sim::Scene SequenceScene(const SceneArgs& a) {
  return a.scene ? LoadSceneArgs(a) : sim::LoadSequenceScene(a.overrides);
}

// The specimen: the last object of type skull.
int SkullIndex(const sim::Scene& scene) {
  int index = -1;
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    if (scene.objects[i].kind == sim::ObjectKind::kSkull) index = static_cast<int>(i);
  }
  if (index < 0) throw InputError(fmt::format("{}: no object of type skull", scene.source));
  return index;
}

nlohmann::json TrackJson(const Track& t, int frames) {
  nlohmann::json j = {{"e_t_mm", ToJson(Summarise(t.e_t))},
                      {"e_r_deg", ToJson(Summarise(t.e_r))},
                      {"ms", ToJson(Summarise(t.ms))},
                      {"bregma_mm", ToJson(Summarise(t.bregma))},
                      {"lambda_mm", ToJson(Summarise(t.lambda))},
                      {"rim_mm", ToJson(Summarise(t.rim))},
                      {"camera",
                       {{"e_t_mm", ToJson(Summarise(t.cam_e_t))},
                        {"e_r_deg", ToJson(Summarise(t.cam_e_r))},
                        {"rim_mm", ToJson(Summarise(t.cam_rim))}}},
                      {"successes", t.e_t.size()},
                      {"frames", frames},
                      {"failures", t.failures}};
  // Outliers: beyond Q3 + 3 IQR of e_t or of e_r.
  nlohmann::json out = nlohmann::json::array();
  const double q1t = Percentile(t.e_t, 0.25), q3t = Percentile(t.e_t, 0.75);
  const double q1r = Percentile(t.e_r, 0.25), q3r = Percentile(t.e_r, 0.75);
  for (size_t i = 0; i < t.e_t.size(); ++i) {
    if (t.e_t[i] > q3t + 3 * (q3t - q1t) || t.e_r[i] > q3r + 3 * (q3r - q1r)) {
      out.push_back({{"frame", t.frames[i]}, {"e_t_mm", t.e_t[i]}, {"e_r_deg", t.e_r[i]}});
    }
  }
  j["outliers"] = out;
  return j;
}

void BoxPlot(const fs::path& path, const std::string& title, const std::string& y_label,
             const std::vector<std::pair<std::string, std::vector<double>>>& groups) {
  std::vector<Series> s;
  const cv::Scalar colors[] = {{180, 80, 0},  {0, 140, 0},   {0, 0, 200},  {160, 0, 160},
                               {120, 120, 0}, {0, 120, 200}, {80, 80, 80}, {200, 0, 80}};
  for (size_t g = 0; g < groups.size(); ++g) {
    const std::vector<double>& v = groups[g].second;
    if (v.empty()) continue;
    const double x = static_cast<double>(g + 1), q1 = Percentile(v, 0.25), q2 = Percentile(v, 0.5),
                 q3 = Percentile(v, 0.75);
    const double iqr = q3 - q1;
    double lo = q2, hi = q2;
    std::vector<double> ox, oy;
    for (double e : v) {
      if (e < q1 - 1.5 * iqr || e > q3 + 1.5 * iqr) {
        ox.push_back(x);
        oy.push_back(e);
      } else {
        lo = std::min(lo, e);
        hi = std::max(hi, e);
      }
    }
    const cv::Scalar c = colors[g % std::size(colors)];
    s.push_back({groups[g].first,
                 {x - 0.2, x + 0.2, x + 0.2, x - 0.2, x - 0.2},
                 {q1, q1, q3, q3, q1},
                 c,
                 true});
    s.push_back({"", {x - 0.2, x + 0.2}, {q2, q2}, c, true});
    s.push_back({"", {x, x}, {q3, hi}, c, true});
    s.push_back({"", {x, x}, {q1, lo}, c, true});
    if (!ox.empty()) s.push_back({"", ox, oy, c, false});
  }
  WritePlot(path, title, "method (legend order, left to right)", y_label, s);
}

}  // namespace

pipeline::RegistrationOptions MethodOptions(const std::string& name) {
  pipeline::RegistrationOptions o;
  const bool cs = name == "R+Cs" || name == "R+Cs+Co", co = name == "R+Co" || name == "R+Cs+Co";
  if (!cs && !co && name != "R") {
    throw InputError(fmt::format("unknown method '{}': R, R+Cs, R+Co or R+Cs+Co", name));
  }
  o.ransac.same_class = co;
  o.icp.colored = co;
  o.icp.same_class = co;
  o.ransac.constraint.enabled = cs;
  // The head holder: rostral up in the image and dorsal towards the cameras (lm_from_skull is a
  // half turn about x), within +-30 deg in the image and 20 deg of tilt.
  o.ransac.constraint.nominal = RotationXyzDeg({180, 0, 0});
  if (!co) {
    // Geometry alone on a smooth vault: FPFH needs a wide support and many draws to find any
    // consensus (measured: with 1.5 mm and 5000 draws it found none on the 3 frames tried).
    o.ransac.feature_radius_mm = 2.5;
    o.ransac.inlier_mm = 0.5;
    o.ransac.iterations = 50000;
  }
  return o;
}

namespace {
pipeline::RegistrationOptions VariantOptions(const std::string& name) {
  pipeline::RegistrationOptions o = MethodOptions("R+Cs+Co");
  if (name == "R+Cs+Co any-class") o.icp.same_class = false;
  if (name != "R+Cs+Co any-class" && name != "R+Cs+Co sheared") return MethodOptions(name);
  return o;
}
// The template case registers another individual's model: refined last around the planned site.
pipeline::RegistrationOptions CaseOptions(const std::string& name, bool template_case,
                                          const sim::SkullModel& model) {
  pipeline::RegistrationOptions o = VariantOptions(name);
  if (template_case) {
    // Fit the template where the plan is: the smallest circle holding bregma and the planned
    // craniotomy, plus 0.5 mm (it leaves lambda out, where the individual differs most).
    const Eigen::Vector2d c = kCraniotomyCenterMm;
    const double reach = c.norm() + kCraniotomyRadiusMm;
    const Eigen::Vector2d centre = c.normalized() * reach / 2;
    o.roi_center_mm = {centre.x(), centre.y(), model.OuterHeight(centre.x(), centre.y())};
    o.roi_radius_mm = reach / 2 + 0.5;
  }
  return o;
}
}  // namespace

void RunRegister(const RegisterArgs& a, const Log& print) {
  const io::ColoredCloud target = pipeline::ReadPly(a.cloud);
  const io::ColoredCloud source = pipeline::ReadPly(a.model);
  pipeline::RegistrationOptions o = a.options;
  if (a.nominal_rotation_deg.size() != 3) throw InputError("--nominal-rotation-deg takes 3 angles");
  o.ransac.constraint.nominal = RotationXyzDeg(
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

void RunRegistrationExperiment(const RegistrationExperimentArgs& a, const Log& log) {
  if (a.json.empty()) throw InputError("--json is required");
  a.sgbm.Check();
  const sim::Scene scene = SequenceScene(a.scene);
  for (const std::string& w : scene.warnings) log("warning: " + w);
  const int skull_index = SkullIndex(scene);
  const int specimen = scene.objects[skull_index].specimen_seed;
  const int frames = a.frames > 0 ? std::min(a.frames, scene.frames) : scene.frames;
  std::error_code ec;
  fs::create_directories(a.out_dir, ec);
  if (ec)
    throw InputError(
        fmt::format("cannot create output folder '{}': {}", a.out_dir.string(), ec.message()));

  const Calibrations cal = Calibrate(scene, a.sgbm, a.out_dir, true, log);
  const pipeline::LinearModel& lm = cal.linear;
  // The calibrated way back to the left camera, for the end-to-end errors (b): fitted over the
  // image region where the first frame's features are, as a user would for the site.
  pipeline::LmToCamera lm_to_cam, lm_to_cam_sheared;
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(lm);
  const sim::StereoRig rig(scene.rig);
  const LmMapper to_lm{rig, lm, false}, to_lm_desheared{rig, lm, true};

  // Cases: the specimen's own model, and the template registered to the individual.
  const sim::SkullModel specimen_model(sim::SkullParams::FromSeed(specimen));
  const std::vector<Eigen::Vector3d> rim_truth = PlanRim(specimen_model);
  const Eigen::Vector3d lambda_truth = specimen_model.Lambda() - specimen_model.Bregma();
  std::vector<Case> cases(2);
  for (int c = 0; c < 2; ++c) {
    const int seed = c == 0 ? specimen : a.template_seed;
    Case& k = cases[c];
    k.name = c == 0 ? "same_skull" : "template";
    k.model = CloudA(seed, a.cloud_a_spacing_mm);
    k.surface = std::make_unique<sim::SkullModel>(sim::SkullParams::FromSeed(seed));
    const sim::SkullModel& sm = *k.surface;
    k.rim_model = PlanRim(sm);
    k.lambda_model = sm.Lambda() - sm.Bregma();
    for (const char* m : kMethods) {
      k.prepared[m] =
          std::make_unique<pipeline::PreparedModel>(k.model, CaseOptions(m, c == 1, sm));
    }
    for (const char* v : kVariants) {
      k.prepared[v] =
          std::make_unique<pipeline::PreparedModel>(k.model, CaseOptions(v, c == 1, sm));
    }
  }
  log(fmt::format("registration: {} frames, specimen seed {}, template seed {}", frames, specimen,
                  a.template_seed));
  std::vector<std::vector<std::string>> rows;
  double fit_rms_sum = 0, fit_rms_desheared_sum = 0;
  auto renderer = sim::MakeEmbreeRenderer(scene);
  for (int f = 0; f < frames; ++f) {
    const sim::Frame frame = renderer->Render(f);
    if (f == 0) {
      const cv::Rect site = cv::boundingRect(frame.left().labels > 0);
      lm_to_cam = pipeline::FitLmToCamera(cal.pinhole, lm, true, 3.0, site);
      lm_to_cam_sheared = pipeline::FitLmToCamera(cal.pinhole, lm, false, 3.0, site);
      log(fmt::format("lm-to-camera affine fit over {}x{} px: {:.4f} mm RMS ({:.4f} sheared)",
                      site.width, site.height, lm_to_cam.fit_rms_mm, lm_to_cam_sheared.fit_rms_mm));
    }
    const Eigen::Isometry3d cam_left_from_skull = frame.cam_left_from_object[skull_index];
    const cv::Mat d = pipeline::ComputeDisparity(
        pipeline::ToGray8(frame.left().rgb, "left"),
        align.Apply(pipeline::ToGray8(frame.right().rgb, "right")), a.sgbm);
    double rms = 0, rms_d = 0;
    const Eigen::Isometry3d truth = TruthInLm(to_lm, cam_left_from_skull, cases[0].model, &rms);
    const Eigen::Isometry3d truth_d =
        TruthInLm(to_lm_desheared, cam_left_from_skull, cases[0].model, &rms_d);
    fit_rms_sum += rms;
    fit_rms_desheared_sum += rms_d;
    const io::ColoredCloud cloud_b =
        pipeline::MaskedCloud(lm, d, frame.left().labels, {true, false});
    const io::ColoredCloud cloud_b_d =
        pipeline::MaskedCloud(lm, d, frame.left().labels, {true, true});
    if (f == 0) io::WritePly(a.out_dir / "cloud_b_frame0.ply", cloud_b_d);
    std::string line = fmt::format("frame {}/{}:", f + 1, frames);
    for (Case& k : cases) {
      for (const auto& [name, prepared] : k.prepared) {
        const bool desheared = name != "R+Cs+Co sheared";
        const pipeline::RegistrationResult r =
            pipeline::Register(*prepared, desheared ? cloud_b_d : cloud_b,
                               CaseOptions(name, k.name == "template", *k.surface));
        Track& t = k.tracks[name];
        const LmMapper& map = desheared ? to_lm_desheared : to_lm;
        const Eigen::Isometry3d& gt = desheared ? truth_d : truth;
        if (!r.success) {
          t.failures.push_back(fmt::format("frame {}: {}", f, r.reason));
          rows.push_back({fmt::format("{}", f), k.name, name, "0", "", "", "", "", "",
                          fmt::format("{:.2f}", r.total_ms), "", "", ""});
          continue;
        }
        const Eigen::Isometry3d& est = r.target_from_source;
        const double e_t = (est.translation() - gt.translation()).norm();
        const double e_r = RotationErrorDeg(est.linear(), gt.linear());
        // Landmark errors against the exact lm position of the specimen's own points.
        // Every point the scene puts in front of the cameras maps; NaN marks one that did not.
        Eigen::Vector3d q;
        auto map_or_nan = [&](const Eigen::Vector3d& p_in_left) {
          if (!map.Map(p_in_left, &q)) q = Eigen::Vector3d::Constant(NAN);
        };
        map_or_nan(cam_left_from_skull * Eigen::Vector3d::Zero());
        // The bregma error along the skull's axes (x right, y rostral, z dorsal).
        const Eigen::Vector3d d_b = gt.linear().transpose() * (est * Eigen::Vector3d::Zero() - q);
        const double e_b = d_b.norm();
        map_or_nan(cam_left_from_skull * lambda_truth);
        const double e_l = (est * k.lambda_model - q).norm();
        double e_rim = 0;
        for (size_t i = 0; i < rim_truth.size(); ++i) {
          map_or_nan(cam_left_from_skull * rim_truth[i]);
          e_rim += (est * k.rim_model[i] - q).norm() / rim_truth.size();
        }
        // (b) End to end: the pose through the calibrated lm-to-camera map, against the exact
        // cam_left_from_skull.
        const Eigen::Affine3d& a_cam = (desheared ? lm_to_cam : lm_to_cam_sheared).cam_left_from_lm;
        const Eigen::Matrix3d r_cam = pipeline::NearestRotation(a_cam.linear() * est.linear());
        const Eigen::Vector3d t_cam = a_cam * est.translation();
        t.cam_e_t.push_back((t_cam - cam_left_from_skull.translation()).norm());
        t.cam_e_r.push_back(RotationErrorDeg(r_cam, cam_left_from_skull.linear()));
        double cam_rim = 0;
        for (size_t i = 0; i < rim_truth.size(); ++i) {
          cam_rim += (a_cam * (est * k.rim_model[i]) - cam_left_from_skull * rim_truth[i]).norm() /
                     rim_truth.size();
        }
        t.cam_rim.push_back(cam_rim);
        t.e_t.push_back(e_t);
        t.e_r.push_back(e_r);
        t.ms.push_back(r.total_ms);
        t.bregma.push_back(e_b);
        t.lambda.push_back(e_l);
        t.rim.push_back(e_rim);
        t.frames.push_back(f);
        rows.push_back({fmt::format("{}", f), k.name, name, "1", fmt::format("{:.5f}", e_t),
                        fmt::format("{:.4f}", e_r), fmt::format("{:.5f}", e_b),
                        fmt::format("{:.5f}", e_l), fmt::format("{:.5f}", e_rim),
                        fmt::format("{:.2f}", r.total_ms), fmt::format("{:.5f}", d_b.x()),
                        fmt::format("{:.5f}", d_b.y()), fmt::format("{:.5f}", d_b.z())});
        if (name == std::string("R+Cs+Co")) {
          line += fmt::format(" {} e_t {:.3f} mm e_r {:.2f} deg ({:.0f} ms);", k.name, e_t, e_r,
                              r.total_ms);
        }
      }
    }
    log(line);
  }
  nlohmann::json j;
  for (Case& k : cases) {
    nlohmann::json& dst = k.name == "same_skull" ? j : j["template"];
    for (const char* m : kMethods) dst["methods"][m] = TrackJson(k.tracks[m], frames);
    dst["sheared"]["R+Cs+Co"] = TrackJson(k.tracks["R+Cs+Co sheared"], frames);
    dst["any_class_icp"]["R+Cs+Co"] = TrackJson(k.tracks["R+Cs+Co any-class"], frames);
    dst["model_points"] = k.model.points_mm.size();
  }
  j["template"]["seed"] = a.template_seed;
  j["specimen_seed"] = specimen;
  j["frames"] = frames;
  j["lm_to_camera"] = {
      {"fit_rms_mm", lm_to_cam.fit_rms_mm},
      {"fit_rms_sheared_mm", lm_to_cam_sheared.fit_rms_mm},
      {"cam_left_from_lm", Matrix(Eigen::Isometry3d(lm_to_cam.cam_left_from_lm.matrix()))},
      {"pinhole_rms_px", cal.pinhole.rms}};
  j["lm_rigid_fit_rms_mm"] = fit_rms_sum / frames;
  j["lm_desheared_rigid_fit_rms_mm"] = fit_rms_desheared_sum / frames;
  j["calibration"] = cal.report;
  j["pose_frame"] =
      "errors in the desheared linear-model frame (x from the mean of the left and right columns; "
      "'sheared': the plain lm frame), mm, against the exact pose mapped into it; landmark errors "
      "against the exact positions of the specimen's points in that frame";
  io::WriteJsonAtomic(a.json, j);
  WriteCsv(a.out_dir / "registration.csv",
           {"frame", "case", "method", "success", "e_t_mm", "e_r_deg", "bregma_mm", "lambda_mm",
            "rim_mm", "ms", "bregma_dx_mm", "bregma_dy_mm", "bregma_dz_mm"},
           rows);
  for (const Case& k : cases) {
    std::vector<std::pair<std::string, std::vector<double>>> gt, gr;
    for (const char* m : kMethods) {
      gt.emplace_back(m, k.tracks.at(m).e_t);
      gr.emplace_back(m, k.tracks.at(m).e_r);
    }
    BoxPlot(a.out_dir / fmt::format("registration_box_e_t_{}.png", k.name),
            fmt::format("Translational error, {} ({} frames)", k.name, frames), "e_t (mm)", gt);
    BoxPlot(a.out_dir / fmt::format("registration_box_e_r_{}.png", k.name),
            fmt::format("Rotational error, {} ({} frames)", k.name, frames), "e_r (deg)", gr);
    std::vector<Series> per_frame;
    const cv::Scalar colors[] = {{180, 80, 0}, {0, 140, 0}, {0, 0, 200}, {160, 0, 160}};
    int c = 0;
    for (const char* m : kMethods) {
      const Track& t = k.tracks.at(m);
      std::vector<double> x(t.frames.begin(), t.frames.end());
      per_frame.push_back({m, x, t.e_t, colors[c++], true});
    }
    WritePlot(a.out_dir / fmt::format("registration_frames_{}.png", k.name),
              fmt::format("Translational error per frame, {}", k.name), "frame", "e_t (mm)",
              per_frame);
  }
  for (const Case& k : cases) {
    log(fmt::format("{}:", k.name));
    log(fmt::format("  {:<18} {:>17} {:>17} {:>9} {:>8} {:>14}", "method", "e_t mm (mean±std)",
                    "e_r deg (mean±std)", "ms/frame", "success", "camera e_t mm"));
    for (const char* m : {"R", "R+Cs", "R+Co", "R+Cs+Co", "R+Cs+Co sheared", "R+Cs+Co any-class"}) {
      const Track& t = k.tracks.at(m);
      const Summary st = Summarise(t.e_t), sr = Summarise(t.e_r), sm = Summarise(t.ms);
      log(fmt::format(
          "  {:<18} {:>8.3f} ± {:<6.3f} {:>8.2f} ± {:<6.2f} {:>9.1f} {:>4}/{} {:>14.3f}", m,
          st.mean, st.std, sr.mean, sr.std, sm.median, t.e_t.size(), frames,
          Summarise(t.cam_e_t).mean));
    }
  }
  log(
      fmt::format("report: {}, {}/registration.csv, {}/registration_box_e_t_*.png, "
                  "{}/registration_frames_*.png",
                  a.json.string(), a.out_dir.string(), a.out_dir.string(), a.out_dir.string()));
}

void RunBenchRegister(const BenchRegisterArgs& a, const Log& log) {
  if (a.repeats < 1) throw InputError(fmt::format("--repeats must be >= 1, got {}", a.repeats));
  const sim::Scene scene = SequenceScene(a.scene);
  const int skull_index = SkullIndex(scene);
  const fs::path tmp = fs::temp_directory_path() / fmt::format("mscs_bench_reg_{}", ::getpid());
  fs::create_directories(tmp);
  pipeline::SgbmOptions sgbm;
  const Calibrations cal = Calibrate(scene, sgbm, tmp, false, [](const std::string&) {});
  fs::remove_all(tmp);
  sim::Frame frame;
  RenderPair(scene, 0, &frame);
  const cv::Mat d = pipeline::ComputeDisparity(
      pipeline::ToGray8(frame.left().rgb, "left"),
      pipeline::MakeRowAlignment(cal.linear).Apply(pipeline::ToGray8(frame.right().rgb, "right")),
      sgbm);
  const io::ColoredCloud b =
      pipeline::MaskedCloud(cal.linear, d, frame.left().labels, {true, true});
  const io::ColoredCloud model = CloudA(scene.objects[skull_index].specimen_seed, 0.05);
  const pipeline::RegistrationOptions o = MethodOptions("R+Cs+Co");
  std::unique_ptr<pipeline::PreparedModel> prepared;
  const double prep_s =
      Seconds([&] { prepared = std::make_unique<pipeline::PreparedModel>(model, o); });
  std::vector<double> total, ransac, icp;
  pipeline::RegistrationResult r;
  for (int i = 0; i < a.repeats + 1; ++i) {
    r = pipeline::Register(*prepared, b, o);
    if (i == 0) continue;  // warm-up
    total.push_back(r.total_ms);
    ransac.push_back(r.ransac_ms);
    icp.push_back(r.icp_ms);
  }
  const sim::StereoRig rig(scene.rig);
  double rms = 0;
  const Eigen::Isometry3d gt =
      TruthInLm({rig, cal.linear, true}, frame.cam_left_from_object[skull_index], model, &rms);

  // ICP alone, ours and Open3D's, on the same thinned clouds from the same RANSAC start: both
  // class-blind (Open3D has no class rule), same lambda, stages and iterations. Target normals
  // and gradients are prepared outside the timing for both (ours once per model).
  pipeline::RegistrationOptions blind = o;
  blind.icp.same_class = false;
  const io::ColoredCloud fine_b = pipeline::VoxelDownsample(b, o.icp_voxel_mm);
  const io::ColoredCloud fine_a = pipeline::VoxelDownsample(model, o.icp_voxel_mm);
  std::unique_ptr<pipeline::IcpTarget> target_holder;
  const double target_prep_ms = 1e3 * Seconds([&] {
                                  target_holder = std::make_unique<pipeline::IcpTarget>(
                                      fine_a, o.icp_normal_radius_mm, o.source_viewpoint);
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
                           o.icp_normal_radius_mm, o.source_viewpoint);
    if (!o3d.available) break;
    o3d_ms.push_back(o3d.ms);
  }
  auto pose_errors = [&](const Eigen::Isometry3d& model_from_cloud) {
    const Eigen::Isometry3d est = model_from_cloud.inverse();
    return std::make_pair((est.translation() - gt.translation()).norm(),
                          RotationErrorDeg(est.linear(), gt.linear()));
  };
  const auto [ours_t, ours_r] = pose_errors(ours);
  nlohmann::json j;
  j["register"] = {{"ms", Median(total)},
                   {"ransac_ms", Median(ransac)},
                   {"icp_ms", Median(icp)},
                   {"model_prepare_ms", prep_s * 1e3},
                   {"success", r.success},
                   {"e_t_mm", (r.target_from_source.translation() - gt.translation()).norm()},
                   {"e_r_deg", RotationErrorDeg(r.target_from_source.linear(), gt.linear())},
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
      fmt::format("register: {:.1f} ms median (RANSAC {:.1f}, ICP {:.1f}); model prepared once in "
                  "{:.0f} ms; e_t {:.3f} mm, e_r {:.2f} deg",
                  Median(total), Median(ransac), Median(icp), prep_s * 1e3,
                  j["register"]["e_t_mm"].get<double>(), j["register"]["e_r_deg"].get<double>()));
}

}  // namespace twin::validation
