#include "sim/frame_io.hpp"

#include <cmath>

#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/io/ply.hpp"

namespace twin::sim {

nlohmann::json CamerasJson(const StereoRig& rig) {
  nlohmann::json j;
  const char* names[2] = {"left", "right"};
  for (int c = 0; c < 2; ++c) {
    const Intrinsics& in = rig.intrinsics(static_cast<Side>(c));
    const Eigen::Matrix3d k = in.K();
    nlohmann::json kj = nlohmann::json::array();
    for (int r = 0; r < 3; ++r) kj.push_back({k(r, 0), k(r, 1), k(r, 2)});
    const auto d = in.distortion.ToOpenCv();
    j[names[c]] = {{"K", kj},
                   {"dist", {d[0], d[1], d[2], d[3], d[4]}},
                   {"width", in.width_px},
                   {"height", in.height_px}};
  }
  j["right_from_left"] = geom::MatrixJson(rig.right_from_left().matrix());
  j["left_from_rig"] = geom::MatrixJson(rig.rig_from_cam(Side::kLeft).inverse().matrix());
  j["units"] = "mm";
  j["baseline_mm"] = rig.baseline_mm();
  j["convergence_half_angle_deg"] = rig.options().convergence_half_angle_deg;
  j["convergence_distance_mm"] = rig.convergence_distance_mm();
  j["working_distance_mm"] = rig.working_distance_mm();
  return j;
}

nlohmann::json PosesJson(const Scene& scene, const Frame& frame) {
  nlohmann::json j;
  for (size_t i = 0; i < scene.objects.size(); ++i) {
    j["cam_left_from_" + scene.objects[i].name] =
        geom::MatrixJson(frame.cam_left_from_object[i].matrix());
  }
  j["frame"] = frame.index;
  return j;
}

io::ColoredCloud GroundTruthCloud(const StereoRig& rig, const Frame& frame) {
  const CameraImages& l = frame.left();
  const Intrinsics& in = rig.intrinsics(Side::kLeft);
  io::ColoredCloud cloud;
  for (int y = 0; y < in.height_px; ++y) {
    for (int x = 0; x < in.width_px; ++x) {
      const float z = l.depth_mm.at<float>(y, x);
      if (!std::isfinite(z)) continue;
      Eigen::Vector3d ray;
      if (!PixelToRay(in, {x, y}, &ray)) continue;
      cloud.points_mm.push_back((ray * z).cast<float>());
      const cv::Vec3b bgr = l.rgb.at<cv::Vec3b>(y, x);
      cloud.rgb.emplace_back(bgr[2], bgr[1], bgr[0]);
      cloud.labels.push_back(l.labels.at<uint8_t>(y, x));
    }
  }
  return cloud;
}

void WriteFrame(const std::filesystem::path& dir, const Scene& scene, const StereoRig& rig,
                const Frame& frame) {
  const CameraImages& l = frame.left();
  const CameraImages& r = frame.right();
  io::WritePng(dir / "left.png", l.rgb);
  io::WritePng(dir / "right.png", r.rgb);
  io::WriteFloatTiff(dir / "depth_left.tiff", l.depth_mm);
  io::WriteFloatTiff(dir / "depth_right.tiff", r.depth_mm);
  io::WritePng(dir / "labels_left.png", l.labels);
  io::WritePng(dir / "labels_right.png", r.labels);
  io::WriteFloatTiff(dir / "disparity_left.tiff", frame.disparity_left);
  io::WriteFloatTiff(dir / "vparallax_left.tiff", frame.vparallax_left);
  io::WriteFloatTiff(dir / "normals_left.tiff", l.normals);

  io::WritePly(dir / "gt_cloud_left.ply", GroundTruthCloud(rig, frame));
  io::WriteJsonAtomic(dir / "cameras.json", CamerasJson(rig));
  io::WriteJsonAtomic(dir / "poses.json", PosesJson(scene, frame));
}

}  // namespace twin::sim
