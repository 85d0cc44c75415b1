// The `score` commands' work: an estimate that any program wrote, read from its files and scored
// against the exact ground truth of rendered frames (validation/score, as the experiments score).
#include "validation/score/score_files.hpp"

#include <algorithm>
#include <cmath>
#include <memory>
#include <regex>

#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/specimen.hpp"
#include "validation/report/stats.hpp"
#include "validation/score/score.hpp"

namespace twin::validation {
namespace fs = std::filesystem;

namespace {

std::string Num(double v, const char* spec = "{:.4f}") {
  return std::isfinite(v) ? fmt::format(fmt::runtime(spec), v) : std::string("n/a");
}

void Finish(const fs::path& json_file, const nlohmann::json& j) {
  if (!json_file.empty()) io::WriteJsonAtomic(json_file, j);
}

}  // namespace

nlohmann::json RunScoreDisparity(const ScoreImageArgs& a, const Log& print) {
  DisparitySign sign;
  if (a.sign == "left-minus-right") {
    sign = DisparitySign::kLeftMinusRight;
  } else if (a.sign == "right-minus-left") {
    sign = DisparitySign::kRightMinusLeft;
  } else {
    throw InputError(
        fmt::format("--sign: unknown '{}' (left-minus-right, right-minus-left)", a.sign));
  }
  const FrameTruth t = FrameTruth::Load(a.frame);
  cv::Mat est = ReadFloatEstimate(a.estimate, a.scale);
  try {
    const ErrorStats s = ScoreDisparity(t, est, sign);
    nlohmann::json j = {{"disparity", ToJson(s)},
                        {"frame", a.frame.string()},
                        {"estimate", a.estimate.string()},
                        {"sign", a.sign},
                        {"units", "px"}};
    print(fmt::format(
        "score disparity: RMSE {} px, median |e| {} px, bad-0.5 {} / bad-1 {} / bad-2 {} (of all "
        "pixels both cameras see, invalid counted), valid {:.1f}%",
        Num(s.rmse), Num(s.median_abs), Num(s.bad[0].of_all), Num(s.bad[1].of_all),
        Num(s.bad[2].of_all), 100 * s.valid_fraction));
    Finish(a.json, j);
    return j;
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", a.estimate.string(), e.what()));
  }
}

nlohmann::json RunScoreDepth(const ScoreImageArgs& a, const Log& print) {
  const DepthFrame frame = ParseDepthFrame(a.frame_of);
  std::string offset = a.offset;
  if (offset.empty()) offset = frame == DepthFrame::kLm ? "median" : "none";
  if (offset != "median" && offset != "none")
    throw InputError(fmt::format("--offset: unknown '{}' (none, median)", offset));
  const FrameTruth t = FrameTruth::Load(a.frame);
  ErrorStats s;
  std::string kind;
  try {
    if (a.estimate.extension() == ".ply") {
      if (frame != DepthFrame::kCamLeft)
        throw InputError("a cloud is scored in cam_left (give the lm depth map as an image)");
      s = ScoreDepthCloud(t, pipeline::ReadPly(a.estimate), offset == "median");
      kind = "points";
    } else {
      s = ScoreDepthMap(t, ReadFloatEstimate(a.estimate, a.scale), frame, offset == "median");
      kind = "pixels";
    }
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", a.estimate.string(), e.what()));
  }
  nlohmann::json j = {
      {"depth", ToJson(s)},     {"frame", a.frame.string()}, {"estimate", a.estimate.string()},
      {"frame_of", a.frame_of}, {"offset_removed", offset},  {"over", kind},
      {"units", "mm"}};
  print(fmt::format(
      "score depth ({}, {}): RMSE {} mm, median |e| {} mm, p95 {} mm after offset {} mm; bad-0.1 "
      "{} (invalid counted); valid {:.1f}%",
      a.frame_of, kind, Num(s.rmse, "{:.5f}"), Num(s.median_abs, "{:.5f}"),
      Num(s.p95_abs, "{:.5f}"), Num(s.offset, "{:.5f}"), Num(s.bad[1].of_all),
      100 * s.valid_fraction));
  Finish(a.json, j);
  return j;
}

nlohmann::json RunScoreSegmentation(const ScoreImageArgs& a, const Log& print) {
  const FrameTruth t = FrameTruth::Load(a.frame);
  const cv::Mat labels = io::ReadImage(a.estimate);
  pipeline::SegmentationScores s;
  try {
    s = ScoreSegmentation(t, labels);
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", a.estimate.string(), e.what()));
  }
  nlohmann::json j = {
      {"segmentation", ToJson(s)}, {"frame", a.frame.string()}, {"estimate", a.estimate.string()}};
  std::string per_class;
  for (auto it = j["segmentation"]["iou"].begin(); it != j["segmentation"]["iou"].end(); ++it)
    per_class +=
        fmt::format(" {} {}", it.key(), it->is_null() ? "n/a" : Num(it->get<double>(), "{:.3f}"));
  print(fmt::format("score segmentation: mIoU {};{}", Num(s.MeanIou()), per_class));
  Finish(a.json, j);
  return j;
}

SkullPoseScorer::SkullPoseScorer(const fs::path& model_dir, const fs::path& specimen_dir)
    : model_(sim::FolderSpecimen(model_dir)),
      specimen_(specimen_dir.empty() ? model_ : sim::FolderSpecimen(specimen_dir)) {
  const CraniotomyPlan plan;  // the default plan of `mscs-twin skull`
  model_points_ = {model_.landmarks.at("lambda") - model_.landmarks.at("bregma"),
                   plan.Rim(*model_.surface)};
  lambda_truth_ = specimen_.landmarks.at("lambda") - specimen_.landmarks.at("bregma");
  rim_truth_ = plan.Rim(*specimen_.surface);
}

PoseScore SkullPoseScorer::InCamLeft(const Eigen::Isometry3d& estimate,
                                     const Eigen::Isometry3d& cam_left_from_skull) const {
  return ScorePose(estimate, CamLeftTruth(cam_left_from_skull, lambda_truth_, rim_truth_),
                   model_points_);
}

nlohmann::json PoseScoreJson(const PoseScore& s) {
  return {{"e_t_mm", s.e_t_mm},
          {"e_r_deg", s.e_r_deg},
          {"bregma_mm", s.bregma_mm},
          {"lambda_mm", s.lambda_mm},
          {"rim_mm", s.rim_mm}};
}

nlohmann::json RunScoreRegistration(const ScoreRegistrationArgs& a, const Log& print) {
  if (a.frame_of != "cam_left" && a.frame_of != "lm" && a.frame_of != "lm_desheared")
    throw InputError(
        fmt::format("--frame-of: unknown '{}' (cam_left, lm, lm_desheared)", a.frame_of));
  const bool in_lm = a.frame_of != "cam_left";
  if (in_lm && a.calib.empty())
    throw InputError(
        fmt::format("--frame-of {} needs --calib (the linear model's file)", a.frame_of));
  if (!in_lm && !a.calib.empty())
    throw InputError("--calib is for --frame-of lm or lm_desheared only");
  if (!fs::is_directory(a.sequence))
    throw InputError(fmt::format("sequence folder '{}' does not exist", a.sequence.string()));
  // The frames, in order.
  std::map<int, fs::path> frames;
  const std::regex frame_re("frame_([0-9]{4,})");
  for (const auto& e : fs::directory_iterator(a.sequence)) {
    std::smatch m;
    const std::string n = e.path().filename().string();
    if (e.is_directory() && std::regex_match(n, m, frame_re) && m[1].length() <= 9)
      frames[std::stoi(m[1])] = e.path();
  }
  if (frames.empty())
    throw InputError(
        fmt::format("{}: no frame_NNNN folders (a `render` output)", a.sequence.string()));
  const auto estimates = ReadPoseEstimates(a.estimates);
  for (const auto& [f, pose] : estimates) {
    if (!frames.count(f))
      throw InputError(
          fmt::format("{}: frame {} is not in {}", a.estimates.string(), f, a.sequence.string()));
  }
  // The model that was registered, and the specimen whose truth it is scored against.
  const SkullPoseScorer scorer(a.model_dir, a.specimen_dir);
  const sim::SkullSpecimen& model = scorer.model();
  const sim::SkullSpecimen& specimen = scorer.specimen();
  std::optional<pipeline::LinearModel> lm;
  io::ColoredCloud cloud_a;
  if (in_lm) {
    lm = pipeline::ReadLinearModel(a.calib);
    cloud_a = CloudA(*specimen.surface, a.cloud_a_spacing_mm);
  }
  std::vector<double> e_t, e_r, bregma, lambda, rim;
  std::vector<int> failed;
  nlohmann::json per_frame = nlohmann::json::array();
  for (const auto& [f, dir] : frames) {
    const auto it = estimates.find(f);
    if (it == estimates.end() || !it->second) {
      failed.push_back(f);
      per_frame.push_back({{"frame", f}, {"success", false}});
      continue;
    }
    const FrameTruth t = FrameTruth::Load(dir);
    const Eigen::Isometry3d& cam_left_from_skull = t.CamLeftFrom(a.object);
    PoseTruth truth;
    if (in_lm) {
      const LmMapper map{t.cameras, *lm, a.frame_of == "lm_desheared"};
      double rms = 0;
      const Eigen::Isometry3d gt = TruthInLm(map, cam_left_from_skull, cloud_a, &rms);
      truth = LmTruth(map, gt, cam_left_from_skull, scorer.lambda_truth(), scorer.rim_truth());
    } else {
      truth = CamLeftTruth(cam_left_from_skull, scorer.lambda_truth(), scorer.rim_truth());
    }
    const PoseScore s = ScorePose(*it->second, truth, scorer.model_points());
    e_t.push_back(s.e_t_mm);
    e_r.push_back(s.e_r_deg);
    bregma.push_back(s.bregma_mm);
    lambda.push_back(s.lambda_mm);
    rim.push_back(s.rim_mm);
    nlohmann::json entry = PoseScoreJson(s);
    entry["frame"] = f;
    entry["success"] = true;
    per_frame.push_back(entry);
  }
  nlohmann::json j = {{"registration",
                       {{"e_t_mm", report::ToJson(report::Summarise(e_t))},
                        {"e_r_deg", report::ToJson(report::Summarise(e_r))},
                        {"bregma_mm", report::ToJson(report::Summarise(bregma))},
                        {"lambda_mm", report::ToJson(report::Summarise(lambda))},
                        {"rim_mm", report::ToJson(report::Summarise(rim))},
                        {"frames", frames.size()},
                        {"successes", e_t.size()},
                        {"success_fraction", static_cast<double>(e_t.size()) / frames.size()},
                        {"failed_frames", failed}}},
                      {"frame_of", a.frame_of},
                      {"sequence", a.sequence.string()},
                      {"estimates", a.estimates.string()},
                      {"model", model.source},
                      {"specimen", specimen.source},
                      {"per_frame", per_frame}};
  const report::Summary st = report::Summarise(e_t), sr = report::Summarise(e_r);
  print(fmt::format(
      "score registration ({}): e_t {} ± {} mm, e_r {} ± {} deg, bregma {} mm, rim {} mm; "
      "{}/{} frames registered",
      a.frame_of, Num(st.mean), Num(st.std), Num(sr.mean, "{:.3f}"), Num(sr.std, "{:.3f}"),
      Num(report::Summarise(bregma).mean), Num(report::Summarise(rim).mean), e_t.size(),
      frames.size()));
  Finish(a.json, j);
  return j;
}

}  // namespace twin::validation
