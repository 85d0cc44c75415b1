// Writes a rendered frame and its ground truth in the formats of DESIGN.md.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>

#include "pipeline/io/ply.hpp"
#include "sim/renderer.hpp"

namespace twin::sim {

// cameras.json: per camera K (3x3), dist [k1,k2,p1,p2,k3], width, height; right_from_left and
// left_from_rig as 4x4 row-major (mm).
nlohmann::json CamerasJson(const StereoRig& rig);

// poses.json: cam_left_from_<object> 4x4 row-major (mm) for every object.
nlohmann::json PosesJson(const Scene& scene, const Frame& frame);

// The ground-truth cloud of gt_cloud_left.ply: every left pixel's surface point in the left
// camera frame (mm), its RGB and its label, in row-major pixel order.
io::ColoredCloud GroundTruthCloud(const StereoRig& rig, const Frame& frame);

// Writes every file of one frame into `dir` (which must exist), each atomically:
// left.png right.png depth_left.tiff depth_right.tiff labels_left.png labels_right.png
// disparity_left.tiff vparallax_left.tiff normals_left.tiff gt_cloud_left.ply cameras.json
// poses.json.
void WriteFrame(const std::filesystem::path& dir, const Scene& scene, const StereoRig& rig,
                const Frame& frame);

}  // namespace twin::sim
