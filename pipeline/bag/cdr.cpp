#include "pipeline/bag/cdr.hpp"

#include <cstring>
#include <stdexcept>
#include <type_traits>

namespace twin::bag {
namespace {

// Alignment counts from the end of the 4-byte encapsulation header, as XCDR1 says.
class CdrWriter {
 public:
  CdrWriter() { out_.assign("\x00\x01\x00\x00", 4); }  // CDR_LE
  template <typename T>
  void Put(T v) {
    static_assert(std::is_arithmetic_v<T>);
    Align(sizeof(T));
    out_.append(reinterpret_cast<const char*>(&v), sizeof(T));
  }
  void PutString(const std::string& s) {
    Put<uint32_t>(static_cast<uint32_t>(s.size() + 1));
    out_.append(s);
    out_.push_back('\0');
  }
  void PutBytes(const std::vector<uint8_t>& v) {
    Put<uint32_t>(static_cast<uint32_t>(v.size()));
    out_.append(reinterpret_cast<const char*>(v.data()), v.size());
  }
  template <typename T, size_t N>
  void PutArray(const std::array<T, N>& a) {
    for (T v : a) Put(v);
  }
  void PutHeader(const Header& h) {
    Put<int32_t>(static_cast<int32_t>(h.stamp_ns / 1000000000ull));
    Put<uint32_t>(static_cast<uint32_t>(h.stamp_ns % 1000000000ull));
    PutString(h.frame_id);
  }
  std::string Take() { return std::move(out_); }

 private:
  void Align(size_t n) {
    while ((out_.size() - 4) % n != 0) out_.push_back('\0');
  }
  std::string out_;
};

class CdrReader {
 public:
  explicit CdrReader(std::string_view in) : in_(in) {
    if (in_.size() < 4) throw std::runtime_error("shorter than the CDR encapsulation header");
    if (in_[0] != 0 || in_[1] != 1)
      throw std::runtime_error("not little-endian CDR (encapsulation " +
                               std::to_string(static_cast<uint8_t>(in_[0])) + "," +
                               std::to_string(static_cast<uint8_t>(in_[1])) + ")");
    at_ = 4;
  }
  template <typename T>
  T Get() {
    Align(sizeof(T));
    Need(sizeof(T));
    T v;
    std::memcpy(&v, in_.data() + at_, sizeof(T));
    at_ += sizeof(T);
    return v;
  }
  std::string GetString() {
    const uint32_t n = Get<uint32_t>();
    if (n == 0) throw std::runtime_error("a string without its terminator");
    Need(n);
    if (in_[at_ + n - 1] != '\0') throw std::runtime_error("a string without its terminator");
    std::string s(in_.data() + at_, n - 1);
    at_ += n;
    return s;
  }
  std::vector<uint8_t> GetBytes() {
    const uint32_t n = Get<uint32_t>();
    Need(n);
    std::vector<uint8_t> v(in_.begin() + at_, in_.begin() + at_ + n);
    at_ += n;
    return v;
  }
  // A sequence's length, checked against what is left at `min_bytes` an element.
  uint32_t GetCount(size_t min_bytes) {
    const uint32_t n = Get<uint32_t>();
    if (static_cast<uint64_t>(n) * min_bytes > in_.size() - at_)
      throw std::runtime_error("a sequence of " + std::to_string(n) +
                               " elements longer than the message");
    return n;
  }
  template <typename T, size_t N>
  void GetArray(std::array<T, N>* a) {
    for (T& v : *a) v = Get<T>();
  }
  Header GetHeader() {
    Header h;
    const int32_t sec = Get<int32_t>();
    const uint32_t nsec = Get<uint32_t>();
    if (sec < 0 || nsec >= 1000000000u) throw std::runtime_error("a stamp out of range");
    h.stamp_ns = static_cast<uint64_t>(sec) * 1000000000ull + nsec;
    h.frame_id = GetString();
    return h;
  }
  void End() const {
    // Up to 3 bytes of padding may follow the last field (rmw pads to 4).
    if (in_.size() - at_ > 3)
      throw std::runtime_error(std::to_string(in_.size() - at_) + " bytes after the message");
  }

 private:
  void Align(size_t n) {
    const size_t pad = (n - (at_ - 4) % n) % n;
    Need(pad);
    at_ += pad;
  }
  void Need(size_t n) const {
    if (n > in_.size() - at_) throw std::runtime_error("the message is short");
  }
  std::string_view in_;
  size_t at_ = 0;
};

void Encode(CdrWriter& w, const Image& m) {
  w.PutHeader(m.header);
  w.Put(m.height);
  w.Put(m.width);
  w.PutString(m.encoding);
  w.Put(m.is_bigendian);
  w.Put(m.step);
  w.PutBytes(m.data);
}

void Encode(CdrWriter& w, const CameraInfo& m) {
  w.PutHeader(m.header);
  w.Put(m.height);
  w.Put(m.width);
  w.PutString(m.distortion_model);
  w.Put<uint32_t>(static_cast<uint32_t>(m.d.size()));
  for (double v : m.d) w.Put(v);
  w.PutArray(m.k);
  w.PutArray(m.r);
  w.PutArray(m.p);
  w.Put(m.binning_x);
  w.Put(m.binning_y);
  w.Put(m.roi_x_offset);
  w.Put(m.roi_y_offset);
  w.Put(m.roi_height);
  w.Put(m.roi_width);
  w.Put<uint8_t>(m.roi_do_rectify ? 1 : 0);
}

void Encode(CdrWriter& w, const TfMessage& m) {
  w.Put<uint32_t>(static_cast<uint32_t>(m.transforms.size()));
  for (const Transform& t : m.transforms) {
    w.PutHeader(t.header);
    w.PutString(t.child_frame_id);
    w.PutArray(t.t);
    w.PutArray(t.q);
  }
}

void Encode(CdrWriter& w, const PointCloud2& m) {
  w.PutHeader(m.header);
  w.Put(m.height);
  w.Put(m.width);
  w.Put<uint32_t>(static_cast<uint32_t>(m.fields.size()));
  for (const PointField& f : m.fields) {
    w.PutString(f.name);
    w.Put(f.offset);
    w.Put(f.datatype);
    w.Put(f.count);
  }
  w.Put<uint8_t>(m.is_bigendian ? 1 : 0);
  w.Put(m.point_step);
  w.Put(m.row_step);
  w.PutBytes(m.data);
  w.Put<uint8_t>(m.is_dense ? 1 : 0);
}

bool GetBool(CdrReader& r) {
  const uint8_t b = r.Get<uint8_t>();
  if (b > 1) throw std::runtime_error("a bool of " + std::to_string(b));
  return b == 1;
}

Image DecodeImage(CdrReader& r) {
  Image m;
  m.header = r.GetHeader();
  m.height = r.Get<uint32_t>();
  m.width = r.Get<uint32_t>();
  m.encoding = r.GetString();
  m.is_bigendian = r.Get<uint8_t>();
  m.step = r.Get<uint32_t>();
  m.data = r.GetBytes();
  return m;
}

CameraInfo DecodeCameraInfo(CdrReader& r) {
  CameraInfo m;
  m.header = r.GetHeader();
  m.height = r.Get<uint32_t>();
  m.width = r.Get<uint32_t>();
  m.distortion_model = r.GetString();
  m.d.resize(r.GetCount(8));
  for (double& v : m.d) v = r.Get<double>();
  r.GetArray(&m.k);
  r.GetArray(&m.r);
  r.GetArray(&m.p);
  m.binning_x = r.Get<uint32_t>();
  m.binning_y = r.Get<uint32_t>();
  m.roi_x_offset = r.Get<uint32_t>();
  m.roi_y_offset = r.Get<uint32_t>();
  m.roi_height = r.Get<uint32_t>();
  m.roi_width = r.Get<uint32_t>();
  m.roi_do_rectify = GetBool(r);
  return m;
}

TfMessage DecodeTf(CdrReader& r) {
  TfMessage m;
  // A transform takes at least 8 (stamp) + 5 (frame) + 5 (child) + 56 (pose) bytes.
  m.transforms.resize(r.GetCount(74));
  for (Transform& t : m.transforms) {
    t.header = r.GetHeader();
    t.child_frame_id = r.GetString();
    r.GetArray(&t.t);
    r.GetArray(&t.q);
  }
  return m;
}

PointCloud2 DecodeCloud(CdrReader& r) {
  PointCloud2 m;
  m.header = r.GetHeader();
  m.height = r.Get<uint32_t>();
  m.width = r.Get<uint32_t>();
  m.fields.resize(r.GetCount(13));
  for (PointField& f : m.fields) {
    f.name = r.GetString();
    f.offset = r.Get<uint32_t>();
    f.datatype = r.Get<uint8_t>();
    f.count = r.Get<uint32_t>();
  }
  m.is_bigendian = GetBool(r);
  m.point_step = r.Get<uint32_t>();
  m.row_step = r.Get<uint32_t>();
  m.data = r.GetBytes();
  m.is_dense = GetBool(r);
  return m;
}

const char* const kSep =
    "================================================================================\n";

const std::string kTime =
    std::string(kSep) + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const std::string kHeader =
    std::string(kSep) + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" +
    kTime;

}  // namespace

std::string RosType(const Message& m) {
  return std::visit(
      [](const auto& v) -> std::string {
        using T = std::decay_t<decltype(v)>;
        if constexpr (std::is_same_v<T, Image>) return "sensor_msgs/Image";
        if constexpr (std::is_same_v<T, CameraInfo>) return "sensor_msgs/CameraInfo";
        if constexpr (std::is_same_v<T, TfMessage>) return "tf2_msgs/TFMessage";
        if constexpr (std::is_same_v<T, PointCloud2>) return "sensor_msgs/PointCloud2";
      },
      m);
}

std::string RosType2(const Message& m) {
  const std::string t = RosType(m);
  const size_t slash = t.find('/');
  return t.substr(0, slash) + "/msg" + t.substr(slash);
}

bool IsKnownRos2Type(const std::string& t) {
  return t == "sensor_msgs/msg/Image" || t == "sensor_msgs/msg/CameraInfo" ||
         t == "tf2_msgs/msg/TFMessage" || t == "sensor_msgs/msg/PointCloud2";
}

bool operator==(const BagMessage& a, const BagMessage& b) {
  return a.topic == b.topic && a.log_time_ns == b.log_time_ns &&
         a.message.index() == b.message.index() && EncodeCdr(a.message) == EncodeCdr(b.message);
}

std::string EncodeCdr(const Message& m) {
  CdrWriter w;
  std::visit([&](const auto& v) { Encode(w, v); }, m);
  return w.Take();
}

Message DecodeCdr(const std::string& type, std::string_view bytes) {
  CdrReader r(bytes);
  Message m;
  if (type == "sensor_msgs/msg/Image") {
    m = DecodeImage(r);
  } else if (type == "sensor_msgs/msg/CameraInfo") {
    m = DecodeCameraInfo(r);
  } else if (type == "tf2_msgs/msg/TFMessage") {
    m = DecodeTf(r);
  } else if (type == "sensor_msgs/msg/PointCloud2") {
    m = DecodeCloud(r);
  } else {
    throw std::runtime_error("no decoder for the type '" + type + "'");
  }
  r.End();
  return m;
}

std::string Ros2Definition(const std::string& type) {
  if (type == "sensor_msgs/msg/Image")
    return "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
           "uint8 is_bigendian\nuint32 step\nuint8[] data\n" +
           kHeader;
  if (type == "sensor_msgs/msg/CameraInfo")
    return "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
           "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
           "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n" +
           kHeader + kSep +
           "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\n"
           "uint32 height\nuint32 width\nbool do_rectify\n";
  if (type == "tf2_msgs/msg/TFMessage")
    return std::string("geometry_msgs/TransformStamped[] transforms\n") + kSep +
           "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
           "geometry_msgs/Transform transform\n" +
           kHeader + kSep +
           "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
           "geometry_msgs/Quaternion rotation\n" +
           kSep + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + kSep +
           "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
  if (type == "sensor_msgs/msg/PointCloud2")
    return "std_msgs/Header header\nuint32 height\nuint32 width\n"
           "sensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\n"
           "uint32 row_step\nuint8[] data\nbool is_dense\n" +
           kHeader + kSep +
           "MSG: sensor_msgs/PointField\nuint8 INT8 = 1\nuint8 UINT8 = 2\nuint8 INT16 = 3\n"
           "uint8 UINT16 = 4\nuint8 INT32 = 5\nuint8 UINT32 = 6\nuint8 FLOAT32 = 7\n"
           "uint8 FLOAT64 = 8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n";
  throw std::runtime_error("no definition for the type '" + type + "'");
}

}  // namespace twin::bag
