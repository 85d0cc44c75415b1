// The registration scheme on the twin. Registration estimates lm'_from_skull; the ground truth in
// lm' is the exact cam_left_from_skull pushed through the exact projections and the calibrated
// linear model, then fitted by the best rigid transform (ground_truth.hpp).
#include "validation/experiments/registration.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <optional>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/registration/presets.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "sim/skull.hpp"
#include "sim/specimen.hpp"
#include "validation/bag/frame_bag.hpp"
#include "validation/experiments/twin_calibration.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/report/csv.hpp"
#include "validation/report/plot.hpp"
#include "validation/report/stats.hpp"
#include "validation/score/score.hpp"

namespace twin::validation {
namespace {
namespace fs = std::filesystem;
using report::Percentile;
using report::Summarise;
using report::Summary;
using report::ToJson;

// One model registered over the sequence: the specimen's own (same_skull) or the template's.
struct Case {
  std::string name;
  io::ColoredCloud model;
  // Per method or variant: the options and the model prepared with them.
  std::map<std::string, pipeline::RegistrationOptions> options;
  std::map<std::string, std::unique_ptr<pipeline::PreparedModel>> prepared;
  std::map<std::string, RegistrationTrack> tracks;
  std::map<std::string, std::map<int, std::optional<Eigen::Isometry3d>>> estimates;  // lm' or lm
  std::vector<Eigen::Vector3d> rim_model;  // the plan on the model, skull frame
  Eigen::Vector3d lambda_model;
  std::string source;
};

const char* const kMethods[] = {"R", "R+Cs", "R+Co", "R+Cs+Co"};
// R+Cs+Co on the sheared lm frame, and with class-blind ICP correspondences.
const char* const kVariants[] = {"R+Cs+Co sheared", "R+Cs+Co any-class"};

nlohmann::json TrackJson(const RegistrationTrack& t, int frames) {
  nlohmann::json j = {{"e_t_mm", ToJson(Summarise(t.e_t_mm))},
                      {"e_r_deg", ToJson(Summarise(t.e_r_deg))},
                      {"ms", ToJson(Summarise(t.ms))},
                      {"bregma_mm", ToJson(Summarise(t.bregma_mm))},
                      {"lambda_mm", ToJson(Summarise(t.lambda_mm))},
                      {"rim_mm", ToJson(Summarise(t.rim_mm))},
                      {"camera",
                       {{"e_t_mm", ToJson(Summarise(t.cam_e_t_mm))},
                        {"e_r_deg", ToJson(Summarise(t.cam_e_r_deg))},
                        {"rim_mm", ToJson(Summarise(t.cam_rim_mm))}}},
                      {"successes", t.successes()},
                      {"frames", frames},
                      {"failures", t.failures}};
  // Outliers: beyond Q3 + 3 IQR of e_t or of e_r.
  nlohmann::json out = nlohmann::json::array();
  const double q1t = Percentile(t.e_t_mm, 0.25), q3t = Percentile(t.e_t_mm, 0.75);
  const double q1r = Percentile(t.e_r_deg, 0.25), q3r = Percentile(t.e_r_deg, 0.75);
  for (size_t i = 0; i < t.successes(); ++i) {
    if (t.e_t_mm[i] > q3t + 3 * (q3t - q1t) || t.e_r_deg[i] > q3r + 3 * (q3r - q1r)) {
      out.push_back({{"frame", t.frames[i]}, {"e_t_mm", t.e_t_mm[i]}, {"e_r_deg", t.e_r_deg[i]}});
    }
  }
  j["outliers"] = out;
  return j;
}

// Box plots of e_t and e_r per method, and e_t per frame (a method's line breaks where it failed).
void WritePlots(const RegistrationExperimentResult& res, const fs::path& dir) {
  for (const RegistrationCaseResult& k : res.cases) {
    report::BoxPlot bt{fmt::format("Translational error, {} ({} frames)", k.name, res.frames),
                       "method",
                       "e_t (mm)",
                       {}};
    report::BoxPlot br{fmt::format("Rotational error, {} ({} frames)", k.name, res.frames),
                       "method",
                       "e_r (deg)",
                       {}};
    report::LinePlot pf{
        fmt::format("Translational error per frame, {}", k.name), "frame", "e_t (mm)", {}};
    for (const char* m : kMethods) {
      if (!k.tracks.count(m)) continue;
      const RegistrationTrack& t = k.tracks.at(m);
      bt.groups.push_back({m, t.e_t_mm});
      br.groups.push_back({m, t.e_r_deg});
      // NaN at the failed frames, so that no line joins successes across them.
      std::vector<double> x, y;
      size_t next = 0;
      for (int f = 0; f < res.frames; ++f) {
        x.push_back(f);
        const bool ok = next < t.frames.size() && t.frames[next] == f;
        y.push_back(ok ? t.e_t_mm[next++] : std::numeric_limits<double>::quiet_NaN());
      }
      pf.series.push_back({m, x, y, report::Series::Style::kLinesPoints});
    }
    report::WriteBoxPlot(dir / fmt::format("registration_box_e_t_{}.png", k.name), bt);
    report::WriteBoxPlot(dir / fmt::format("registration_box_e_r_{}.png", k.name), br);
    report::WriteLinePlot(dir / fmt::format("registration_frames_{}.png", k.name), pf);
  }
}

}  // namespace

void RegistrationExperimentOptions::Check() const {
  sgbm.Check();
  if (frames < 0)
    throw InputError(
        fmt::format("RegistrationExperimentOptions.frames must be >= 0, got {}", frames));
  if (template_seed < 0) {
    throw InputError(fmt::format("RegistrationExperimentOptions.template_seed must be >= 0, got {}",
                                 template_seed));
  }
  if (!(cloud_a_spacing_mm >= 0.01))
    throw InputError("RegistrationExperimentOptions.cloud_a_spacing_mm must be >= 0.01");
  if (out_dir.empty()) throw InputError("RegistrationExperimentOptions.out_dir is empty");
  if (icp_gradient_neighbours < -1 ||
      (icp_gradient_neighbours > 0 &&
       static_cast<size_t>(icp_gradient_neighbours) < pipeline::kMinIcpGradientNeighbours)) {
    throw InputError(
        fmt::format("--icp-gradient-neighbours must be -1 (all), 0 (the default) or >= {}, got {}",
                    pipeline::kMinIcpGradientNeighbours, icp_gradient_neighbours));
  }
  for (const std::string& m : methods) {
    bool known = false;
    for (const char* k : kMethods) known |= m == k;
    for (const char* k : kVariants) known |= m == k;
    if (!known) {
      throw InputError(fmt::format(
          "unknown method '{}': R, R+Cs, R+Co, R+Cs+Co, 'R+Cs+Co sheared', 'R+Cs+Co any-class'",
          m));
    }
  }
}

bool RegistrationExperimentOptions::Runs(const std::string& method) const {
  return methods.empty() || std::find(methods.begin(), methods.end(), method) != methods.end();
}

const RegistrationTrack& RegistrationExperimentResult::Track(const std::string& case_name,
                                                             const std::string& method) const {
  for (const RegistrationCaseResult& c : cases) {
    if (c.name == case_name) return c.tracks.at(method);
  }
  throw std::out_of_range("no case " + case_name);
}

int SkullIndex(const sim::Scene& scene) {
  int index = -1;
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    if (scene.objects[i].kind == sim::ObjectKind::kSkull) index = static_cast<int>(i);
  }
  if (index < 0) {
    throw InputError(fmt::format(
        "{}: no object of type skull (a skull mesh with landmarks: type skull with mesh: {{path, "
        "bregma, lambda}}, ct: or folder:)",
        scene.source));
  }
  return index;
}

namespace {
// The variants are R+Cs+Co on the sheared lm frame (same options, another cloud) and with
// class-blind ICP correspondences.
pipeline::RegistrationOptions VariantOptions(const std::string& name) {
  if (name == "R+Cs+Co sheared") return pipeline::RegistrationPreset("R+Cs+Co");
  pipeline::RegistrationOptions o =
      pipeline::RegistrationPreset(name == "R+Cs+Co any-class" ? "R+Cs+Co" : name);
  if (name == "R+Cs+Co any-class") o.icp_classes = pipeline::ClassRule::kOff;
  return o;
}
// The template case registers another individual's model: refined last around the planned site.
pipeline::RegistrationOptions CaseOptions(const std::string& name, bool template_case,
                                          const sim::SkullSurface& model,
                                          const CraniotomyPlan& plan) {
  pipeline::RegistrationOptions o = VariantOptions(name);
  if (template_case) {
    // Fit the template where the plan is: the smallest circle holding bregma and the planned
    // craniotomy, plus 0.5 mm (it leaves lambda out, where the individual differs most).
    const Eigen::Vector2d c = plan.center_mm;
    const double reach = c.norm() + plan.radius_mm;
    const Eigen::Vector2d centre = c.normalized() * reach / 2;
    o.roi_center_mm = {centre.x(), centre.y(), model.OuterHeight(centre.x(), centre.y())};
    o.roi_radius_mm = reach / 2 + 0.5;
  }
  return o;
}

// What the registration checked, for the CSV.
void AppendChecks(const pipeline::RegistrationResult& r, std::vector<std::string>* row) {
  row->push_back(fmt::format("{:.4f}", r.fitness));
  row->push_back(fmt::format("{:.5f}", r.inlier_rmse_mm));
  row->push_back(fmt::format("{}", r.starts_tried));
  row->push_back(pipeline::SecondOpinionName(r.second_opinion));
  row->push_back(r.second_fitness < 0 ? "" : fmt::format("{:.4f}", r.second_fitness));
  row->push_back(r.second_distance_mm < 0 ? "" : fmt::format("{:.4f}", r.second_distance_mm));
  row->push_back(r.roi_fitness < 0 ? "" : fmt::format("{:.4f}", r.roi_fitness));
  row->push_back(r.roi_fitness < 0 ? "" : r.roi_wide ? "1" : "0");
}

// The template case's skull.
struct TemplateSkull {
  std::shared_ptr<const sim::SkullSurface> surface;
  Eigen::Vector3d lambda;
  std::string source;
};

// The template case's skull: a folder written by `mscs-twin skull`, or a procedural one.
TemplateSkull LoadTemplate(const RegistrationExperimentOptions& a) {
  TemplateSkull tmpl;
  if (!a.template_dir.empty()) {
    sim::SkullSpecimen t = sim::FolderSpecimen(a.template_dir);
    tmpl.surface = t.surface;
    tmpl.lambda = t.landmarks.at("lambda") - t.landmarks.at("bregma");
    tmpl.source = a.template_dir.string();
  } else {
    auto m = std::make_shared<sim::SkullModel>(sim::SkullParams::FromSeed(a.template_seed));
    tmpl.lambda = m->Lambda() - m->Bregma();
    tmpl.surface = m;
    tmpl.source = fmt::format("procedural seed {}", a.template_seed);
  }
  return tmpl;
}

// Fills the two cases (same_skull, template): each model prepared for every method and variant
// that runs, and writes each model.
void PrepareCases(const RegistrationExperimentOptions& a, const sim::SkullSpecimen& specimen,
                  const TemplateSkull& tmpl, const CraniotomyPlan& plan,
                  const Eigen::Vector3d& lambda_truth, std::vector<Case>& cases) {
  for (int c = 0; c < 2; ++c) {
    Case& k = cases[c];
    k.name = c == 0 ? "same_skull" : "template";
    const sim::SkullSurface& sm = c == 0 ? *specimen.surface : *tmpl.surface;
    k.source = c == 0 ? specimen.source : tmpl.source;
    k.model = CloudA(sm, a.cloud_a_spacing_mm);
    k.rim_model = plan.Rim(sm);
    k.lambda_model = c == 0 ? lambda_truth : tmpl.lambda;
    auto prepare = [&](const char* m) {
      k.options[m] = CaseOptions(m, c == 1, sm, plan);
      k.options[m].model.icp_gradient_neighbours = a.icp_gradient_neighbours;
      k.prepared[m] = std::make_unique<pipeline::PreparedModel>(k.model, k.options[m]);
    };
    for (const char* m : kMethods) {
      if (a.Runs(m)) prepare(m);
    }
    for (const char* v : kVariants) {
      if (a.Runs(v)) prepare(v);
    }
    // The model each case's estimates place, for `mscs-twin view` and other programs.
    io::WritePly(a.out_dir / fmt::format("cloud_a_{}.ply", k.name), k.model);
  }
}

// What the frame loop shares: its inputs, the calibrated maps, the truth, and what it gathers.
struct Sequence {
  const RegistrationExperimentOptions& a;
  const Log& log;
  const int skull_index, frames;
  const std::vector<BagTruthFrame>& bag_frames;
  const Calibrations& cal;
  const pipeline::RowAlignment& align;
  const sim::StereoRig& rig;
  const LmMapper &to_lm, &to_lm_desheared;
  const std::vector<Eigen::Vector3d>& rim_truth;
  const Eigen::Vector3d& lambda_truth;
  std::vector<Case>& cases;
  // Gathered over the frames.
  // The calibrated way back to the left camera, for the end-to-end errors (b): fitted over the
  // image region where the first frame's features are, as a user would for the site.
  pipeline::LmToCamera lm_to_cam{}, lm_to_cam_sheared{};
  std::vector<std::vector<std::string>> rows{};
  double fit_rms_sum = 0, fit_rms_desheared_sum = 0;
  nlohmann::json truth_poses = nlohmann::json::array();  // lm'_from_specimen per frame
  std::optional<pipeline::Segmenter> segmenter{};
  pipeline::SegmentationScores seg_scores{};
};

// One frame's inputs to every registration: the exact pose, the truth in lm and lm', Cloud B.
struct FrameInputs {
  Eigen::Isometry3d cam_left_from_skull, truth, truth_d;
  io::ColoredCloud cloud_b, cloud_b_d;
};

// Renders frame f (or takes the bag's), segments it, fits lm-to-camera on the first, and makes
// its truth and Cloud B.
FrameInputs PrepareFrame(Sequence& s, sim::Renderer& renderer, int f) {
  const RegistrationExperimentOptions& a = s.a;
  const pipeline::LinearModel& lm = s.cal.linear;
  // A rendered frame, or the bag's: the pair, the exact labels and the skull's pose.
  sim::Frame rendered;
  if (s.bag_frames.empty()) rendered = renderer.Render(f);
  const BagTruthFrame* from_bag = s.bag_frames.empty() ? nullptr : &s.bag_frames[f];
  const cv::Mat& left_rgb = from_bag ? from_bag->left : rendered.left().rgb;
  const cv::Mat& right_rgb = from_bag ? from_bag->right : rendered.right().rgb;
  const cv::Mat& exact_labels = from_bag ? from_bag->labels_left : rendered.left().labels;
  if (left_rgb.size() != cv::Size(s.rig.intrinsics(sim::Side::kLeft).width_px,
                                  s.rig.intrinsics(sim::Side::kLeft).height_px))
    throw InputError(fmt::format("bag '{}': its images are {}x{}, the scene's rig {}x{}",
                                 a.bag.string(), left_rgb.cols, left_rgb.rows,
                                 s.rig.intrinsics(sim::Side::kLeft).width_px,
                                 s.rig.intrinsics(sim::Side::kLeft).height_px));
  // Cloud B's labels: the segmenter's, scored against the exact ones, or the exact ones.
  cv::Mat labels = exact_labels;
  if (s.segmenter) {
    labels = s.segmenter->Segment(left_rgb);
    s.seg_scores.Add(exact_labels, labels);
    if (f == 0) io::WritePng(a.out_dir / "segmented_labels_frame0.png", labels);
  }
  if (f == 0) {
    const cv::Rect site = cv::boundingRect(exact_labels > 0);
    s.lm_to_cam = pipeline::FitLmToCamera(s.cal.pinhole, lm, true, 3.0, site);
    s.lm_to_cam_sheared = pipeline::FitLmToCamera(s.cal.pinhole, lm, false, 3.0, site);
    s.log(fmt::format("lm-to-camera affine fit over {}x{} px: {:.4f} mm RMS ({:.4f} sheared)",
                      site.width, site.height, s.lm_to_cam.fit_rms_mm,
                      s.lm_to_cam_sheared.fit_rms_mm));
  }
  FrameInputs in;
  in.cam_left_from_skull =
      from_bag ? from_bag->cam_left_from_object : rendered.cam_left_from_object[s.skull_index];
  const cv::Mat d =
      pipeline::ComputeDisparity(pipeline::ToGray8(left_rgb, "left"),
                                 s.align.Apply(pipeline::ToGray8(right_rgb, "right")), a.sgbm);
  double rms = 0, rms_d = 0;
  in.truth = TruthInLm(s.to_lm, in.cam_left_from_skull, s.cases[0].model, &rms);
  in.truth_d = TruthInLm(s.to_lm_desheared, in.cam_left_from_skull, s.cases[0].model, &rms_d);
  s.fit_rms_sum += rms;
  s.fit_rms_desheared_sum += rms_d;
  s.truth_poses.push_back({{"frame", f}, {"target_from_source", geom::MatrixJson(in.truth_d)}});
  in.cloud_b = pipeline::MaskedCloud(lm, d, labels, {true, false});
  in.cloud_b_d = pipeline::MaskedCloud(lm, d, labels, {true, true});
  if (f == 0) io::WritePly(a.out_dir / "cloud_b_frame0.ply", in.cloud_b_d);
  return in;
}

// The CSV row of a failed registration.
std::vector<std::string> FailureRow(int f, const std::string& case_name, const std::string& name,
                                    const pipeline::RegistrationResult& r) {
  // Built from a list, not assigned cell by cell: GCC 12 sees a false -Wrestrict overlap in
  // `row[3] = "0"` once this is inlined.
  std::vector<std::string> row = {fmt::format("{}", f), case_name, name, "0"};
  row.resize(16);  // the error columns stay empty
  row[9] = fmt::format("{:.2f}", r.total_ms);
  AppendChecks(r, &row);
  row.resize(row.size() + 3);  // no camera error (empty cells)
  return row;
}

// Registers frame f's Cloud B with case k's model by one method or variant, scores the pose and
// adds its CSV row (and the R+Cs+Co errors to the progress line).
void RegisterOne(Sequence& s, Case& k, const std::string& name,
                 const pipeline::PreparedModel& prepared, int f, const FrameInputs& in,
                 std::string& line) {
  const bool desheared = name != "R+Cs+Co sheared";
  const pipeline::RegistrationResult r =
      pipeline::Register(prepared, desheared ? in.cloud_b_d : in.cloud_b, k.options.at(name));
  RegistrationTrack& t = k.tracks[name];
  const LmMapper& map = desheared ? s.to_lm_desheared : s.to_lm;
  const Eigen::Isometry3d& gt = desheared ? in.truth_d : in.truth;
  const Eigen::Isometry3d& cam_left_from_skull = in.cam_left_from_skull;
  const std::vector<Eigen::Vector3d>& rim_truth = s.rim_truth;
  if (!r.success) {
    k.estimates[name][f] = std::nullopt;
    t.failures.push_back(fmt::format("frame {}: {}", f, r.reason));
    s.rows.push_back(FailureRow(f, k.name, name, r));
    return;
  }
  const Eigen::Isometry3d& est = r.target_from_source;
  // Scored as `score registration` scores an estimate: against the exact lm position of
  // the specimen's own landmarks and rim (every point the scene puts in front of the
  // cameras maps; NaN marks one that did not).
  const PoseTruth pt = LmTruth(map, gt, cam_left_from_skull, s.lambda_truth, rim_truth);
  const PoseScore ps = ScorePose(est, pt, {k.lambda_model, k.rim_model});
  const double e_t = ps.e_t_mm, e_r = ps.e_r_deg, e_b = ps.bregma_mm, e_l = ps.lambda_mm,
               e_rim = ps.rim_mm;
  const Eigen::Vector3d& d_b = ps.bregma_d_mm;
  k.estimates[name][f] = est;
  // (b) End to end: the pose through the calibrated lm-to-camera map, against the exact
  // cam_left_from_skull.
  const Eigen::Affine3d& a_cam = (desheared ? s.lm_to_cam : s.lm_to_cam_sheared).cam_left_from_lm;
  const Eigen::Matrix3d r_cam = pipeline::NearestRotation(a_cam.linear() * est.linear());
  const Eigen::Vector3d t_cam = a_cam * est.translation();
  const Eigen::Vector3d cam_d = t_cam - cam_left_from_skull.translation();
  t.cam_e_t_mm.push_back(cam_d.norm());
  t.cam_e_r_deg.push_back(geom::RotationErrorDeg(r_cam, cam_left_from_skull.linear()));
  double cam_rim = 0;
  for (size_t i = 0; i < rim_truth.size(); ++i) {
    cam_rim += (a_cam * (est * k.rim_model[i]) - cam_left_from_skull * rim_truth[i]).norm() /
               rim_truth.size();
  }
  t.cam_rim_mm.push_back(cam_rim);
  t.e_t_mm.push_back(e_t);
  t.e_r_deg.push_back(e_r);
  t.ms.push_back(r.total_ms);
  t.bregma_mm.push_back(e_b);
  t.lambda_mm.push_back(e_l);
  t.rim_mm.push_back(e_rim);
  t.frames.push_back(f);
  s.rows.push_back(
      {fmt::format("{}", f), k.name, name, "1", fmt::format("{:.5f}", e_t),
       fmt::format("{:.4f}", e_r), fmt::format("{:.5f}", e_b), fmt::format("{:.5f}", e_l),
       fmt::format("{:.5f}", e_rim), fmt::format("{:.2f}", r.total_ms),
       fmt::format("{:.5f}", d_b.x()), fmt::format("{:.5f}", d_b.y()),
       fmt::format("{:.5f}", d_b.z()), fmt::format("{:.4f}", ps.r_axes_deg.x()),
       fmt::format("{:.4f}", ps.r_axes_deg.y()), fmt::format("{:.4f}", ps.r_axes_deg.z())});
  AppendChecks(r, &s.rows.back());
  for (int i = 0; i < 3; ++i) s.rows.back().push_back(fmt::format("{:.5f}", cam_d[i]));
  if (name == std::string("R+Cs+Co")) {
    line +=
        fmt::format(" {} e_t {:.3f} mm e_r {:.2f} deg ({:.0f} ms);", k.name, e_t, e_r, r.total_ms);
  }
}

// The result: each case's tracks, the calibration, the mean rigid fits and the segmenter's scores.
RegistrationExperimentResult MakeResult(const Sequence& s, const sim::SkullSpecimen& specimen,
                                        const TemplateSkull& tmpl) {
  const RegistrationExperimentOptions& a = s.a;
  const int frames = s.frames;
  RegistrationExperimentResult res;
  for (const Case& k : s.cases) res.cases.push_back({k.name, k.tracks, k.model.points_mm.size()});
  res.frames = frames;
  res.specimen_seed = specimen.seed;
  res.template_seed = a.template_dir.empty() ? a.template_seed : -1;
  res.specimen = specimen.source;
  res.template_source = tmpl.source;
  res.lm_to_camera = s.lm_to_cam;
  res.lm_to_camera_sheared = s.lm_to_cam_sheared;
  res.pinhole_rms_px = s.cal.pinhole.rms;
  res.lm_rigid_fit_rms_mm = s.fit_rms_sum / frames;
  res.lm_desheared_rigid_fit_rms_mm = s.fit_rms_desheared_sum / frames;
  res.calibration = s.cal.report;
  if (s.segmenter) {
    res.segmented = true;
    res.segmentation_miou = s.seg_scores.MeanIou();
    for (int c = 0; c < s.seg_scores.classes; ++c) {
      res.segmentation_iou.push_back(s.seg_scores.Iou(c));
    }
    s.log(
        fmt::format("segmenter on the sequence's left images: mIoU {:.3f}", res.segmentation_miou));
  }
  return res;
}

// Writes registration.csv, the plots, every method's poses and the exact ones.
void WriteOutputs(const Sequence& s, const RegistrationExperimentResult& res) {
  const RegistrationExperimentOptions& a = s.a;
  // Per frame: the errors, what the registration checked (a wrong pose that passed shows in
  // these), and the end-to-end error in the left camera frame by axis.
  const std::vector<std::string> header = {"frame",          "case",
                                           "method",         "success",
                                           "e_t_mm",         "e_r_deg",
                                           "bregma_mm",      "lambda_mm",
                                           "rim_mm",         "ms",
                                           "bregma_dx_mm",   "bregma_dy_mm",
                                           "bregma_dz_mm",   "r_x_deg",
                                           "r_y_deg",        "r_z_deg",
                                           "fitness",        "inlier_rmse_mm",
                                           "starts_tried",   "second_opinion",
                                           "second_fitness", "second_distance_mm",
                                           "roi_fitness",    "roi_wide",
                                           "cam_dx_mm",      "cam_dy_mm",
                                           "cam_dz_mm"};
  report::WriteCsv(a.out_dir / "registration.csv", header, s.rows);
  WritePlots(res, a.out_dir);
  // Every method's poses, for `score registration --frame-of lm --calib calib_linear.yaml`
  // (lm_desheared except the sheared variant).
  fs::create_directories(a.out_dir / "estimates");
  for (const Case& k : s.cases) {
    for (const auto& [name, poses] : k.estimates) {
      std::string file = k.name + "_" + name;
      std::replace(file.begin(), file.end(), ' ', '_');
      WritePoseEstimates(a.out_dir / "estimates" / (file + ".json"), poses,
                         name == "R+Cs+Co sheared" ? "lm" : "lm_desheared");
    }
  }
  // The exact pose in the frame of the estimates (ReadPoseEstimates reads it like one).
  io::WriteJsonAtomic(a.out_dir / "truth.json",
                      {{"frame",
                        "lm_desheared_from_model, mm: the specimen's exact pose (cloud_a_same_skull"
                        ".ply) in lm', the rigid fit over its labelled classes"},
                       {"poses", s.truth_poses}});
}

// The summary table per case, and where the report is.
void LogSummary(const RegistrationExperimentResult& res, int frames,
                const RegistrationExperimentOptions& a, const Log& log) {
  for (const RegistrationCaseResult& k : res.cases) {
    log(fmt::format("{}:", k.name));
    log(fmt::format("  {:<18} {:>17} {:>17} {:>9} {:>8} {:>14}", "method", "e_t mm (mean±std)",
                    "e_r deg (mean±std)", "ms/frame", "success", "camera e_t mm"));
    for (const char* m : {"R", "R+Cs", "R+Co", "R+Cs+Co", "R+Cs+Co sheared", "R+Cs+Co any-class"}) {
      if (!k.tracks.count(m)) continue;
      const RegistrationTrack& t = k.tracks.at(m);
      const Summary st = Summarise(t.e_t_mm), sr = Summarise(t.e_r_deg), sm = Summarise(t.ms);
      log(fmt::format(
          "  {:<18} {:>8.3f} ± {:<6.3f} {:>8.2f} ± {:<6.2f} {:>9.1f} {:>4}/{} {:>14.3f}", m,
          st.mean, st.std, sr.mean, sr.std, sm.median, t.successes(), frames,
          Summarise(t.cam_e_t_mm).mean));
    }
  }
  log(
      fmt::format("report: {}/registration.csv, {}/registration_box_e_t_*.png, "
                  "{}/registration_frames_*.png",
                  a.out_dir.string(), a.out_dir.string(), a.out_dir.string()));
}

}  // namespace

RegistrationExperimentResult RunRegistrationExperiment(const sim::Scene& scene,
                                                       const RegistrationExperimentOptions& a,
                                                       const Log& log) {
  a.Check();
  const int skull_index = SkullIndex(scene);
  const sim::SkullSpecimen& specimen = *scene.objects[skull_index].specimen;
  // --bag: its frames, read (and checked) before any work.
  std::vector<BagTruthFrame> bag_frames;
  if (!a.bag.empty())
    bag_frames =
        ReadTruthFrames(a.bag, a.left_topic, a.right_topic, scene.objects[skull_index].name);
  const int available = a.bag.empty() ? scene.frames : static_cast<int>(bag_frames.size());
  const int frames = a.frames > 0 ? std::min(a.frames, available) : available;
  const TemplateSkull tmpl = LoadTemplate(a);
  // The plan must lie on both skulls' vaults (throws InputError otherwise).
  const CraniotomyPlan plan;  // the default plan of `mscs-twin skull`
  PlanJson(plan, *specimen.surface);
  PlanJson(plan, *tmpl.surface);

  io::CreateOutputFolder(a.out_dir);
  const Calibrations cal = Calibrate(scene, a.sgbm, a.out_dir, Pinhole::kBoardsAndStage, log);
  const pipeline::LinearModel& lm = cal.linear;
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(lm);
  const sim::StereoRig rig(scene.rig);
  const LmMapper to_lm{RigCameras::Of(rig), lm, false},
      to_lm_desheared{RigCameras::Of(rig), lm, true};

  // Cases: the specimen's own model, and the template registered to the individual. The ground
  // truth is the specimen's: its surface, landmarks and plan.
  const std::vector<Eigen::Vector3d> rim_truth = plan.Rim(*specimen.surface);
  const Eigen::Vector3d lambda_truth =
      specimen.landmarks.at("lambda") - specimen.landmarks.at("bregma");
  std::vector<Case> cases(2);
  PrepareCases(a, specimen, tmpl, plan, lambda_truth, cases);
  log(fmt::format("registration: {} frames, specimen {}, template {}", frames, specimen.source,
                  tmpl.source));
  Sequence s{a,   log,   skull_index,     frames,    bag_frames,   cal,  align,
             rig, to_lm, to_lm_desheared, rim_truth, lambda_truth, cases};
  auto renderer = sim::MakeRenderer(scene);
  if (!a.segment_model.empty()) s.segmenter = pipeline::Segmenter::Load(a.segment_model);
  for (int f = 0; f < frames; ++f) {
    const FrameInputs in = PrepareFrame(s, *renderer, f);
    std::string line = fmt::format("frame {}/{}:", f + 1, frames);
    for (Case& k : cases) {
      for (const auto& [name, prepared] : k.prepared)
        RegisterOne(s, k, name, *prepared, f, in, line);
    }
    log(line);
  }
  RegistrationExperimentResult res = MakeResult(s, specimen, tmpl);
  WriteOutputs(s, res);
  LogSummary(res, frames, a, log);
  return res;
}

nlohmann::json ToJson(const RegistrationExperimentResult& r) {
  nlohmann::json j;
  for (const RegistrationCaseResult& k : r.cases) {
    nlohmann::json& dst = k.name == "same_skull" ? j : j["template"];
    for (const char* m : kMethods) {
      if (k.tracks.count(m)) dst["methods"][m] = TrackJson(k.tracks.at(m), r.frames);
    }
    if (k.tracks.count("R+Cs+Co sheared"))
      dst["sheared"]["R+Cs+Co"] = TrackJson(k.tracks.at("R+Cs+Co sheared"), r.frames);
    if (k.tracks.count("R+Cs+Co any-class"))
      dst["any_class_icp"]["R+Cs+Co"] = TrackJson(k.tracks.at("R+Cs+Co any-class"), r.frames);
    dst["model_points"] = k.model_points;
  }
  if (r.segmented) {
    nlohmann::json iou;
    for (size_t c = 0; c < r.segmentation_iou.size() && c < io::LabelTable().size(); ++c) {
      const double v = r.segmentation_iou[c];
      iou[io::LabelTable()[c].name] = std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
    }
    j["segmentation"] = {{"miou", r.segmentation_miou}, {"iou", iou}};
  }
  j["template"]["seed"] = r.template_seed;
  j["template"]["source"] = r.template_source;
  j["specimen_seed"] = r.specimen_seed;
  j["specimen"] = r.specimen;
  j["frames"] = r.frames;
  j["lm_to_camera"] = {
      {"fit_rms_mm", r.lm_to_camera.fit_rms_mm},
      {"fit_rms_sheared_mm", r.lm_to_camera_sheared.fit_rms_mm},
      {"cam_left_from_lm", geom::MatrixJson(r.lm_to_camera.cam_left_from_lm.matrix())},
      {"pinhole_rms_px", r.pinhole_rms_px}};
  j["lm_rigid_fit_rms_mm"] = r.lm_rigid_fit_rms_mm;
  j["lm_desheared_rigid_fit_rms_mm"] = r.lm_desheared_rigid_fit_rms_mm;
  j["calibration"] = r.calibration;
  j["pose_frame"] =
      "errors in the desheared linear-model frame (x from the mean of the left and right columns; "
      "'sheared': the plain lm frame), mm, against the exact pose mapped into it; landmark errors "
      "against the exact positions of the specimen's points in that frame";
  return j;
}

}  // namespace twin::validation
