// A render folder (`render --out DIR`) as a ROS bag: the frames' images with their camera_info,
// the rig on /tf_static, the exact poses on /tf, and the ground truth on /truth/. Topics, frames
// and units are in docs/ros.md; ROS's units: metres, except pixels for disparities.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "pipeline/bag/bag.hpp"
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
uint64_t FrameStampNs(int frame, double fps);

// The messages of one frame folder (frame_NNNN/), at `stamp_ns`; with `first`, /tf_static too.
std::vector<bag::BagMessage> FrameMessages(const std::filesystem::path& frame_dir,
                                           uint64_t stamp_ns, bool first);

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
