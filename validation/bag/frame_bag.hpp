// A render folder (`render --out DIR`) as a ROS bag: the frames' images with their camera_info,
// the rig on /tf_static, the exact poses on /tf, and the ground truth on /truth/. Topics, frames
// and units are in docs/ros.md; ROS's units: metres, except pixels for disparities.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pipeline/bag/bag.hpp"
#include "pipeline/io/ply.hpp"
#include "sim/renderer.hpp"
#include "validation/log.hpp"

namespace twin::validation {

// The frame ids. Truth is a frame apart ("truth/skull"), so that a lab's nodes, which publish
// their estimates in their own frames, never take the ground truth for one.
inline constexpr const char* kRigFrame = "mscs_rig";
inline constexpr const char* kLeftFrame = "mscs_left_optical";
inline constexpr const char* kRightFrame = "mscs_right_optical";
inline constexpr const char* kTruthPrefix = "truth/";

// Stamps: frame i at kBagEpochNs + i / fps (2024-01-01T00:00:00Z, so that tools show a date
// and ROS 1's times are valid).
inline constexpr uint64_t kBagEpochNs = 1704067200ull * 1000000000ull;
inline constexpr double kDefaultFps = 15;  // a scene without sequence.fps
uint64_t FrameStampNs(int frame, double fps);

// One frame as its folder holds it (sim/frame_io.hpp): what a bag of it carries.
struct FrameData {
  cv::Mat left, right;                // CV_8UC3, BGR
  cv::Mat depth_left, depth_right;    // CV_32F, mm, NaN where nothing was hit
  cv::Mat labels_left, labels_right;  // CV_8U class ids
  cv::Mat disparity_left;             // CV_32F px
  io::ColoredCloud gt_cloud;          // left camera frame, mm
  nlohmann::json cameras, poses;      // cameras.json, poses.json
};

// A frame folder (frame_NNNN/); InputError naming the folder and the file it lacks.
FrameData ReadFrameFolder(const std::filesystem::path& dir);

// A frame just rendered, as WriteFrame would write it.
FrameData FrameDataOf(const sim::Scene& scene, const sim::StereoRig& rig, const sim::Frame& f);

// The messages of one frame at `stamp_ns`; with `first`, /tf_static too.
std::vector<bag::BagMessage> FrameMessages(const FrameData& frame, uint64_t stamp_ns, bool first);

// A bag's stereo pairs with the truth the bench writes beside them (the exact labels of the
// left view on /truth/left/labels and cam_left_from_<object> on /tf as truth/<object>, at the
// left image's stamp): what `experiment registration --bag` scores against. InputError, in one
// line naming the bag, when the bag lacks either for a pair (a lab's own bag has no truth: run
// `reconstruct --bag` and `register` on it instead).
struct BagTruthFrame {
  uint64_t stamp_ns = 0;
  cv::Mat left, right, labels_left;                                        // BGR (or grey), CV_8U
  Eigen::Isometry3d cam_left_from_object = Eigen::Isometry3d::Identity();  // mm
};
std::vector<BagTruthFrame> ReadTruthFrames(const std::filesystem::path& bag,
                                           const std::string& left_topic,
                                           const std::string& right_topic,
                                           const std::string& object);

struct BagExportOptions {
  bag::BagWriteOptions write;
  double fps = 0;  // 0: the render's run.json "fps" (a scene's sequence.fps), else 15
};

struct BagExportResult {
  int frames = 0;
  uint64_t messages = 0;
  double fps = 0;
};

// Every frame_NNNN/ of `render_dir`, in order, into `out` (.mcap or .bag), written atomically.
// InputError when the folder holds no frames or a frame lacks a file.
BagExportResult ExportRender(const std::filesystem::path& render_dir,
                             const std::filesystem::path& out, const BagExportOptions& o,
                             const Log& log);

}  // namespace twin::validation
