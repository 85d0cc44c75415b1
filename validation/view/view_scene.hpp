// What `mscs-twin view` shows, read from the folder a run wrote (no VTK here): the layers and the
// left microscope camera. Frame `view`: the frame of the registration's target, Cloud B's (lm',
// the desheared linear-model frame of `reconstruct --labels` and `experiment registration`: x
// right and y down along the left image, z away from the cameras; mm). Every layer is placed in
// it; the camera is given in OpenCV's convention (x right, y down, z forward; px).
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"

namespace twin::validation::view {

// kSecond: the other pose of an ambiguous `register` result (both passed verification).
enum class LayerKind { kRgb, kCloudB, kEstimate, kTruth, kSecond };
inline constexpr int kLayerKinds = 5;
// "rgb", "cloud_b", "estimate", "truth", "second": the names of --layers; the key that toggles a
// layer is its index + 1.
const char* LayerName(LayerKind k);
const char* LayerTitle(LayerKind k);  // "RGB cloud", "Cloud B", ...

struct Layer {
  LayerKind kind = LayerKind::kRgb;
  std::filesystem::path file;  // the cloud's file
  io::ColoredCloud cloud;      // in its own frame (the model's for the two posed layers)
  Eigen::Isometry3d view_from_cloud = Eigen::Isometry3d::Identity();
  // Posed models are drawn in one colour, lit (linear RGB in [0, 1]); the clouds in their own.
  std::optional<Eigen::Vector3f> colour;
  std::string source;  // where the cloud and its pose came from, for the printed list
  std::string title;   // shown instead of LayerTitle(kind) when set (a render's ground truth)
};
// The layer's title: its own, else its kind's.
std::string Title(const Layer& l);

// A pinhole camera: intrinsics for an image of width x height, and its pose.
struct PinholeCamera {
  double fx = 0, fy = 0, cx = 0, cy = 0;  // px; (cx, cy) with pixel centres at integers
  int width = 0, height = 0;              // px
  Eigen::Isometry3d view_from_cam = Eigen::Isometry3d::Identity();
  std::string source;

  // The camera for an image of another size: the vertical field of view is kept and the
  // horizontal one centred (equal sizes: unchanged). Throws InputError for a size below 1.
  PinholeCamera Resized(int new_width, int new_height) const;
  // Pixel (x, y) of a point of the view frame; nullopt behind the camera.
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& p_in_view) const;
};

// What VTK's camera needs to reproduce a pinhole camera exactly (square pixels, fy's focal
// length): position, focal point and view up in the view frame (view up is the camera's -y),
// the vertical view angle from fy and the height, and the window centre that moves the optical
// axis onto the principal point (normalised viewport units, [-1, 1]; VTK's frustum puts the axis
// at minus the window centre).
struct VtkCameraSetup {
  Eigen::Vector3d position, focal_point, view_up;
  double view_angle_deg = 30;
  Eigen::Vector2d window_center = Eigen::Vector2d::Zero();
};
VtkCameraSetup ToVtkCamera(const PinholeCamera& c);

struct ViewScene {
  std::filesystem::path dir;
  std::vector<Layer> layers;          // those found, in LayerKind order
  std::optional<PinholeCamera> left;  // the left microscope camera, when calibrated
  std::vector<std::string> notes;     // what was left out or changed, and why
  const Layer* Find(LayerKind k) const;
};

struct ViewInputs {
  std::filesystem::path dir;
  std::filesystem::path calib_dir;  // calib_pinhole.yaml, calib_linear.yaml, result.json (dir)
  std::filesystem::path pose;       // the estimated pose (default: found in dir)
  std::filesystem::path model;      // the model the pose places (default: named by the pose)
  int frame = 0;                    // a render folder's frame
};

// Reads the folder. Files, first match (DIR = ViewInputs::dir):
//   RGB cloud    DIR/cloud.ply (reconstruct); desheared into lm' by DIR/disparity.tiff and the
//                linear calibration when both are there, so that it lies on Cloud B
//   Cloud B      DIR/cloud_b.ply (reconstruct --labels), DIR/cloud_b_frame0.ply (experiment)
//   estimate     the pose: --pose, DIR/register.json or the one other DIR/*.json holding
//                "target_from_source" (register --json), DIR/estimates/same_skull_<method>.json
//                (experiment, frame 0; R+Cs+Co first); its model: --model, the register
//                result's "model", DIR/cloud_a_<case>.ply for an experiment's estimates,
//                DIR/cloud_a.ply; an ambiguous register result's other pose places the same
//                model (layer 5); a register result's "cloud" is the RGB layer when the folder
//                has no cloud.ply or Cloud B
//   truth        DIR/truth.json (experiment, frame 0) placing DIR/cloud_a_same_skull.ply
//   camera       calib_pinhole.yaml (K1, image size) with cam_left_from_lm' from result.json
//                (experiment) or fitted from calib_pinhole.yaml and calib_linear.yaml
// A render folder (run.json and frame_NNNN/ folders written by `render`, or one frame folder)
// is shown instead in the left camera frame (x right, y down, z forward; mm): frame
// `ViewInputs::frame`'s gt_cloud_left.ply in its colours (layer 1) and its labelled points in
// the label colours (layer 2), seen by the left camera of its cameras.json.
// A layer whose files are absent is left out (with a note when only part of it is there).
// Throws InputError naming the file for a missing folder, an unreadable or malformed file, or
// a folder that holds none of the layers.
ViewScene LoadViewScene(const ViewInputs& in);

}  // namespace twin::validation::view
