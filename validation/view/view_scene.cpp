#include "validation/view/view_scene.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/lm_to_camera.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/registration/register.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/score/score.hpp"

namespace twin::validation::view {
namespace fs = std::filesystem;

namespace {

bool IsFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

// The estimated model in white, as the paper's registration figure draws it; the ground truth in
// a yellow that no label colour is near.
const Eigen::Vector3f kEstimateColour(1.0f, 1.0f, 1.0f);
const Eigen::Vector3f kTruthColour(1.0f, 0.82f, 0.1f);
const Eigen::Vector3f kSecondColour(1.0f, 0.2f, 0.9f);  // magenta: the ambiguous result's other

Layer MakeLayer(LayerKind kind, const fs::path& file,
                const Eigen::Isometry3d& view_from_cloud = Eigen::Isometry3d::Identity(),
                std::optional<Eigen::Vector3f> colour = std::nullopt) {
  Layer l;
  l.kind = kind;
  l.file = file;
  l.cloud = pipeline::ReadPly(file);  // InputError naming the file
  l.view_from_cloud = view_from_cloud;
  l.colour = colour;
  l.source = file.string();
  return l;
}

// Rows of a 4x4 transform from JSON, checked to be rigid.
Eigen::Isometry3d RigidOrThrow(const nlohmann::json& rows, const fs::path& file,
                               const std::string& key) {
  try {
    return RigidFromJson(rows);
  } catch (const std::exception& e) {
    throw InputError(fmt::format("'{}': {}: {}", file.string(), key, e.what()));
  }
}

// A pose file's pose of frame 0: a `register --json` result, or a list of poses (an experiment's
// estimates, truth.json). nullopt, with a note, when frame 0 is absent or failed.
struct PoseRead {
  std::optional<Eigen::Isometry3d> pose;
  std::optional<Eigen::Isometry3d> second;  // an ambiguous register result's other pose
  std::string model_named, cloud_named;     // the register result's "model" and "cloud"
  std::string status;                       // "", or why the pose is doubtful or missing
};
PoseRead ReadFramePose(const fs::path& f) {
  PoseRead r;
  const nlohmann::json j = io::ReadJson(f);
  if (j.is_object() && j.contains("target_from_source")) {
    r.pose = RigidOrThrow(j.at("target_from_source"), f, "target_from_source");
    if (j.contains("model") && j.at("model").is_string()) r.model_named = j.at("model");
    if (j.contains("cloud") && j.at("cloud").is_string()) r.cloud_named = j.at("cloud");
    if (j.contains("ambiguous") && j.at("ambiguous").is_boolean() &&
        j.at("ambiguous").get<bool>()) {
      const nlohmann::json* v = j.contains("verification") ? &j.at("verification") : nullptr;
      if (v == nullptr || !v->is_object() || !v->contains("second_target_from_source"))
        throw InputError(fmt::format(
            "'{}': ambiguous, but verification.second_target_from_source is missing", f.string()));
      r.second = RigidOrThrow(v->at("second_target_from_source"), f,
                              "verification.second_target_from_source");
    }
    if (j.contains("success") && j.at("success").is_boolean() && !j.at("success").get<bool>()) {
      r.status = fmt::format("the registration failed ({})",
                             j.contains("reason") && j.at("reason").is_string()
                                 ? j.at("reason").get<std::string>()
                                 : "no reason given");
    }
    return r;
  }
  const auto poses = ReadPoseEstimates(f);  // InputError naming the file and entry
  const auto it = poses.find(0);
  if (it == poses.end()) {
    r.status = "it has no frame 0 (the frame of the folder's Cloud B)";
  } else if (!it->second) {
    r.status = "frame 0 failed to register";
  } else {
    r.pose = *it->second;
  }
  return r;
}

// A JSON file that parses to an object holding "target_from_source" (a register result).
bool IsRegisterResult(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  const nlohmann::json j = nlohmann::json::parse(ss.str(), nullptr, false);
  return !j.is_discarded() && j.is_object() && j.contains("target_from_source");
}

fs::path FindPoseFile(const ViewInputs& in) {
  if (!in.pose.empty()) {
    if (!IsFile(in.pose))
      throw InputError(fmt::format("--pose '{}': no such file", in.pose.string()));
    return in.pose;
  }
  if (IsFile(in.dir / "register.json")) return in.dir / "register.json";
  std::vector<fs::path> results;
  for (const fs::directory_entry& e : fs::directory_iterator(in.dir)) {
    const fs::path& p = e.path();
    if (p.extension() != ".json" || !IsFile(p)) continue;
    if (p.filename() == "truth.json" || p.filename() == "result.json") continue;
    if (IsRegisterResult(p)) results.push_back(p);
  }
  std::sort(results.begin(), results.end());
  if (results.size() > 1) {
    std::string names;
    for (const fs::path& p : results) names += (names.empty() ? "" : ", ") + p.filename().string();
    throw InputError(
        fmt::format("'{}' holds several registration results ({}): choose one with --pose",
                    in.dir.string(), names));
  }
  if (results.size() == 1) return results[0];
  // An experiment's estimates: the paper's scheme first.
  for (const char* m : {"R+Cs+Co", "R+Co", "R+Cs", "R"}) {
    const fs::path p = in.dir / "estimates" / fmt::format("same_skull_{}.json", m);
    if (IsFile(p)) return p;
  }
  return {};
}

// A file a register result names, as `register` was given it: from where it ran, else beside
// the result. Empty when neither exists.
fs::path FindNamed(const std::string& named, const fs::path& pose_file) {
  const fs::path p = named;
  for (const fs::path& c :
       {p, pose_file.parent_path() / p, pose_file.parent_path() / p.filename()}) {
    if (IsFile(c)) return c;
  }
  return {};
}

// The model an estimated pose places. Empty when none is found (`why` says what was looked for).
fs::path FindModel(const ViewInputs& in, const fs::path& pose_file, const std::string& named,
                   std::string* why) {
  if (!in.model.empty()) {
    if (!IsFile(in.model))
      throw InputError(fmt::format("--model '{}': no such file", in.model.string()));
    return in.model;
  }
  if (!named.empty()) {
    const fs::path p = FindNamed(named, pose_file);
    if (p.empty()) {
      *why = fmt::format("the model '{}' that {} names is not found (give --model)", named,
                         pose_file.filename().string());
    }
    return p;
  }
  // estimates/<case>_<method>.json of an experiment: cloud_a_<case>.ply beside estimates/.
  const std::string stem = pose_file.stem().string();
  if (pose_file.parent_path().filename() == "estimates") {
    for (const char* c : {"same_skull", "template"}) {
      if (stem.rfind(std::string(c) + "_", 0) == 0) {
        const fs::path p = pose_file.parent_path().parent_path() / fmt::format("cloud_a_{}.ply", c);
        if (IsFile(p)) return p;
        *why = fmt::format("its model {} is missing (give --model)", p.string());
        return {};
      }
    }
  }
  if (IsFile(in.dir / "cloud_a.ply")) return in.dir / "cloud_a.ply";
  *why = fmt::format("no model found for it (give --model, or put cloud_a.ply in {})",
                     in.dir.string());
  return {};
}

// Cloud B's labels in the project's label colours, whatever colours the file had.
void PaintLabels(io::ColoredCloud* c) {
  if (c->labels.size() != c->points_mm.size()) return;
  for (size_t i = 0; i < c->labels.size(); ++i) {
    if (c->labels[i] < io::LabelTable().size()) c->rgb[i] = io::LabelColor8(c->labels[i]);
  }
}

// reconstruct's cloud.ply is in the sheared lm frame (x from the left column); Cloud B and the
// poses are in lm' (x from the mean of both columns, x_l - d/2). Each point's pixel follows from
// its x and y by the linear model; its disparity from disparity.tiff. False (cloud unchanged)
// when the points are not on this calibration's pixel grid.
bool Deshear(const pipeline::LinearModel& m, const cv::Mat& disparity, io::ColoredCloud* c) {
  std::vector<float> x(c->points_mm.size());
  for (size_t i = 0; i < c->points_mm.size(); ++i) {
    const Eigen::Vector3f& p = c->points_mm[i];
    const double col = p.x() / m.p_rho_x_mm_per_px + m.cx_px;
    const double row = p.y() / m.p_rho_y_mm_per_px + m.cy_px;
    const long ic = std::lround(col), ir = std::lround(row);
    if (std::abs(col - ic) > 0.02 || std::abs(row - ir) > 0.02 || ic < 0 || ir < 0 ||
        ic >= disparity.cols || ir >= disparity.rows)
      return false;
    const float d = disparity.at<float>(static_cast<int>(ir), static_cast<int>(ic));
    if (!std::isfinite(d)) return false;
    x[i] = static_cast<float>(pipeline::LmColumnPx(static_cast<double>(ic), d, true) - m.cx_px) *
           static_cast<float>(m.p_rho_x_mm_per_px);
  }
  for (size_t i = 0; i < x.size(); ++i) c->points_mm[i].x() = x[i];
  return true;
}

// The 4x4 affine cam_left_from_lm' of an experiment's result.json; nullopt without one.
std::optional<Eigen::Affine3d> ResultLmToCamera(const fs::path& f) {
  if (!IsFile(f)) return std::nullopt;
  const nlohmann::json j = io::ReadJson(f);
  if (!j.is_object() || !j.contains("lm_to_camera")) return std::nullopt;
  const nlohmann::json& rows = j.at("lm_to_camera").value("cam_left_from_lm", nlohmann::json());
  Eigen::Matrix4d m;
  bool ok = rows.is_array() && rows.size() == 4;
  for (int r = 0; ok && r < 4; ++r) {
    ok = rows[r].is_array() && rows[r].size() == 4;
    for (int k = 0; ok && k < 4; ++k) {
      ok = rows[r][k].is_number();
      if (ok) m(r, k) = rows[r][k].get<double>();
    }
  }
  if (!ok || !m.allFinite() || (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > 1e-9 ||
      std::abs(m.topLeftCorner<3, 3>().determinant()) < 1e-6) {
    throw InputError(
        fmt::format("'{}': lm_to_camera.cam_left_from_lm is not a 4x4 affine map", f.string()));
  }
  Eigen::Affine3d a;
  a.matrix() = m;
  return a;
}

}  // namespace

const char* LayerName(LayerKind k) {
  switch (k) {
    case LayerKind::kRgb:
      return "rgb";
    case LayerKind::kCloudB:
      return "cloud_b";
    case LayerKind::kEstimate:
      return "estimate";
    case LayerKind::kTruth:
      return "truth";
    case LayerKind::kSecond:
      return "second";
  }
  return "?";
}

const char* LayerTitle(LayerKind k) {
  switch (k) {
    case LayerKind::kRgb:
      return "RGB cloud";
    case LayerKind::kCloudB:
      return "Cloud B (label colours)";
    case LayerKind::kEstimate:
      return "model, estimated pose (white)";
    case LayerKind::kTruth:
      return "model, ground-truth pose (yellow)";
    case LayerKind::kSecond:
      return "model, the ambiguous result's other pose (magenta)";
  }
  return "?";
}

PinholeCamera PinholeCamera::Resized(int new_width, int new_height) const {
  if (new_width < 1 || new_height < 1)
    throw InputError(fmt::format("image size {}x{} is not positive", new_width, new_height));
  if (new_width == width && new_height == height) return *this;
  PinholeCamera c = *this;
  const double s = static_cast<double>(new_height) / height;
  c.fx = fx * s;
  c.fy = fy * s;
  // Pixel edges scale, pixel centres sit half a pixel in.
  c.cy = (cy + 0.5) * s - 0.5;
  c.cx = (cx + 0.5) * s - 0.5 + 0.5 * (new_width - width * s);
  c.width = new_width;
  c.height = new_height;
  return c;
}

std::optional<Eigen::Vector2d> PinholeCamera::Project(const Eigen::Vector3d& p_in_view) const {
  const Eigen::Vector3d p = view_from_cam.inverse() * p_in_view;
  if (!(p.z() > 0)) return std::nullopt;
  return Eigen::Vector2d(fx * p.x() / p.z() + cx, fy * p.y() / p.z() + cy);
}

VtkCameraSetup ToVtkCamera(const PinholeCamera& c) {
  VtkCameraSetup v;
  const Eigen::Matrix3d r = c.view_from_cam.linear();
  v.position = c.view_from_cam.translation();
  // The focal point only centres VTK's rotations: a point on the axis at the working distance
  // the camera's scale implies is not known here, so 1 unit; callers move it along the axis.
  v.focal_point = v.position + r.col(2);
  v.view_up = -r.col(1);
  v.view_angle_deg = 2 * std::atan(0.5 * c.height / c.fy) * 180 / std::numbers::pi;
  // The principal point in normalised viewport units (x right, y up; pixel edges at -1 and 1);
  // VTK's frustum puts the optical axis at minus the window centre.
  const double px = 2 * (c.cx + 0.5) / c.width - 1, py = 1 - 2 * (c.cy + 0.5) / c.height;
  v.window_center = Eigen::Vector2d(-px, -py);
  return v;
}

std::string Title(const Layer& l) { return l.title.empty() ? LayerTitle(l.kind) : l.title; }

namespace {

// A render folder's frame: the ground-truth cloud in its colours and its labelled points in the
// label colours, in the left camera's frame, and that camera from cameras.json.
ViewScene LoadRenderFrame(const ViewInputs& in) {
  if (in.frame < 0) throw InputError(fmt::format("view: --frame must be >= 0, got {}", in.frame));
  const fs::path frame_dir =
      IsFile(in.dir / "cameras.json") ? in.dir : in.dir / fmt::format("frame_{:04d}", in.frame);
  const fs::path cloud = frame_dir / "gt_cloud_left.ply", cameras = frame_dir / "cameras.json";
  for (const fs::path& f : {cloud, cameras}) {
    if (!IsFile(f))
      throw InputError(fmt::format("view: the render folder '{}' has no {}", in.dir.string(),
                                   f.lexically_relative(in.dir).string()));
  }
  ViewScene s;
  s.dir = in.dir;
  Layer rgb = MakeLayer(LayerKind::kRgb, cloud);
  rgb.title = "ground truth, colours";
  rgb.source = fmt::format("{} (left camera frame)", cloud.string());
  if (rgb.cloud.labels.size() != rgb.cloud.points_mm.size())
    throw InputError(fmt::format("view: '{}' has no label per point", cloud.string()));
  // Only the labelled points (class 0 is everything else): over the colours, the classes.
  Layer labels;
  labels.kind = LayerKind::kCloudB;
  labels.file = rgb.file;
  labels.source = rgb.source;
  labels.title = "ground truth, labels";
  for (size_t i = 0; i < rgb.cloud.points_mm.size(); ++i) {
    if (rgb.cloud.labels[i] == 0) continue;
    labels.cloud.points_mm.push_back(rgb.cloud.points_mm[i]);
    labels.cloud.rgb.push_back(rgb.cloud.rgb[i]);
    labels.cloud.labels.push_back(rgb.cloud.labels[i]);
  }
  PaintLabels(&labels.cloud);
  s.layers.push_back(std::move(rgb));
  s.layers.push_back(std::move(labels));
  const sim::Intrinsics left = RigCameras::FromJson(io::ReadJson(cameras), cameras.string()).left;
  PinholeCamera c;
  c.fx = left.fx_px;
  c.fy = left.fy_px;
  c.cx = left.cx_px;
  c.cy = left.cy_px;
  c.width = left.width_px;
  c.height = left.height_px;
  c.source = cameras.string() + " (left)";
  s.left = c;
  return s;
}

// The calibration the folder's layers are read with: calib_linear.yaml when there is one.
struct Calibration {
  fs::path dir, linear_file;
  std::optional<pipeline::LinearModel> linear;
};

// reconstruct's cloud.ply, desheared into lm' when the calibration and disparity.tiff allow.
void AddReconstructedCloud(const ViewInputs& in, const Calibration& cal, ViewScene& s) {
  const std::optional<pipeline::LinearModel>& linear = cal.linear;
  const fs::path& linear_file = cal.linear_file;
  if (IsFile(in.dir / "cloud.ply")) {
    Layer l = MakeLayer(LayerKind::kRgb, in.dir / "cloud.ply");
    const fs::path disparity_file = in.dir / "disparity.tiff";
    if (linear && IsFile(disparity_file)) {
      const cv::Mat d = io::ReadImage(disparity_file);
      if (d.type() != CV_32FC1)
        throw InputError(
            fmt::format("'{}' is not a float32 disparity map", disparity_file.string()));
      if (Deshear(*linear, d, &l.cloud)) {
        l.source += fmt::format(", desheared into lm' by {} and {}",
                                disparity_file.filename().string(), linear_file.string());
      } else {
        s.notes.push_back(fmt::format(
            "{}: its points are not on the pixel grid of {} (another calibration, or the pinhole "
            "model): shown as written",
            l.file.string(), linear_file.string()));
      }
    } else {
      s.notes.push_back(fmt::format(
          "{} is in the sheared lm frame, Cloud B and the poses in lm': shown as written (up to "
          "d/2 px apart in x; --calib FOLDER with calib_linear.yaml, and disparity.tiff beside "
          "cloud.ply, desheared it)",
          l.file.string()));
    }
    s.layers.push_back(std::move(l));
  }
}

// The first of cloud_b.ply and cloud_b_frame0.ply, in the label colours.
void AddCloudB(const ViewInputs& in, ViewScene& s) {
  for (const char* name : {"cloud_b.ply", "cloud_b_frame0.ply"}) {
    if (!IsFile(in.dir / name)) continue;
    Layer l = MakeLayer(LayerKind::kCloudB, in.dir / name);
    PaintLabels(&l.cloud);
    s.layers.push_back(std::move(l));
    break;
  }
}

// The cloud the result registered to, when the folder shows no cloud of its own.
void AddTargetCloud(const PoseRead& pr, const fs::path& pose_file, ViewScene& s) {
  const bool has_cloud = std::any_of(s.layers.begin(), s.layers.end(), [](const Layer& l) {
    return l.kind == LayerKind::kRgb || l.kind == LayerKind::kCloudB;
  });
  if (!pr.cloud_named.empty() && !has_cloud) {
    const fs::path cloud = FindNamed(pr.cloud_named, pose_file);
    if (cloud.empty()) {
      s.notes.push_back(fmt::format("the cloud '{}' that {} names is not found: not shown",
                                    pr.cloud_named, pose_file.filename().string()));
    } else {
      Layer l = MakeLayer(LayerKind::kRgb, cloud);
      l.title = "target cloud (register --cloud)";
      l.source = fmt::format("{}, the cloud {} registered to", cloud.string(), pose_file.string());
      s.layers.insert(s.layers.begin(), std::move(l));
    }
  }
}

// The model at the estimated pose (and the target cloud a register result names). Returns the
// ambiguous result's other pose, to add after the truth (in LayerKind order).
std::optional<Layer> AddEstimate(const ViewInputs& in, ViewScene& s) {
  const fs::path pose_file = FindPoseFile(in);
  std::optional<Layer> second;
  if (!pose_file.empty()) {
    const PoseRead pr = ReadFramePose(pose_file);
    std::string why;
    const fs::path model = FindModel(in, pose_file, pr.model_named, &why);
    if (!pr.pose) {
      s.notes.push_back(fmt::format("estimate: {}: {}: not shown", pose_file.string(), pr.status));
    } else if (model.empty()) {
      s.notes.push_back(fmt::format("estimate: {}: {}: not shown", pose_file.string(), why));
    } else {
      Layer l = MakeLayer(LayerKind::kEstimate, model, *pr.pose, kEstimateColour);
      l.source = fmt::format("{} placed by {}", model.string(), pose_file.string());
      if (!pr.status.empty()) {
        l.source += " (" + pr.status + ")";
        s.notes.push_back(fmt::format("estimate: {}: {}", pose_file.string(), pr.status));
      }
      if (pr.second) {
        Layer other = l;
        other.kind = LayerKind::kSecond;
        other.view_from_cloud = *pr.second;
        other.colour = kSecondColour;
        other.source =
            fmt::format("{} placed by {}'s other pose", model.string(), pose_file.string());
        second = std::move(other);
      }
      s.layers.push_back(std::move(l));
    }
    AddTargetCloud(pr, pose_file, s);
  }
  return second;
}

// The specimen's model at the exact pose of an experiment's truth.json.
void AddTruth(const ViewInputs& in, ViewScene& s) {
  if (IsFile(in.dir / "truth.json")) {
    const PoseRead pr = ReadFramePose(in.dir / "truth.json");
    const fs::path model = in.dir / "cloud_a_same_skull.ply";
    if (!pr.pose) {
      s.notes.push_back(
          fmt::format("truth: {}: {}: not shown", (in.dir / "truth.json").string(), pr.status));
    } else if (!IsFile(model)) {
      s.notes.push_back(fmt::format("truth: {} is missing: not shown", model.string()));
    } else {
      Layer l = MakeLayer(LayerKind::kTruth, model, *pr.pose, kTruthColour);
      l.source = fmt::format("{} placed by {}", model.string(), (in.dir / "truth.json").string());
      s.layers.push_back(std::move(l));
    }
  }
}

// Cloud B's part of the image (empty: none, or too small to fit over).
cv::Rect CloudBRegion(const ViewScene& s, const pipeline::LinearModel& linear) {
  cv::Rect region;
  if (const Layer* b = s.Find(LayerKind::kCloudB); b && !b->cloud.points_mm.empty()) {
    cv::Rect2d box;
    for (size_t i = 0; i < b->cloud.points_mm.size(); ++i) {
      const Eigen::Vector3f& q = b->cloud.points_mm[i];
      const cv::Point2d px(q.x() / linear.p_rho_x_mm_per_px + linear.cx_px,
                           q.y() / linear.p_rho_y_mm_per_px + linear.cy_px);
      box = i == 0 ? cv::Rect2d(px, px) : box | cv::Rect2d(px, px);
    }
    region = cv::Rect(box) & cv::Rect(0, 0, linear.width_px, linear.height_px);
    if (region.width < 16 || region.height < 16) region = {};
  }
  return region;
}

// The left camera of the pinhole calibration at cam_from_view (lm' to the left camera).
PinholeCamera LeftCamera(const pipeline::PinholeStereo& p, const fs::path& pinhole_file,
                         const Eigen::Affine3d& cam_from_view) {
  if (p.K1.rows != 3 || p.K1.cols != 3 || p.image_size.width < 1 || p.image_size.height < 1)
    throw InputError(
        fmt::format("'{}': K1 is not 3x3 or the image size is not set", pinhole_file.string()));
  cv::Mat k;
  p.K1.convertTo(k, CV_64F);
  PinholeCamera c;
  c.fx = k.at<double>(0, 0);
  c.fy = k.at<double>(1, 1);
  c.cx = k.at<double>(0, 2);
  c.cy = k.at<double>(1, 2);
  c.width = p.image_size.width;
  c.height = p.image_size.height;
  if (!(c.fx > 0) || !(c.fy > 0) || !std::isfinite(c.cx) || !std::isfinite(c.cy))
    throw InputError(fmt::format("'{}': K1 has no positive focal lengths", pinhole_file.string()));
  // The affine map is nearly rigid (lm' is orthographic and in mm): its nearest rotation.
  Eigen::Isometry3d rigid = Eigen::Isometry3d::Identity();
  rigid.linear() = pipeline::NearestRotation(cam_from_view.linear());
  rigid.translation() = cam_from_view.translation();
  c.view_from_cam = rigid.inverse();
  return c;
}

// The left microscope camera: its intrinsics, and where it is in lm'.
void AddLeftCamera(const Calibration& cal, ViewScene& s) {
  const fs::path& calib_dir = cal.dir;
  const std::optional<pipeline::LinearModel>& linear = cal.linear;
  const fs::path pinhole_file = calib_dir / "calib_pinhole.yaml";
  if (IsFile(pinhole_file)) {
    const pipeline::PinholeStereo p = pipeline::ReadPinholeStereo(pinhole_file);
    std::optional<Eigen::Affine3d> cam_from_view = ResultLmToCamera(calib_dir / "result.json");
    std::string how =
        fmt::format("{} and {}", pinhole_file.string(), (calib_dir / "result.json").string());
    if (!cam_from_view && linear) {
      // Fitted over Cloud B's part of the image, as the experiment fits it over the site.
      const cv::Rect region = CloudBRegion(s, *linear);
      cam_from_view = pipeline::FitLmToCamera(p, *linear, true, 3.0, region).cam_left_from_lm;
      how = fmt::format("{} and {} (cam_left_from_lm' fitted)", pinhole_file.string(),
                        cal.linear_file.string());
    }
    if (cam_from_view) {
      PinholeCamera c = LeftCamera(p, pinhole_file, *cam_from_view);
      c.source = how;
      s.left = c;
    } else {
      s.notes.push_back(fmt::format(
          "{} without result.json or calib_linear.yaml beside it: where the left camera is in "
          "Cloud B's frame is unknown",
          pinhole_file.string()));
    }
  }
}

}  // namespace

const Layer* ViewScene::Find(LayerKind k) const {
  for (const Layer& l : layers) {
    if (l.kind == k) return &l;
  }
  return nullptr;
}

ViewScene LoadViewScene(const ViewInputs& in) {
  std::error_code ec;
  if (!fs::is_directory(in.dir, ec))
    throw InputError(fmt::format("view: '{}' is not a folder", in.dir.string()));
  Calibration cal;
  cal.dir = in.calib_dir.empty() ? in.dir : in.calib_dir;
  if (!fs::is_directory(cal.dir, ec))
    throw InputError(fmt::format("--calib '{}' is not a folder", cal.dir.string()));
  if (IsFile(in.dir / "run.json") || IsFile(in.dir / "cameras.json")) return LoadRenderFrame(in);
  ViewScene s;
  s.dir = in.dir;

  cal.linear_file = cal.dir / "calib_linear.yaml";
  if (IsFile(cal.linear_file)) cal.linear = pipeline::ReadLinearModel(cal.linear_file);

  AddReconstructedCloud(in, cal, s);
  AddCloudB(in, s);
  std::optional<Layer> second = AddEstimate(in, s);  // after the truth, in LayerKind order
  AddTruth(in, s);
  if (second) s.layers.push_back(std::move(*second));

  if (s.layers.empty()) {
    if (!s.notes.empty())
      throw InputError(fmt::format("view: nothing to show: {}", s.notes.back()));
    throw InputError(fmt::format(
        "view: '{}' holds none of cloud.ply, cloud_b.ply, cloud_b_frame0.ply, register.json (with "
        "its model), estimates/same_skull_*.json or truth.json: run reconstruct, register "
        "--json or experiment registration into it",
        in.dir.string()));
  }

  AddLeftCamera(cal, s);
  return s;
}

}  // namespace twin::validation::view
