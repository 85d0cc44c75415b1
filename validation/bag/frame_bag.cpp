#include "validation/bag/frame_bag.hpp"

#include <fmt/format.h>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/bag/stereo_bag.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/frame_io.hpp"

namespace twin::validation {
namespace {

namespace fs = std::filesystem;

Eigen::Isometry3d Matrix(const nlohmann::json& j, const std::string& what) {
  if (!j.is_array() || j.size() != 4) throw InputError(what + " is not a 4x4 matrix");
  Eigen::Matrix4d m;
  for (int r = 0; r < 4; ++r) {
    if (!j[r].is_array() || j[r].size() != 4) throw InputError(what + " is not a 4x4 matrix");
    for (int c = 0; c < 4; ++c) {
      if (!j[r][c].is_number()) throw InputError(what + " is not a 4x4 matrix");
      m(r, c) = j[r][c].get<double>();
    }
  }
  Eigen::Isometry3d t;
  t.matrix() = m;
  return t;
}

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

struct CameraJson {
  cv::Mat K, D;
  int width = 0, height = 0;
};

CameraJson CameraOf(const nlohmann::json& cameras, const char* side, const std::string& file) {
  try {
    const nlohmann::json& c = cameras.at(side);
    CameraJson out;
    out.K = cv::Mat(3, 3, CV_64F);
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) out.K.at<double>(r, k) = c.at("K").at(r).at(k).get<double>();
    const std::vector<double> d = c.at("dist").get<std::vector<double>>();
    if (d.size() != 5) throw InputError("dist must have 5 coefficients");
    out.D = cv::Mat(d, true).reshape(1, 1);
    out.width = c.at("width").get<int>();
    out.height = c.at("height").get<int>();
    return out;
  } catch (const nlohmann::json::exception& e) {
    throw InputError(fmt::format("{}: camera '{}' is malformed ({})", file, side, e.what()));
  }
}

bag::CameraInfo InfoOf(const CameraJson& c, const cv::Mat& R, const cv::Mat& P,
                       const std::string& frame, uint64_t stamp) {
  bag::CameraInfo info;
  info.header = {stamp, frame};
  info.width = static_cast<uint32_t>(c.width);
  info.height = static_cast<uint32_t>(c.height);
  info.distortion_model = "plumb_bob";
  info.d.assign(c.D.begin<double>(), c.D.end<double>());
  for (int i = 0; i < 9; ++i) info.k[i] = c.K.at<double>(i / 3, i % 3);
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
  const char* const what = "the frame's cameras.json";
  const CameraJson left = CameraOf(f.cameras, "left", what);
  const CameraJson right = CameraOf(f.cameras, "right", what);
  Eigen::Isometry3d right_from_left, left_from_rig;
  double convergence_mm = 0;
  try {
    right_from_left = Matrix(f.cameras.at("right_from_left"), "right_from_left");
    left_from_rig = Matrix(f.cameras.at("left_from_rig"), "left_from_rig");
    convergence_mm = f.cameras.at("convergence_distance_mm").get<double>();
  } catch (const nlohmann::json::exception& e) {
    throw InputError(fmt::format("{} is malformed ({})", what, e.what()));
  } catch (const InputError& e) {
    throw InputError(fmt::format("{}: {}", what, e.what()));
  }
  for (const cv::Mat* m : {&f.right, &f.depth_left, &f.depth_right, &f.labels_left, &f.labels_right,
                           &f.disparity_left}) {
    if (m->size() != f.left.size() || f.left.cols != left.width || f.left.rows != left.height)
      throw InputError(fmt::format("the frame's images differ in size from cameras.json's {}x{}",
                                   left.width, left.height));
  }
  // The rectification a ROS stereo pipeline uses, as `calibrate pinhole` rectifies, zero
  // disparity at the rig's convergence point.
  cv::Mat R, T;
  cv::eigen2cv(Eigen::Matrix3d(right_from_left.linear()), R);
  cv::eigen2cv(Eigen::Vector3d(right_from_left.translation()), T);
  const Eigen::Vector3d at = left_from_rig * Eigen::Vector3d(0, 0, convergence_mm);
  const pipeline::PinholeStereo s = pipeline::PinholeFromCameras(
      left.K, left.D, right.K, right.D, R, T, cv::Size(left.width, left.height),
      cv::Vec3d(at.x(), at.y(), at.z()));

  std::vector<bag::BagMessage> out;
  auto add = [&](const std::string& topic, bag::Message m) {
    out.push_back({topic, stamp, std::move(m)});
  };
  if (first) {
    bag::TfMessage tf;
    tf.transforms.push_back(TfOf(left_from_rig.inverse(), kRigFrame, kLeftFrame, stamp));
    tf.transforms.push_back(TfOf(right_from_left.inverse(), kLeftFrame, kRightFrame, stamp));
    add("/tf_static", tf);
  }
  cv::Mat rgb;
  cv::cvtColor(f.left, rgb, cv::COLOR_BGR2RGB);
  add("/stereo/left/image_raw", ImageOf(rgb, "rgb8", kLeftFrame, stamp));
  add("/stereo/left/camera_info", InfoOf(left, s.R1, s.P1, kLeftFrame, stamp));
  cv::cvtColor(f.right, rgb, cv::COLOR_BGR2RGB);
  add("/stereo/right/image_raw", ImageOf(rgb, "rgb8", kRightFrame, stamp));
  add("/stereo/right/camera_info", InfoOf(right, s.R2, s.P2, kRightFrame, stamp));

  bag::TfMessage truth;
  if (!f.poses.is_object()) throw InputError("the frame's poses.json is not an object");
  for (const auto& [key, value] : f.poses.items()) {
    const std::string prefix = "cam_left_from_";
    if (key.rfind(prefix, 0) != 0) continue;
    truth.transforms.push_back(TfOf(Matrix(value, "the frame's poses.json: " + key), kLeftFrame,
                                    kTruthPrefix + key.substr(prefix.size()), stamp));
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
    const bag::Image& im = *l->second;
    if (im.width != static_cast<uint32_t>(p.left.cols) ||
        im.height != static_cast<uint32_t>(p.left.rows) || im.step < im.width ||
        im.data.size() < static_cast<size_t>(im.step) * im.height)
      throw InputError(fmt::format("bag '{}': {} at {} is not the left image's size", path.string(),
                                   labels_topic, at));
    f.labels_left = cv::Mat(static_cast<int>(im.height), static_cast<int>(im.width), CV_8U);
    for (int r = 0; r < f.labels_left.rows; ++r)
      std::memcpy(f.labels_left.ptr(r), im.data.data() + static_cast<size_t>(r) * im.step,
                  im.width);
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
    r.fps = 15;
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
