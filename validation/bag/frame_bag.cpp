#include "validation/bag/frame_bag.hpp"

#include <fmt/format.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/bag/stereo_bag.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/frame_io.hpp"
#include "validation/ground_truth/ground_truth.hpp"

namespace twin::validation {
namespace {

namespace fs = std::filesystem;

bag::Transform TfOf(const Eigen::Isometry3d& parent_from_child, const std::string& parent,
                    const std::string& child, uint64_t stamp) {
  bag::Transform t;
  t.header = {stamp, parent};
  t.child_frame_id = child;
  const Eigen::Vector3d p = parent_from_child.translation() / 1000.0;  // mm -> m
  t.t = {p.x(), p.y(), p.z()};
  const Eigen::Quaterniond q(parent_from_child.linear());
  t.q = {q.x(), q.y(), q.z(), q.w()};
  return t;
}

bag::Image ImageOf(const cv::Mat& m, const std::string& encoding, const std::string& frame,
                   uint64_t stamp) {
  bag::Image im;
  im.header = {stamp, frame};
  im.height = static_cast<uint32_t>(m.rows);
  im.width = static_cast<uint32_t>(m.cols);
  im.encoding = encoding;
  im.step = static_cast<uint32_t>(m.cols * m.elemSize());
  im.data.resize(static_cast<size_t>(im.step) * m.rows);
  for (int r = 0; r < m.rows; ++r)
    std::memcpy(im.data.data() + static_cast<size_t>(r) * im.step, m.ptr(r), im.step);
  return im;
}

cv::Mat Read(const fs::path& dir, const std::string& name, int type) {
  const fs::path p = dir / name;
  if (!io::IsFile(p)) throw InputError(fmt::format("frame '{}' lacks {}", dir.string(), name));
  cv::Mat m = io::ReadImage(p);
  if (m.type() != type)
    throw InputError(fmt::format("'{}' is not a {} image", p.string(),
                                 type == CV_32F  ? "float32"
                                 : type == CV_8U ? "8-bit grey"
                                                 : "8-bit colour"));
  return m;
}

bag::CameraInfo InfoOf(const sim::Intrinsics& c, const cv::Mat& R, const cv::Mat& P,
                       const std::string& frame, uint64_t stamp) {
  bag::CameraInfo info;
  info.header = {stamp, frame};
  info.width = static_cast<uint32_t>(c.width_px);
  info.height = static_cast<uint32_t>(c.height_px);
  info.distortion_model = "plumb_bob";
  const std::array<double, 5> d = c.distortion.ToOpenCv();
  info.d.assign(d.begin(), d.end());
  const Eigen::Matrix3d K = c.K();
  for (int i = 0; i < 9; ++i) info.k[i] = K(i / 3, i % 3);
  for (int i = 0; i < 9; ++i) info.r[i] = R.at<double>(i / 3, i % 3);
  for (int i = 0; i < 12; ++i) {
    const double v = P.at<double>(i / 4, i % 4);
    info.p[i] = i % 4 == 3 ? v / 1000.0 : v;  // the column of f * T: mm -> m
  }
  return info;
}

// PCL's packing of a colour into a float (rgb: 0x00RRGGBB), as RViz and PCL read it.
float PackRgb(const Eigen::Matrix<uint8_t, 3, 1>& c) {
  const uint32_t v = (uint32_t{c[0]} << 16) | (uint32_t{c[1]} << 8) | c[2];
  float f;
  std::memcpy(&f, &v, 4);
  return f;
}

bag::PointCloud2 CloudOf(const io::ColoredCloud& cloud, uint64_t stamp) {
  bag::PointCloud2 pc;
  pc.header = {stamp, kLeftFrame};
  pc.height = 1;
  pc.width = static_cast<uint32_t>(cloud.points_mm.size());
  pc.fields = {
      {"x", 0, 7, 1}, {"y", 4, 7, 1}, {"z", 8, 7, 1}, {"rgb", 12, 7, 1}, {"label", 16, 2, 1}};
  pc.point_step = 20;  // 17 bytes, padded to 4
  pc.row_step = pc.point_step * pc.width;
  pc.data.assign(static_cast<size_t>(pc.row_step), 0);
  bool dense = true;
  for (size_t i = 0; i < cloud.points_mm.size(); ++i) {
    uint8_t* p = pc.data.data() + i * pc.point_step;
    const Eigen::Vector3f m = cloud.points_mm[i] / 1000.0f;
    dense = dense && m.allFinite();
    std::memcpy(p, m.data(), 12);
    const float rgb = PackRgb(cloud.rgb[i]);
    std::memcpy(p + 12, &rgb, 4);
    p[16] = cloud.labels.empty() ? 0 : cloud.labels[i];
  }
  pc.is_dense = dense;
  return pc;
}

cv::Mat Metres(const cv::Mat& mm) {
  cv::Mat m;
  mm.convertTo(m, CV_32F, 1.0 / 1000.0);
  return m;
}

}  // namespace

uint64_t FrameStampNs(int frame, double fps) {
  return kBagEpochNs + static_cast<uint64_t>(std::llround(frame * 1e9 / fps));
}

FrameData ReadFrameFolder(const fs::path& dir) {
  FrameData f;
  f.cameras = io::ReadJson(dir / "cameras.json");
  f.poses = io::ReadJson(dir / "poses.json");
  f.left = Read(dir, "left.png", CV_8UC3);
  f.right = Read(dir, "right.png", CV_8UC3);
  f.depth_left = Read(dir, "depth_left.tiff", CV_32F);
  f.depth_right = Read(dir, "depth_right.tiff", CV_32F);
  f.labels_left = Read(dir, "labels_left.png", CV_8U);
  f.labels_right = Read(dir, "labels_right.png", CV_8U);
  f.disparity_left = Read(dir, "disparity_left.tiff", CV_32F);
  if (!io::IsFile(dir / "gt_cloud_left.ply"))
    throw InputError(fmt::format("frame '{}' lacks gt_cloud_left.ply", dir.string()));
  f.gt_cloud = pipeline::ReadPly(dir / "gt_cloud_left.ply");
  return f;
}

FrameData FrameDataOf(const sim::Scene& scene, const sim::StereoRig& rig, const sim::Frame& fr) {
  FrameData f;
  f.cameras = sim::CamerasJson(rig);
  f.poses = sim::PosesJson(scene, fr);
  f.left = fr.left().rgb;
  f.right = fr.right().rgb;
  f.depth_left = fr.left().depth_mm;
  f.depth_right = fr.right().depth_mm;
  f.labels_left = fr.left().labels;
  f.labels_right = fr.right().labels;
  f.disparity_left = fr.disparity_left;
  f.gt_cloud = sim::GroundTruthCloud(rig, fr);
  return f;
}

std::vector<bag::BagMessage> FrameMessages(const FrameData& f, uint64_t stamp, bool first) {
  const RigCameras c = RigCameras::FromJson(f.cameras, "the frame's cameras.json");
  for (const cv::Mat* m : {&f.left, &f.right, &f.depth_left, &f.depth_right, &f.labels_left,
                           &f.labels_right, &f.disparity_left}) {
    if (m->cols != c.left.width_px || m->rows != c.left.height_px)
      throw InputError(fmt::format("the frame's images differ in size from cameras.json's {}x{}",
                                   c.left.width_px, c.left.height_px));
  }
  // The rectification a ROS stereo pipeline uses, as `calibrate pinhole` rectifies, zero
  // disparity at the rig's convergence point.
  const Eigen::Vector3d at =
      c.rig_from_left.inverse() * Eigen::Vector3d(0, 0, c.convergence_distance_mm);
  const pipeline::PinholeStereo s = ExactPinhole(c, cv::Vec3d(at.x(), at.y(), at.z()));

  std::vector<bag::BagMessage> out;
  auto add = [&](const std::string& topic, bag::Message m) {
    out.push_back({topic, stamp, std::move(m)});
  };
  if (first) {
    bag::TfMessage tf;
    tf.transforms.push_back(TfOf(c.rig_from_left, kRigFrame, kLeftFrame, stamp));
    tf.transforms.push_back(TfOf(c.right_from_left.inverse(), kLeftFrame, kRightFrame, stamp));
    add("/tf_static", tf);
  }
  cv::Mat rgb;
  cv::cvtColor(f.left, rgb, cv::COLOR_BGR2RGB);
  add("/stereo/left/image_raw", ImageOf(rgb, "rgb8", kLeftFrame, stamp));
  add("/stereo/left/camera_info", InfoOf(c.left, s.R1, s.P1, kLeftFrame, stamp));
  cv::cvtColor(f.right, rgb, cv::COLOR_BGR2RGB);
  add("/stereo/right/image_raw", ImageOf(rgb, "rgb8", kRightFrame, stamp));
  add("/stereo/right/camera_info", InfoOf(c.right, s.R2, s.P2, kRightFrame, stamp));

  bag::TfMessage truth;
  if (!f.poses.is_object()) throw InputError("the frame's poses.json is not an object");
  for (const auto& [key, value] : f.poses.items()) {
    const std::string prefix = "cam_left_from_";
    if (key.rfind(prefix, 0) != 0) continue;
    Eigen::Isometry3d pose;
    try {
      pose = RigidFromJson(value);
    } catch (const std::exception& e) {
      throw InputError(fmt::format("the frame's poses.json: {} is malformed ({})", key, e.what()));
    }
    truth.transforms.push_back(
        TfOf(pose, kLeftFrame, kTruthPrefix + key.substr(prefix.size()), stamp));
  }
  add("/tf", truth);
  add("/truth/left/depth", ImageOf(Metres(f.depth_left), "32FC1", kLeftFrame, stamp));
  add("/truth/right/depth", ImageOf(Metres(f.depth_right), "32FC1", kRightFrame, stamp));
  add("/truth/left/labels", ImageOf(f.labels_left, "mono8", kLeftFrame, stamp));
  add("/truth/right/labels", ImageOf(f.labels_right, "mono8", kRightFrame, stamp));
  add("/truth/left/disparity", ImageOf(f.disparity_left, "32FC1", kLeftFrame, stamp));
  add("/truth/left/cloud", CloudOf(f.gt_cloud, stamp));
  return out;
}

std::vector<BagTruthFrame> ReadTruthFrames(const fs::path& path, const std::string& left_topic,
                                           const std::string& right_topic,
                                           const std::string& object) {
  const std::string labels_topic = "/truth/left/labels", child = kTruthPrefix + object;
  const bag::BagContents c = bag::ReadBag(path, {left_topic, right_topic, labels_topic, "/tf"});
  const bag::StereoBag sb = bag::StereoPairsOf(c, path, left_topic, right_topic, 1000000);
  std::map<uint64_t, const bag::Image*> labels;
  std::map<uint64_t, Eigen::Isometry3d> poses;
  for (const bag::BagMessage& m : c.messages) {
    if (m.topic == labels_topic && std::holds_alternative<bag::Image>(m.message)) {
      const bag::Image& im = std::get<bag::Image>(m.message);
      labels[im.header.stamp_ns] = &im;
    } else if (m.topic == "/tf" && std::holds_alternative<bag::TfMessage>(m.message)) {
      for (const bag::Transform& t : std::get<bag::TfMessage>(m.message).transforms) {
        if (t.child_frame_id != child || t.header.frame_id != kLeftFrame) continue;
        Eigen::Isometry3d p = Eigen::Isometry3d::Identity();
        p.linear() = Eigen::Quaterniond(t.q[3], t.q[0], t.q[1], t.q[2]).normalized().matrix();
        p.translation() = Eigen::Vector3d(t.t[0], t.t[1], t.t[2]) * 1000.0;  // m -> mm
        poses[t.header.stamp_ns] = p;
      }
    }
  }
  std::vector<BagTruthFrame> out;
  for (const bag::StereoPair& p : sb.pairs) {
    const auto l = labels.find(p.stamp_ns);
    const auto pose = poses.find(p.stamp_ns);
    const std::string at =
        fmt::format("{}.{:09d} s", p.stamp_ns / 1000000000ull, p.stamp_ns % 1000000000ull);
    if (l == labels.end() || l->second->encoding != "mono8")
      throw InputError(
          fmt::format("bag '{}' has no mono8 {} at {} (the truth this experiment "
                      "scores against; reconstruct --bag and register need none)",
                      path.string(), labels_topic, at));
    if (pose == poses.end())
      throw InputError(
          fmt::format("bag '{}' has no /tf {} -> {} at {} (the truth this "
                      "experiment scores against)",
                      path.string(), kLeftFrame, child, at));
    BagTruthFrame f;
    f.stamp_ns = p.stamp_ns;
    f.left = p.left;
    f.right = p.right;
    f.labels_left = bag::ImageMat(
        *l->second, fmt::format("bag '{}': {} at {}", path.string(), labels_topic, at));
    if (f.labels_left.size() != p.left.size())
      throw InputError(fmt::format("bag '{}': {} at {} is not the left image's size", path.string(),
                                   labels_topic, at));
    f.cam_left_from_object = pose->second;
    out.push_back(std::move(f));
  }
  return out;
}

BagExportResult ExportRender(const fs::path& render_dir, const fs::path& out,
                             const BagExportOptions& o, const Log& log) {
  if (!fs::is_directory(render_dir))
    throw InputError(fmt::format("'{}' is not a render folder", render_dir.string()));
  bag::FormatOf(out);
  std::vector<fs::path> frames;
  for (int i = 0;; ++i) {
    const fs::path f = render_dir / fmt::format("frame_{:04d}", i);
    if (!fs::is_directory(f)) break;
    frames.push_back(f);
  }
  if (frames.empty())
    throw InputError(fmt::format("'{}' holds no frames (frame_0000/ ...)", render_dir.string()));
  BagExportResult r;
  r.fps = o.fps;
  if (r.fps == 0) {
    r.fps = kDefaultFps;
    const fs::path run = render_dir / "run.json";
    if (io::IsFile(run)) {
      const nlohmann::json j = io::ReadJson(run);
      if (j.contains("fps")) {
        if (!j["fps"].is_number() || !(j["fps"].get<double>() > 0))
          throw InputError(fmt::format("'{}': fps must be a number > 0", run.string()));
        r.fps = j["fps"].get<double>();
      }
    }
  }
  if (!(r.fps > 0 && r.fps <= 1e6))
    throw InputError(fmt::format("--fps: {} is outside (0, 1e6]", r.fps));
  auto writer = bag::BagWriter::Open(out, o.write);
  const auto t0 = std::chrono::steady_clock::now();
  for (size_t i = 0; i < frames.size(); ++i) {
    std::vector<bag::BagMessage> messages;
    try {
      messages = FrameMessages(ReadFrameFolder(frames[i]), FrameStampNs(static_cast<int>(i), r.fps),
                               i == 0);
    } catch (const InputError& e) {
      throw InputError(fmt::format("{}: {}", frames[i].string(), e.what()));
    }
    for (const bag::BagMessage& m : messages) writer->Write(m);
    r.messages += messages.size();
    ++r.frames;
    if (log && (i + 1 == frames.size() || (i + 1) % 10 == 0)) {
      const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      log(fmt::format("bag: frame {}/{}, {} messages, {} left", i + 1, frames.size(), r.messages,
                      Duration(s / (i + 1) * (frames.size() - i - 1))));
    }
  }
  writer->Close();
  return r;
}

}  // namespace twin::validation
