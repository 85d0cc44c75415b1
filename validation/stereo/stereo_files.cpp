// The stereo commands' work on files and in memory (disparity, reconstruct, also from a bag,
// calibrate linear|pinhole): stereo_files.hpp says what each reads and writes.
#include "validation/stereo/stereo_files.hpp"

#include <cmath>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/bag/stereo_bag.hpp"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/linear_calibration.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "validation/threads.hpp"

namespace twin::validation {
namespace fs = std::filesystem;
using pipeline::SgbmOptions;

cv::Mat ReadImageOrThrow(const fs::path& p) {
  cv::Mat img = io::ReadImage(p);
  if (img.depth() != CV_8U) throw InputError(fmt::format("image '{}' is not 8-bit", p.string()));
  return img;
}

namespace {

std::pair<cv::Mat, cv::Mat> ReadPair(const fs::path& l, const fs::path& r) {
  cv::Mat left = ReadImageOrThrow(l), right = ReadImageOrThrow(r);
  if (left.size() != right.size()) {
    throw InputError(fmt::format("'{}' is {}x{} but '{}' is {}x{}", l.string(), left.cols,
                                 left.rows, r.string(), right.cols, right.rows));
  }
  return {left, right};
}

}  // namespace

void RunDisparity(const DisparityArgs& a, const Log& log) {
  a.sgbm.Check();
  LimitThreads(a.threads);
  const auto [left, right] = ReadPair(a.left, a.right);
  const cv::Mat d = pipeline::ComputeDisparity(left, right, a.sgbm);
  io::WriteFloatTiff(a.out, d);
  log(fmt::format("disparity: {} ({}x{}, {:.1f}% valid)", a.out.string(), d.cols, d.rows,
                  100.0 * cv::countNonZero(d == d) / d.total()));
}

Reconstruction Reconstruct(const cv::Mat& left, const cv::Mat& right, const fs::path& calib,
                           const SgbmOptions& sgbm, const ReconstructInputs& in) {
  sgbm.Check();
  if (left.size() != right.size())
    throw InputError(fmt::format("'{}' is {}x{} but '{}' is {}x{}", in.left_name, left.cols,
                                 left.rows, in.right_name, right.cols, right.rows));
  const bool cut = static_cast<bool>(in.labels);
  Reconstruction r;
  r.kind = pipeline::CalibrationKind(calib);
  if (r.kind == "linear") {
    const pipeline::LinearModel m = pipeline::ReadLinearModel(calib);
    if (m.width_px != left.cols || m.height_px != left.rows) {
      throw InputError(fmt::format("calibration '{}' is for {}x{} images, '{}' is {}x{}",
                                   calib.string(), m.width_px, m.height_px, in.left_name, left.cols,
                                   left.rows));
    }
    r.disparity = pipeline::ComputeDisparity(
        pipeline::ToGray8(left, in.left_name),
        pipeline::MakeRowAlignment(m).Apply(pipeline::ToGray8(right, in.right_name)), sgbm);
    r.cloud = pipeline::ReconstructCloud(m, r.disparity, left, in.compensate);
    r.depth_lm = pipeline::DepthMap(m, r.disparity, in.compensate);
    if (cut) {
      r.labels = in.labels(left);
      if (r.labels.type() != CV_8UC1) {
        throw InputError(
            fmt::format("label image '{}' is not 8-bit single-channel class ids", in.labels_name));
      }
      if (r.labels.size() != left.size()) {
        throw InputError(fmt::format("label image '{}' is {}x{} but '{}' is {}x{}", in.labels_name,
                                     r.labels.cols, r.labels.rows, in.left_name, left.cols,
                                     left.rows));
      }
    }
    if (cut) r.cloud_b = pipeline::MaskedCloud(m, r.disparity, r.labels, {in.compensate, true});
  } else {
    if (cut) {
      throw InputError(
          "--labels and --segment-model need a linear-model calibration (Cloud B is in its frame)");
    }
    const pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(calib);
    if (s.image_size != left.size()) {
      throw InputError(fmt::format("calibration '{}' is for {}x{} images, '{}' is {}x{}",
                                   calib.string(), s.image_size.width, s.image_size.height,
                                   in.left_name, left.cols, left.rows));
    }
    const pipeline::PinholeDepth depth =
        pipeline::ReconstructPinhole(s, pipeline::MakeRectifyMaps(s), left, right, sgbm);
    r.disparity = depth.disparity;
    r.cloud = pipeline::PinholeCloud(depth);
    r.rectified_from_left = s.R1.clone();
  }
  return r;
}

namespace {

// One pair's outputs into `out_dir`, as `reconstruct --left --right` writes them. With
// --segment-model, `segmenter` is loaded at its first use and kept for the next pairs.
void ReconstructInto(const ReconstructArgs& a, const cv::Mat& left, const cv::Mat& right,
                     const std::filesystem::path& calib, const ReconstructInputs& given,
                     const std::filesystem::path& out_dir,
                     std::optional<pipeline::Segmenter>* segmenter, const Log& log) {
  ReconstructInputs in = given;
  if (!a.segment_model.empty()) {
    in.labels = [&](const cv::Mat& image) {
      if (!*segmenter) *segmenter = pipeline::Segmenter::Load(a.segment_model, a.threads);
      return (*segmenter)->Segment(image);
    };
  } else if (!a.labels.empty()) {
    in.labels_name = a.labels.string();
    in.labels = [&](const cv::Mat&) { return io::ReadImage(a.labels); };
  }
  const Reconstruction r = Reconstruct(left, right, calib, a.sgbm, in);
  io::CreateOutputFolder(out_dir);
  if (!a.segment_model.empty()) io::WritePng(out_dir / "labels.png", r.labels);
  io::WriteFloatTiff(out_dir / "disparity.tiff", r.disparity);
  if (!r.depth_lm.empty()) io::WriteFloatTiff(out_dir / "depth_lm.tiff", r.depth_lm);
  io::WritePly(out_dir / "cloud.ply", r.cloud);
  if (!a.labels.empty() || !a.segment_model.empty()) {
    io::WritePly(out_dir / "cloud_b.ply", r.cloud_b);
    log(fmt::format("Cloud B (desheared lm frame): {} feature points -> {}",
                    r.cloud_b.points_mm.size(), (out_dir / "cloud_b.ply").string()));
  }
  log(fmt::format("reconstruct ({} model): {} points -> {}", r.kind, r.cloud.points_mm.size(),
                  (out_dir / "cloud.ply").string()));
}

void ReconstructBag(const ReconstructArgs& a, const Log& log) {
  if (!a.left.empty() || !a.right.empty()) throw InputError("--bag replaces --left and --right");
  if (!a.labels.empty()) throw InputError("--labels is one image: not with --bag");
  if (!a.segment_model.empty() && a.calib.empty())
    throw InputError(
        "--segment-model needs a linear-model calibration (Cloud B is in its frame): give "
        "--calib; camera_info describes a pinhole model");
  if (!a.calib.empty()) pipeline::CalibrationKind(a.calib);
  const bag::StereoBag sb =
      bag::ReadStereoBag(a.bag, a.left_topic, a.right_topic,
                         static_cast<uint64_t>(std::llround(a.stamp_tolerance_ms * 1e6)));
  std::filesystem::path calib = a.calib;
  if (calib.empty()) {
    if (sb.left_info.empty() || sb.right_info.empty())
      throw InputError(fmt::format("bag '{}' has no {} (needed without --calib)", a.bag.string(),
                                   sb.left_info.empty() ? bag::CameraInfoTopic(a.left_topic)
                                                        : bag::CameraInfoTopic(a.right_topic)));
    const pipeline::PinholeStereo s =
        bag::PinholeFromCameraInfo(sb.left_info.front(), sb.right_info.front(),
                                   fmt::format("bag '{}': {} and {}", a.bag.string(),
                                               sb.left_info_topic, sb.right_info_topic));
    io::CreateOutputFolder(a.out_dir);
    calib = a.out_dir / "calib_from_camera_info.yaml";
    pipeline::WritePinholeStereo(calib, s);
    log(fmt::format("reconstruct: the pinhole calibration of {} and {} -> {}", sb.left_info_topic,
                    sb.right_info_topic, calib.string()));
  }
  ReconstructInputs in;
  in.compensate = a.compensate;
  std::optional<pipeline::Segmenter> segmenter;
  for (size_t i = 0; i < sb.pairs.size(); ++i) {
    in.left_name = fmt::format("{} pair {} ({})", a.bag.string(), i, a.left_topic);
    in.right_name = fmt::format("{} pair {} ({})", a.bag.string(), i, a.right_topic);
    ReconstructInto(a, sb.pairs[i].left, sb.pairs[i].right, calib, in,
                    a.out_dir / fmt::format("frame_{:04d}", i), &segmenter, log);
  }
}

}  // namespace

void RunReconstruct(const ReconstructArgs& a, const Log& log) {
  a.sgbm.Check();
  LimitThreads(a.threads);
  if (!(a.stamp_tolerance_ms >= 0)) throw InputError("--stamp-tolerance-ms must be >= 0");
  if (!a.bag.empty()) return ReconstructBag(a, log);
  if (a.left.empty() || a.right.empty())
    throw InputError("--left and --right (or --bag) are required");
  if (a.calib.empty()) throw InputError("--calib is required (without --bag)");
  pipeline::CalibrationKind(a.calib);  // a bad calibration file before the images are read
  const auto [left, right] = ReadPair(a.left, a.right);
  ReconstructInputs in;
  in.left_name = a.left.string();
  in.right_name = a.right.string();
  in.compensate = a.compensate;
  std::optional<pipeline::Segmenter> segmenter;
  ReconstructInto(a, left, right, a.calib, in, a.out_dir, &segmenter, log);
}

void RunCalibrateLinear(const CalibrateLinearArgs& a, const Log& log) {
  if (a.out.empty()) throw InputError("--out is required");
  if (a.board_left.empty()) throw InputError("--board-left needs at least one checkerboard image");
  if (a.step_left.size() != a.step_right.size() || a.step_left.size() != a.heights_mm.size()) {
    throw InputError(fmt::format(
        "--step-left, --step-right and --heights-mm must have equal lengths (got {}, {}, {})",
        a.step_left.size(), a.step_right.size(), a.heights_mm.size()));
  }
  if (a.flat_left.empty() != a.flat_right.empty())
    throw InputError("--flat-left and --flat-right go together");
  pipeline::LinearCalibrationOptions o;
  o.compensation_degree = a.compensation_degree;
  o.parallax_degree = a.parallax_degree;
  o.d_e_mm = a.d_e_mm;
  o.sgbm = a.sgbm;
  o.Check();  // before any image is read
  pipeline::LinearCalibrationInputs in;
  in.board = pipeline::ParseBoard(a.board, a.square_mm);
  auto named = [](const fs::path& p) {
    return pipeline::NamedImage{ReadImageOrThrow(p), p.string()};
  };
  for (const fs::path& p : a.board_left) in.boards.push_back(named(p));
  for (size_t i = 0; i < a.step_left.size(); ++i) {
    in.step_left.push_back(named(a.step_left[i]));
    in.step_right.push_back(named(a.step_right[i]));
  }
  in.heights_mm = a.heights_mm;
  if (!a.flat_left.empty()) {
    in.flat_left = named(a.flat_left);
    in.flat_right = named(a.flat_right);
  }
  const pipeline::LinearCalibration c = pipeline::CalibrateLinear(in, o);
  if (!c.pixel_size.failed.empty())
    log(fmt::format("no checkerboard found in: {} (going on with the rest)",
                    fmt::join(c.pixel_size.failed, ", ")));
  const pipeline::LinearModel& m = c.model;
  pipeline::WriteLinearModel(a.out, m);
  if (!a.json.empty()) io::WriteJsonAtomic(a.json, pipeline::CalibrationReport(c));
  log(fmt::format(
      "linear model: P_rho = ({:.6f}, {:.6f}) mm/px, h_rho = {:.4f} px/mm (R^2 {:.6f}, RMSE "
      "{:.4f} mm, MAE {:.4f} mm) -> {}",
      m.p_rho_x_mm_per_px, m.p_rho_y_mm_per_px, m.h_rho_px_per_mm, c.response.fit.r2,
      c.response.rmse_mm, c.response.mae_mm, a.out.string()));
}

void RunCalibratePinhole(const CalibratePinholeArgs& a, const Log& log) {
  if (a.out.empty()) throw InputError("--out is required");
  const pipeline::BoardSpec board = pipeline::ParseBoard(a.board, a.square_mm);
  if (a.left.size() != a.right.size()) {
    throw InputError(
        fmt::format("{} left images but {} right images", a.left.size(), a.right.size()));
  }
  if (a.stage_left.size() != a.stage_right.size() || a.stage_left.size() != a.heights_mm.size()) {
    throw InputError(
        fmt::format("{} --stage-left, {} --stage-right and {} --heights-mm: need one "
                    "pair per height",
                    a.stage_left.size(), a.stage_right.size(), a.heights_mm.size()));
  }
  std::vector<cv::Mat> left, right;
  std::vector<std::string> names;
  for (size_t i = 0; i < a.left.size(); ++i) {
    const auto [l, r] = ReadPair(a.left[i], a.right[i]);
    left.push_back(l);
    right.push_back(r);
    names.push_back(a.left[i].string() + " | " + a.right[i].string());
  }
  pipeline::StageImages stage;
  for (size_t i = 0; i < a.stage_left.size(); ++i) {
    const auto [l, r] = ReadPair(a.stage_left[i], a.stage_right[i]);
    stage.left.push_back(l);
    stage.right.push_back(r);
  }
  stage.heights_mm = a.heights_mm;
  const pipeline::PinholeStereo s = pipeline::CalibratePinhole(
      left, right, names, board, a.stage_left.empty() ? nullptr : &stage);
  if (!s.failed.empty())
    log(fmt::format("no checkerboard in both images of: {} (going on with the rest)",
                    fmt::join(s.failed, ", ")));
  pipeline::WritePinholeStereo(a.out, s);
  if (!a.json.empty()) {
    io::WriteJsonAtomic(
        a.json, {{"pairs_used", s.used},
                 {"pairs_failed", s.failed},
                 {"rms_px", s.rms},
                 {"rms_left_px", s.rms_left},
                 {"rms_right_px", s.rms_right},
                 {"f_std_px", {s.f_std_left_px, s.f_std_right_px}},
                 {"stage_scale", s.stage_scale},
                 {"stage_distance_mm", {s.stage_distance_left_mm, s.stage_distance_right_mm}},
                 {"board_distance_mm", {s.board_distance_left_mm, s.board_distance_right_mm}}});
  }
  log(fmt::format(
      "pinhole model from {} pairs: stereo RMS {:.4f} px (left {:.4f}, right {:.4f}), f {:.2f} "
      "px +- {:.2f} -> {}",
      s.used.size(), s.rms, s.rms_left, s.rms_right, s.K1.at<double>(0, 0), s.f_std_left_px,
      a.out.string()));
  if (!a.stage_left.empty()) {
    log(
        fmt::format("stage: the plate at height 0 is {:.3f} / {:.3f} mm from the cameras (the "
                    "boards alone: {:.3f} / {:.3f} mm); f and T scaled by {:.6f}",
                    s.stage_distance_left_mm, s.stage_distance_right_mm, s.board_distance_left_mm,
                    s.board_distance_right_mm, s.stage_scale));
  }
}

}  // namespace twin::validation
