#include "pipeline/bag/stereo_bag.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <opencv2/imgproc.hpp>

#include "pipeline/bag/bag.hpp"
#include "pipeline/io/errors.hpp"

namespace twin::bag {
namespace {

namespace fs = std::filesystem;

std::string Stamp(uint64_t ns) {
  return fmt::format("{}.{:09d}", ns / 1000000000ull, ns % 1000000000ull);
}

std::string ImageTopics(const BagContents& c) {
  std::string list;
  for (const auto& [topic, info] : c.topics)
    if (info.type == "sensor_msgs/Image") list += (list.empty() ? "" : ", ") + topic;
  return list.empty() ? "none" : list;
}

cv::Mat Mat3(const std::array<double, 9>& a) {
  cv::Mat m(3, 3, CV_64F);
  for (int i = 0; i < 9; ++i) m.at<double>(i / 3, i % 3) = a[i];
  return m;
}

}  // namespace

cv::Mat ImageMat(const Image& im, const std::string& what) {
  int type = 0;
  if (im.encoding == "rgb8" || im.encoding == "bgr8") {
    type = CV_8UC3;
  } else if (im.encoding == "mono8") {
    type = CV_8U;
  } else {
    throw InputError(
        fmt::format("{} is {}; the pipeline reads rgb8, bgr8 and mono8", what, im.encoding));
  }
  const size_t row = static_cast<size_t>(im.width) * CV_ELEM_SIZE(type);
  if (im.width == 0 || im.height == 0 || im.step < row ||
      im.data.size() < static_cast<size_t>(im.step) * im.height)
    throw InputError(fmt::format("{} is {}x{} with step {} but holds {} bytes", what, im.width,
                                 im.height, im.step, im.data.size()));
  cv::Mat m(static_cast<int>(im.height), static_cast<int>(im.width), type);
  for (int r = 0; r < m.rows; ++r)
    std::memcpy(m.ptr(r), im.data.data() + static_cast<size_t>(r) * im.step, row);
  if (im.encoding == "rgb8") cv::cvtColor(m, m, cv::COLOR_RGB2BGR);
  return m;
}

std::string CameraInfoTopic(const std::string& image_topic) {
  const size_t slash = image_topic.rfind('/');
  return (slash == std::string::npos ? "" : image_topic.substr(0, slash + 1)) + "camera_info";
}

StereoBag ReadStereoBag(const fs::path& path, const std::string& left_topic,
                        const std::string& right_topic, uint64_t tolerance_ns) {
  if (left_topic == right_topic)
    throw InputError(fmt::format("--left-topic and --right-topic are both '{}'", left_topic));
  return StereoPairsOf(ReadBag(path, {left_topic, right_topic, CameraInfoTopic(left_topic),
                                      CameraInfoTopic(right_topic)}),
                       path, left_topic, right_topic, tolerance_ns);
}

StereoBag StereoPairsOf(const BagContents& c, const fs::path& path, const std::string& left_topic,
                        const std::string& right_topic, uint64_t tolerance_ns) {
  if (left_topic == right_topic)
    throw InputError(fmt::format("--left-topic and --right-topic are both '{}'", left_topic));
  const std::string li = CameraInfoTopic(left_topic), ri = CameraInfoTopic(right_topic);
  for (const std::string& t : {left_topic, right_topic}) {
    if (!c.topics.count(t))
      throw InputError(fmt::format("bag '{}' has no topic '{}' (its image topics: {})",
                                   path.string(), t, ImageTopics(c)));
    if (c.topics.at(t).type != "sensor_msgs/Image")
      throw InputError(fmt::format("bag '{}': topic '{}' carries {}, not sensor_msgs/Image",
                                   path.string(), t, c.topics.at(t).type));
  }
  StereoBag out;
  std::vector<const Image*> left, right;
  for (const BagMessage& m : c.messages) {
    if (m.topic == left_topic) left.push_back(&std::get<Image>(m.message));
    if (m.topic == right_topic) right.push_back(&std::get<Image>(m.message));
    if ((m.topic == li || m.topic == ri) && std::holds_alternative<CameraInfo>(m.message))
      (m.topic == li ? out.left_info : out.right_info).push_back(std::get<CameraInfo>(m.message));
  }
  if (!out.left_info.empty()) out.left_info_topic = li;
  if (!out.right_info.empty()) out.right_info_topic = ri;
  auto by_stamp = [](const Image* a, const Image* b) {
    return a->header.stamp_ns < b->header.stamp_ns;
  };
  std::stable_sort(left.begin(), left.end(), by_stamp);
  std::stable_sort(right.begin(), right.end(), by_stamp);
  for (const Image* l : left) {
    const uint64_t t = l->header.stamp_ns;
    auto it = std::lower_bound(right.begin(), right.end(), l, by_stamp);
    const Image* best = nullptr;
    uint64_t gap = UINT64_MAX;
    for (auto k : {it, it == right.begin() ? it : it - 1}) {
      if (k == right.end()) continue;
      const uint64_t s = (*k)->header.stamp_ns, d = s > t ? s - t : t - s;
      if (d < gap) gap = d, best = *k;
    }
    if (!best || gap > tolerance_ns)
      throw InputError(
          fmt::format("bag '{}': the left image at {} s has no right image within {} ms{}",
                      path.string(), Stamp(t), tolerance_ns / 1e6,
                      best ? fmt::format(" (the nearest is {:.3f} ms away)", gap / 1e6) : ""));
    StereoPair p;
    p.stamp_ns = t;
    p.left = ImageMat(*l, fmt::format("bag '{}': the image on '{}' at {} s", path.string(),
                                      left_topic, Stamp(t)));
    p.right = ImageMat(*best, fmt::format("bag '{}': the image on '{}' at {} s", path.string(),
                                          right_topic, Stamp(best->header.stamp_ns)));
    if (p.left.size() != p.right.size() || p.left.type() != p.right.type())
      throw InputError(fmt::format(
          "bag '{}': the images at {} s differ in size or encoding "
          "({}x{} and {}x{})",
          path.string(), Stamp(t), p.left.cols, p.left.rows, p.right.cols, p.right.rows));
    out.pairs.push_back(std::move(p));
  }
  if (out.pairs.empty())
    throw InputError(
        fmt::format("bag '{}': topic '{}' holds no images", path.string(), left_topic));
  return out;
}

pipeline::PinholeStereo PinholeFromCameraInfo(const CameraInfo& l, const CameraInfo& r,
                                              const std::string& what) {
  for (const CameraInfo* c : {&l, &r}) {
    const bool plumb = c->distortion_model == "plumb_bob" && c->d.size() == 5;
    const bool none =
        c->d.empty() || std::all_of(c->d.begin(), c->d.end(), [](double v) { return v == 0; });
    if (!plumb && !none)
      throw InputError(
          fmt::format("{}: distortion model '{}' with {} coefficients (the "
                      "pipeline reads plumb_bob's five)",
                      what, c->distortion_model, c->d.size()));
    for (double v : c->k)
      if (!std::isfinite(v)) throw InputError(what + ": K has a value that is not finite");
    for (double v : c->p)
      if (!std::isfinite(v)) throw InputError(what + ": P has a value that is not finite");
  }
  if (l.width != r.width || l.height != r.height || l.width == 0 || l.height == 0)
    throw InputError(fmt::format("{}: the cameras are {}x{} and {}x{}", what, l.width, l.height,
                                 r.width, r.height));
  // A rectified horizontal pair: both P share f and the rows; the left's P has no translation.
  const double f = l.p[0];
  if (!(f > 0) || l.p[5] != f || r.p[0] != f || r.p[5] != f || l.p[6] != r.p[6] || l.p[3] != 0 ||
      l.p[7] != 0 || r.p[7] != 0 || r.p[3] == 0)
    throw InputError(fmt::format(
        "{}: R and P are not those of a rectified horizontal stereo pair (P must share f and "
        "cy, and only the right's P[0][3] = -f * baseline may be non-zero)",
        what));
  pipeline::PinholeStereo s;
  s.image_size = cv::Size(static_cast<int>(l.width), static_cast<int>(l.height));
  s.K1 = Mat3(l.k);
  s.K2 = Mat3(r.k);
  s.D1 = cv::Mat::zeros(1, 5, CV_64F);
  s.D2 = cv::Mat::zeros(1, 5, CV_64F);
  for (size_t i = 0; i < l.d.size() && i < 5; ++i) s.D1.at<double>(0, static_cast<int>(i)) = l.d[i];
  for (size_t i = 0; i < r.d.size() && i < 5; ++i) s.D2.at<double>(0, static_cast<int>(i)) = r.d[i];
  s.R1 = Mat3(l.r);
  s.R2 = Mat3(r.r);
  for (const cv::Mat* R : {&s.R1, &s.R2}) {
    if (cv::norm(*R * R->t(), cv::Mat::eye(3, 3, CV_64F)) > 1e-6 || cv::determinant(*R) < 0)
      throw InputError(what + ": R is not a rotation");
  }
  s.P1 = cv::Mat(3, 4, CV_64F);
  s.P2 = cv::Mat(3, 4, CV_64F);
  for (int i = 0; i < 12; ++i) {
    const double k = i % 4 == 3 ? 1000.0 : 1.0;  // ROS's metres -> the pipeline's mm
    s.P1.at<double>(i / 4, i % 4) = l.p[i] * k;
    s.P2.at<double>(i / 4, i % 4) = r.p[i] * k;
  }
  const double tx = s.P2.at<double>(0, 3) / f;  // mm: -baseline
  const double cx1 = l.p[2], cx2 = r.p[2], cy = l.p[6];
  s.Q = (cv::Mat_<double>(4, 4) << 1, 0, 0, -cx1, 0, 1, 0, -cy, 0, 0, 0, f, 0, 0, -1.0 / tx,
         (cx1 - cx2) / tx);
  // right_from_left: rectified right = rectified left + (tx, 0, 0).
  s.R = s.R2.t() * s.R1;
  s.T = s.R2.t() * (cv::Mat_<double>(3, 1) << tx, 0, 0);
  s.principal_point_source_left = s.principal_point_source_right = "camera_info";
  return s;
}

}  // namespace twin::bag
