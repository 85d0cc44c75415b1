// The ROS messages the bench writes to and reads from bags, as plain structs: the fields of
// sensor_msgs/Image, sensor_msgs/CameraInfo, sensor_msgs/PointCloud2 and tf2_msgs/TFMessage,
// common to ROS 1 and ROS 2. Units are ROS's (REP 103, REP 118): metres for transforms, clouds and
// depth images, pixels for disparities and camera matrices, nanoseconds since the Unix epoch for
// stamps. Nothing here depends on ROS, and the header is C++17: ros1_bag.cpp, which includes
// ROS 1's generated headers (C++17 only), includes it too.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <variant>
#include <vector>

namespace twin::bag {

struct Header {
  uint64_t stamp_ns = 0;  // ROS 1 and 2 split it into seconds and nanoseconds
  std::string frame_id;
};

struct Image {
  Header header;
  uint32_t height = 0, width = 0;
  std::string encoding;  // "rgb8", "mono8", "32FC1" (sensor_msgs/image_encodings)
  uint8_t is_bigendian = 0;
  uint32_t step = 0;  // bytes a row
  std::vector<uint8_t> data;
};

struct CameraInfo {
  Header header;
  uint32_t height = 0, width = 0;
  std::string distortion_model;  // "plumb_bob": d = [k1, k2, t1, t2, k3], OpenCV's order
  std::vector<double> d;
  std::array<double, 9> k{};   // row-major, px
  std::array<double, 9> r{};   // rectification rotation, row-major
  std::array<double, 12> p{};  // rectified projection, row-major; p[3] = -fx' * baseline (m)
  uint32_t binning_x = 0, binning_y = 0;
  uint32_t roi_x_offset = 0, roi_y_offset = 0, roi_height = 0, roi_width = 0;
  bool roi_do_rectify = false;
};

struct Transform {
  Header header;                        // header.frame_id: the parent
  std::string child_frame_id;           // parent_from_child
  std::array<double, 3> t{};            // m
  std::array<double, 4> q{0, 0, 0, 1};  // x, y, z, w
};

struct TfMessage {
  std::vector<Transform> transforms;
};

struct PointField {
  std::string name;
  uint32_t offset = 0;
  uint8_t datatype = 0;  // 2 UINT8, 6 UINT32, 7 FLOAT32 (sensor_msgs/PointField)
  uint32_t count = 1;
};

struct PointCloud2 {
  Header header;
  uint32_t height = 0, width = 0;
  std::vector<PointField> fields;
  bool is_bigendian = false;
  uint32_t point_step = 0, row_step = 0;
  std::vector<uint8_t> data;
  bool is_dense = false;
};

using Message = std::variant<Image, CameraInfo, TfMessage, PointCloud2>;

// The ROS type names ("sensor_msgs/Image"; ROS 2 puts "msg/" in the middle).
std::string RosType(const Message& m);

struct BagMessage {
  std::string topic;
  uint64_t log_time_ns = 0;  // when it was recorded; the bench records at the header's stamp
  Message message;
};

// Equal topics, times and messages (field by field, through their encodings).
bool operator==(const BagMessage& a, const BagMessage& b);

}  // namespace twin::bag
