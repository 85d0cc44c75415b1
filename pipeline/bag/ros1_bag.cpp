// ROS 1 bags (format 2.0) through Debian's librosbag_storage, and the ROS 1 message types of
// Debian's sensor_msgs and tf2_msgs headers. The only file that includes them (boost among
// them), for the build's sake.
#include <fmt/format.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>
#include <tf2_msgs/TFMessage.h>

#include <algorithm>
#include <cstring>

#include "pipeline/bag/bag_internal.hpp"
#include "pipeline/bag/cdr.hpp"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::bag {
namespace {

namespace fs = std::filesystem;

ros::Time RosTime(uint64_t ns) {
  return ros::Time(static_cast<uint32_t>(ns / 1000000000ull),
                   static_cast<uint32_t>(ns % 1000000000ull));
}
uint64_t Ns(const ros::Time& t) { return static_cast<uint64_t>(t.sec) * 1000000000ull + t.nsec; }

std_msgs::Header ToRos(const Header& h) {
  std_msgs::Header r;
  r.stamp = RosTime(h.stamp_ns);
  r.frame_id = h.frame_id;
  return r;
}
Header FromRos(const std_msgs::Header& r) { return {Ns(r.stamp), r.frame_id}; }

template <typename A, typename B>
void CopyArray(const A& from, B* to) {
  std::copy(from.begin(), from.end(), to->begin());
}

sensor_msgs::Image ToRos(const Image& m) {
  sensor_msgs::Image r;
  r.header = ToRos(m.header);
  r.height = m.height;
  r.width = m.width;
  r.encoding = m.encoding;
  r.is_bigendian = m.is_bigendian;
  r.step = m.step;
  r.data = m.data;
  return r;
}
Image FromRos(const sensor_msgs::Image& r) {
  return {FromRos(r.header), r.height, r.width, r.encoding, r.is_bigendian, r.step, r.data};
}

sensor_msgs::CameraInfo ToRos(const CameraInfo& m) {
  sensor_msgs::CameraInfo r;
  r.header = ToRos(m.header);
  r.height = m.height;
  r.width = m.width;
  r.distortion_model = m.distortion_model;
  r.D = m.d;
  CopyArray(m.k, &r.K);
  CopyArray(m.r, &r.R);
  CopyArray(m.p, &r.P);
  r.binning_x = m.binning_x;
  r.binning_y = m.binning_y;
  r.roi.x_offset = m.roi_x_offset;
  r.roi.y_offset = m.roi_y_offset;
  r.roi.height = m.roi_height;
  r.roi.width = m.roi_width;
  r.roi.do_rectify = m.roi_do_rectify;
  return r;
}
CameraInfo FromRos(const sensor_msgs::CameraInfo& r) {
  CameraInfo m;
  m.header = FromRos(r.header);
  m.height = r.height;
  m.width = r.width;
  m.distortion_model = r.distortion_model;
  m.d = r.D;
  CopyArray(r.K, &m.k);
  CopyArray(r.R, &m.r);
  CopyArray(r.P, &m.p);
  m.binning_x = r.binning_x;
  m.binning_y = r.binning_y;
  m.roi_x_offset = r.roi.x_offset;
  m.roi_y_offset = r.roi.y_offset;
  m.roi_height = r.roi.height;
  m.roi_width = r.roi.width;
  m.roi_do_rectify = r.roi.do_rectify != 0;
  return m;
}

tf2_msgs::TFMessage ToRos(const TfMessage& m) {
  tf2_msgs::TFMessage r;
  for (const Transform& t : m.transforms) {
    geometry_msgs::TransformStamped s;
    s.header = ToRos(t.header);
    s.child_frame_id = t.child_frame_id;
    s.transform.translation.x = t.t[0];
    s.transform.translation.y = t.t[1];
    s.transform.translation.z = t.t[2];
    s.transform.rotation.x = t.q[0];
    s.transform.rotation.y = t.q[1];
    s.transform.rotation.z = t.q[2];
    s.transform.rotation.w = t.q[3];
    r.transforms.push_back(s);
  }
  return r;
}
TfMessage FromRos(const tf2_msgs::TFMessage& r) {
  TfMessage m;
  for (const geometry_msgs::TransformStamped& s : r.transforms) {
    const auto& tr = s.transform.translation;
    const auto& q = s.transform.rotation;
    m.transforms.push_back(
        {FromRos(s.header), s.child_frame_id, {tr.x, tr.y, tr.z}, {q.x, q.y, q.z, q.w}});
  }
  return m;
}

sensor_msgs::PointCloud2 ToRos(const PointCloud2& m) {
  sensor_msgs::PointCloud2 r;
  r.header = ToRos(m.header);
  r.height = m.height;
  r.width = m.width;
  for (const PointField& f : m.fields) {
    sensor_msgs::PointField p;
    p.name = f.name;
    p.offset = f.offset;
    p.datatype = f.datatype;
    p.count = f.count;
    r.fields.push_back(p);
  }
  r.is_bigendian = m.is_bigendian;
  r.point_step = m.point_step;
  r.row_step = m.row_step;
  r.data = m.data;
  r.is_dense = m.is_dense;
  return r;
}
PointCloud2 FromRos(const sensor_msgs::PointCloud2& r) {
  PointCloud2 m;
  m.header = FromRos(r.header);
  m.height = r.height;
  m.width = r.width;
  for (const sensor_msgs::PointField& p : r.fields)
    m.fields.push_back({p.name, p.offset, p.datatype, p.count});
  m.is_bigendian = r.is_bigendian != 0;
  m.point_step = r.point_step;
  m.row_step = r.row_step;
  m.data = r.data;
  m.is_dense = r.is_dense != 0;
  return m;
}

class Ros1Writer : public BagWriter {
 public:
  Ros1Writer(const fs::path& path, const BagWriteOptions& o)
      : path_(path), tmp_(io::TempName(path)) {
    try {
      bag_.open(tmp_.string(), rosbag::bagmode::Write);
    } catch (const rosbag::BagException& e) {
      throw InputError(fmt::format("cannot write '{}': {}", path.string(), e.what()));
    }
    bag_.setCompression(o.compression == "lz4"   ? rosbag::compression::LZ4
                        : o.compression == "bz2" ? rosbag::compression::BZ2
                                                 : rosbag::compression::Uncompressed);
    bag_.setChunkThreshold(static_cast<uint32_t>(std::min<uint64_t>(o.chunk_bytes, 1u << 30)));
  }
  ~Ros1Writer() override {
    if (!closed_) {
      try {
        bag_.close();
      } catch (...) {
      }
      std::error_code ec;
      fs::remove(tmp_, ec);
    }
  }
  void Write(const BagMessage& m) override {
    try {
      std::visit([&](const auto& v) { bag_.write(m.topic, RosTime(m.log_time_ns), ToRos(v)); },
                 m.message);
    } catch (const rosbag::BagException& e) {
      throw InputError(fmt::format("cannot write '{}': {}", path_.string(), e.what()));
    }
  }
  void Close() override {
    try {
      bag_.close();
    } catch (const rosbag::BagException& e) {
      throw InputError(fmt::format("cannot write '{}': {}", path_.string(), e.what()));
    }
    CommitBag(tmp_, path_);
    closed_ = true;
  }

 private:
  fs::path path_, tmp_;
  rosbag::Bag bag_;
  bool closed_ = false;
};

// In the child: the wanted messages as (topic, time, ROS 2 type, CDR), then the bag's topics.
std::string ReadHere(const fs::path& path, const std::set<std::string>& topics) {
  rosbag::Bag bag;
  try {
    bag.open(path.string(), rosbag::bagmode::Read);
  } catch (const rosbag::BagException& e) {
    throw InputError(fmt::format("bag '{}': {}", path.string(), e.what()));
  }
  std::string out;  // each wanted message after a 1, then a 0 and the topics
  std::map<std::string, TopicInfo> info;
  rosbag::View view(bag);
  for (const rosbag::MessageInstance& m : view) {
    TopicInfo& t = info[m.getTopic()];
    t.type = m.getDataType();
    ++t.count;
    if (!topics.empty() && !topics.count(m.getTopic())) continue;
    Message msg;
    const std::string& type = t.type;
    auto take = [&](auto tag) {
      using T = decltype(tag);
      const boost::shared_ptr<T> p = m.instantiate<T>();
      if (!p)
        throw InputError(fmt::format(
            "bag '{}': topic '{}' has a {} of another definition "
            "(md5 {}, the bench reads {})",
            path.string(), m.getTopic(), type, m.getMD5Sum(), ros::message_traits::md5sum<T>()));
      msg = FromRos(*p);
    };
    if (type == "sensor_msgs/Image")
      take(sensor_msgs::Image());
    else if (type == "sensor_msgs/CameraInfo")
      take(sensor_msgs::CameraInfo());
    else if (type == "tf2_msgs/TFMessage")
      take(tf2_msgs::TFMessage());
    else if (type == "sensor_msgs/PointCloud2")
      take(sensor_msgs::PointCloud2());
    else
      throw InputError(fmt::format("bag '{}': topic '{}' carries {}, which the bench does not read",
                                   path.string(), m.getTopic(), type));
    io::PutValue<uint8_t>(&out, 1);
    io::PutString(&out, m.getTopic());
    io::PutValue<uint64_t>(&out, Ns(m.getTime()));
    io::PutString(&out, RosType2(msg));
    io::PutString(&out, EncodeCdr(msg));
  }
  io::PutValue<uint8_t>(&out, 0);
  io::PutValue<uint64_t>(&out, info.size());
  for (const auto& [topic, t] : info) {
    io::PutString(&out, topic);
    io::PutString(&out, t.type);
    io::PutValue<uint64_t>(&out, t.count);
  }
  return out;
}

}  // namespace

std::unique_ptr<BagWriter> OpenRos1(const fs::path& path, const BagWriteOptions& o) {
  return std::make_unique<Ros1Writer>(path, o);
}

BagContents ReadRos1(const fs::path& path, const std::set<std::string>& topics) {
  if (!io::IsFile(path)) throw InputError(fmt::format("cannot read bag '{}'", path.string()));
  const std::string bytes =
      io::RunIsolated([&] { return ReadHere(path, topics); },
                      fmt::format("bag '{}' cannot be read", path.string()), 600);
  BagContents c;
  size_t at = 0;
  while (io::TakeValue<uint8_t>(bytes, &at) == 1) {
    BagMessage m;
    m.topic = io::TakeString(bytes, &at);
    m.log_time_ns = io::TakeValue<uint64_t>(bytes, &at);
    const std::string type = io::TakeString(bytes, &at);
    m.message = DecodeCdr(type, io::TakeString(bytes, &at));
    c.messages.push_back(std::move(m));
  }
  for (uint64_t i = 0, n = io::TakeValue<uint64_t>(bytes, &at); i < n; ++i) {
    const std::string topic = io::TakeString(bytes, &at);
    TopicInfo& t = c.topics[topic];
    t.type = io::TakeString(bytes, &at);
    t.count = io::TakeValue<uint64_t>(bytes, &at);
  }
  return c;
}

}  // namespace twin::bag
