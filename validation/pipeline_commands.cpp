#include "validation/pipeline_commands.hpp"

#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "fmt/ranges.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/registration/masked_cloud.hpp"
#include "pipeline/stereo/calibration.hpp"
#include "pipeline/stereo/linear_model.hpp"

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

void EnsureDir(const fs::path& d) {
  std::error_code ec;
  fs::create_directories(d, ec);
  if (ec)
    throw InputError(fmt::format("cannot create output folder '{}': {}", d.string(), ec.message()));
}

}  // namespace

void RunDisparity(const DisparityArgs& a, const Log& log) {
  a.sgbm.Check();
  const auto [left, right] = ReadPair(a.left, a.right);
  const cv::Mat d = pipeline::ComputeDisparity(left, right, a.sgbm);
  io::WriteFloatTiff(a.out, d);
  log(fmt::format("disparity: {} ({}x{}, {:.1f}% valid)", a.out.string(), d.cols, d.rows,
                  100.0 * cv::countNonZero(d == d) / d.total()));
}

void RunReconstruct(const ReconstructArgs& a, const Log& log) {
  a.sgbm.Check();
  const std::string kind = pipeline::CalibrationKind(a.calib);
  const auto [left, right] = ReadPair(a.left, a.right);
  io::ColoredCloud cloud, cloud_b;
  cv::Mat disparity;
  if (kind == "linear") {
    const pipeline::LinearModel m = pipeline::ReadLinearModel(a.calib);
    if (m.width_px != left.cols || m.height_px != left.rows) {
      throw InputError(fmt::format("calibration '{}' is for {}x{} images, '{}' is {}x{}",
                                   a.calib.string(), m.width_px, m.height_px, a.left.string(),
                                   left.cols, left.rows));
    }
    disparity = pipeline::ComputeDisparity(
        pipeline::ToGray8(left, a.left.string()),
        pipeline::MakeRowAlignment(m).Apply(pipeline::ToGray8(right, a.right.string())), a.sgbm);
    cloud = pipeline::ReconstructCloud(m, disparity, left, a.compensate);
    if (!a.labels.empty()) {
      cv::Mat labels = io::ReadImage(a.labels);
      if (labels.type() != CV_8UC1) {
        throw InputError(fmt::format("label image '{}' is not 8-bit single-channel class ids",
                                     a.labels.string()));
      }
      if (labels.size() != left.size()) {
        throw InputError(fmt::format("label image '{}' is {}x{} but '{}' is {}x{}",
                                     a.labels.string(), labels.cols, labels.rows, a.left.string(),
                                     left.cols, left.rows));
      }
      cloud_b = pipeline::MaskedCloud(m, disparity, labels, {a.compensate, true});
    }
  } else {
    if (!a.labels.empty()) {
      throw InputError("--labels needs a linear-model calibration (Cloud B is in its frame)");
    }
    const pipeline::PinholeStereo s = pipeline::ReadPinholeStereo(a.calib);
    if (s.image_size != left.size()) {
      throw InputError(fmt::format("calibration '{}' is for {}x{} images, '{}' is {}x{}",
                                   a.calib.string(), s.image_size.width, s.image_size.height,
                                   a.left.string(), left.cols, left.rows));
    }
    const pipeline::RectifyMaps maps = pipeline::MakeRectifyMaps(s);
    cv::Mat rl, rr;
    cv::remap(left, rl, maps.left_x, maps.left_y, cv::INTER_LINEAR);
    cv::remap(right, rr, maps.right_x, maps.right_y, cv::INTER_LINEAR);
    disparity = pipeline::ComputeDisparity(rl, rr, a.sgbm);
    cv::Mat xyz;
    cv::reprojectImageTo3D(disparity, xyz, s.Q, false, CV_32F);
    for (int y = 0; y < xyz.rows; ++y) {
      for (int x = 0; x < xyz.cols; ++x) {
        const cv::Vec3f p = xyz.at<cv::Vec3f>(y, x);
        if (!std::isfinite(disparity.at<float>(y, x)) || !std::isfinite(p[2])) continue;
        cloud.points_mm.emplace_back(p[0], p[1], p[2]);
        const cv::Vec3b c =
            rl.channels() == 3 ? rl.at<cv::Vec3b>(y, x) : cv::Vec3b::all(rl.at<uint8_t>(y, x));
        cloud.rgb.emplace_back(c[2], c[1], c[0]);
      }
    }
  }
  EnsureDir(a.out_dir);
  io::WriteFloatTiff(a.out_dir / "disparity.tiff", disparity);
  io::WritePly(a.out_dir / "cloud.ply", cloud);
  if (!a.labels.empty()) {
    io::WritePly(a.out_dir / "cloud_b.ply", cloud_b);
    log(fmt::format("Cloud B (desheared lm frame): {} feature points -> {}",
                    cloud_b.points_mm.size(), (a.out_dir / "cloud_b.ply").string()));
  }
  log(fmt::format("reconstruct ({} model): {} points -> {}", kind, cloud.points_mm.size(),
                  (a.out_dir / "cloud.ply").string()));
}

void RunCalibrateLinear(const CalibrateLinearArgs& a, const Log& log) {
  a.sgbm.Check();
  if (a.out.empty()) throw InputError("--out is required");
  const pipeline::BoardSpec board = pipeline::ParseBoard(a.board, a.square_mm);
  if (a.board_left.empty()) throw InputError("--board-left needs at least one checkerboard image");
  if (a.step_left.size() != a.step_right.size() || a.step_left.size() != a.heights_mm.size()) {
    throw InputError(fmt::format(
        "--step-left, --step-right and --heights-mm must have equal lengths (got {}, {}, {})",
        a.step_left.size(), a.step_right.size(), a.heights_mm.size()));
  }
  if (a.step_left.size() < 2) throw InputError("the step-height sequence needs at least two steps");
  std::vector<cv::Mat> boards;
  std::vector<std::string> names;
  for (const fs::path& p : a.board_left) {
    boards.push_back(ReadImageOrThrow(p));
    names.push_back(p.string());
  }
  const pipeline::PixelSize px = pipeline::EstimatePixelSize(boards, names, board);
  if (!px.failed.empty())
    log(fmt::format("no checkerboard found in: {} (going on with the rest)",
                    fmt::join(px.failed, ", ")));
  pipeline::LinearModel m;
  m.p_rho_x_mm_per_px = px.p_rho_x_mm_per_px;
  m.p_rho_y_mm_per_px = px.p_rho_y_mm_per_px;
  m.cx_px = px.cx_px;
  m.cy_px = px.cy_px;
  m.d_e_mm = a.d_e_mm;
  const cv::Size size = boards[0].size();
  m.width_px = size.width;
  m.height_px = size.height;
  cv::Mat flat_left, flat_right;
  const bool flat = !a.flat_left.empty() || !a.flat_right.empty();
  if (flat) {
    std::tie(flat_left, flat_right) = ReadPair(a.flat_left, a.flat_right);
    if (flat_left.size() != size)
      throw InputError(
          fmt::format("'{}' differs in size from the board images", a.flat_left.string()));
    m.vertical_parallax = pipeline::FitVerticalParallax(flat_left, flat_right, a.parallax_degree);
  }
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(m);
  std::vector<double> disparities;
  for (size_t i = 0; i < a.step_left.size(); ++i) {
    const auto [l, r] = ReadPair(a.step_left[i], a.step_right[i]);
    if (l.size() != size) {
      throw InputError(
          fmt::format("'{}' differs in size from the board images", a.step_left[i].string()));
    }
    disparities.push_back(pipeline::MedianDisparity(
        pipeline::ComputeDisparity(l, align.Apply(r), a.sgbm), pipeline::CentralRoi(size)));
  }
  const pipeline::DepthResponse resp = pipeline::FitDepthResponse(disparities, a.heights_mm);
  m.h_rho_px_per_mm = resp.h_rho_px_per_mm;
  if (flat) {
    const cv::Mat z = pipeline::DepthMap(
        m, pipeline::ComputeDisparity(flat_left, align.Apply(flat_right), a.sgbm), false);
    m.compensation = pipeline::FitCompensation(z, a.compensation_degree, m.cx_px, m.cy_px);
  }
  m.Check();
  pipeline::WriteLinearModel(a.out, m);
  const nlohmann::json report = {
      {"P_rho_x_mm_per_px", m.p_rho_x_mm_per_px},
      {"P_rho_y_mm_per_px", m.p_rho_y_mm_per_px},
      {"principal_point_px", {m.cx_px, m.cy_px}},
      {"principal_point_source", px.principal_point_source},
      {"boards_used", px.used},
      {"boards_failed", px.failed},
      {"h_rho_px_per_mm", m.h_rho_px_per_mm},
      {"step_fit", {{"r2", resp.fit.r2}, {"rmse_mm", resp.rmse_mm}, {"mae_mm", resp.mae_mm}}},
      {"compensation_degree", m.compensation.degree}};
  if (!a.json.empty()) io::WriteJsonAtomic(a.json, report);
  log(
      fmt::format("linear model: P_rho = ({:.6f}, {:.6f}) mm/px, h_rho = {:.4f} px/mm (R^2 {:.6f}, "
                  "RMSE {:.4f} mm, "
                  "MAE {:.4f} mm) -> {}",
                  m.p_rho_x_mm_per_px, m.p_rho_y_mm_per_px, m.h_rho_px_per_mm, resp.fit.r2,
                  resp.rmse_mm, resp.mae_mm, a.out.string()));
}

void RunCalibratePinhole(const CalibratePinholeArgs& a, const Log& log) {
  if (a.out.empty()) throw InputError("--out is required");
  const pipeline::BoardSpec board = pipeline::ParseBoard(a.board, a.square_mm);
  if (a.left.size() != a.right.size()) {
    throw InputError(
        fmt::format("{} left images but {} right images", a.left.size(), a.right.size()));
  }
  std::vector<cv::Mat> left, right;
  std::vector<std::string> names;
  for (size_t i = 0; i < a.left.size(); ++i) {
    const auto [l, r] = ReadPair(a.left[i], a.right[i]);
    left.push_back(l);
    right.push_back(r);
    names.push_back(a.left[i].string() + " | " + a.right[i].string());
  }
  const pipeline::PinholeStereo s = pipeline::CalibratePinhole(left, right, names, board);
  if (!s.failed.empty())
    log(fmt::format("no checkerboard in both images of: {} (going on with the rest)",
                    fmt::join(s.failed, ", ")));
  pipeline::WritePinholeStereo(a.out, s);
  log(fmt::format(
      "pinhole model from {} pairs: stereo RMS {:.4f} px (left {:.4f}, right {:.4f}) -> {}",
      s.used.size(), s.rms, s.rms_left, s.rms_right, a.out.string()));
}

}  // namespace twin::validation
