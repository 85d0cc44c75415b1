// Bags (pipeline/bag): every message type through both formats and every compression, read back
// equal; malformed files refused with one InputError; stereo pairs and the camera_info
// calibration. tests/bag/check_bag.py reads the MCAP with the reference reader.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>

#include "pipeline/bag/bag.hpp"
#include "pipeline/bag/cdr.hpp"
#include "pipeline/bag/stereo_bag.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "tests/test_util.hpp"

namespace twin::bag {

void PrintTo(const BagMessage& m, std::ostream* os) {
  *os << m.topic << " at " << m.log_time_ns << " (" << RosType(m.message) << ", "
      << EncodeCdr(m.message).size() << " bytes of CDR)";
}

namespace {

namespace fs = std::filesystem;

constexpr uint64_t kT0 = 1704067200ull * 1000000000ull;

Image SomeImage(uint64_t t, const std::string& frame, uint8_t seed, int w = 7, int h = 3) {
  Image im;
  im.header = {t, frame};
  im.width = static_cast<uint32_t>(w);
  im.height = static_cast<uint32_t>(h);
  im.encoding = "rgb8";
  im.step = im.width * 3;
  for (uint32_t i = 0; i < im.step * im.height; ++i) im.data.push_back(uint8_t(i * 7 + seed));
  return im;
}

CameraInfo SomeInfo(uint64_t t) {
  CameraInfo c;
  c.header = {t, "cam"};
  c.width = 7;
  c.height = 3;
  c.distortion_model = "plumb_bob";
  c.d = {0.1, -0.2, 1e-3, -1e-4, 0.05};
  for (int i = 0; i < 9; ++i) c.k[i] = i + 0.5, c.r[i] = -i * 0.25;
  for (int i = 0; i < 12; ++i) c.p[i] = i * 1e-3;
  c.binning_x = 2;
  c.roi_width = 5;
  c.roi_do_rectify = true;
  return c;
}

std::vector<BagMessage> AllTypes() {
  std::vector<BagMessage> v;
  TfMessage tf;
  Transform a;  // field by field: gcc 12 warns of nested strings in a braced aggregate
  a.header.stamp_ns = kT0;
  a.header.frame_id = "a";
  a.child_frame_id = "b";
  a.t = {1, -2, 3e-9};
  a.q = {0, 0, std::sqrt(0.5), std::sqrt(0.5)};
  tf.transforms.push_back(a);
  Transform b;
  b.header.stamp_ns = kT0 + 1;
  b.child_frame_id = "truth/skull";
  tf.transforms.push_back(b);
  v.push_back({"/tf_static", kT0, tf});
  for (int i = 0; i < 5; ++i) {
    const uint64_t t = kT0 + static_cast<uint64_t>(i) * 66666667ull;
    v.push_back({"/l", t, SomeImage(t, "left", uint8_t(i))});
    v.push_back({"/r", t, SomeImage(t, "right", uint8_t(i + 100))});
    v.push_back({"/info", t, SomeInfo(t)});
    PointCloud2 pc;
    pc.header = {t, "left"};
    pc.width = 3;
    pc.height = 1;
    pc.fields = {{"x", 0, 7, 1}, {"label", 4, 2, 1}};
    pc.point_step = 8;
    pc.row_step = 24;
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (float f : {1.5f, nan, -0.0f}) {
      uint8_t b[8] = {};
      std::memcpy(b, &f, 4);
      b[4] = 3;
      pc.data.insert(pc.data.end(), b, b + 8);
    }
    pc.is_dense = false;
    v.push_back({"/cloud", t, pc});
  }
  v.push_back({"/empty", kT0 + 999, Image{}});  // empty strings and arrays
  return v;
}

void WriteAll(const fs::path& path, const std::vector<BagMessage>& v, BagWriteOptions o) {
  auto w = BagWriter::Open(path, o);
  for (const BagMessage& m : v) w->Write(m);
  w->Close();
}

std::string Slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}
void Spit(const fs::path& p, const std::string& s) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f << s;
}

TEST(Bag, EveryTypeRoundTripsThroughCdr) {
  for (const BagMessage& m : AllTypes()) {
    const std::string bytes = EncodeCdr(m.message);
    const BagMessage back{m.topic, m.log_time_ns, DecodeCdr(RosType2(m.message), bytes)};
    EXPECT_EQ(back, m) << m.topic;
    // Every strict prefix is refused with a cause, never read past its end.
    for (size_t n = 0; n + 3 < bytes.size(); n += 1 + bytes.size() / 50)
      EXPECT_THROW(DecodeCdr(RosType2(m.message), bytes.substr(0, n)), std::runtime_error);
  }
}

TEST(Bag, EveryFormatAndCompressionReadsBackWhatWasWritten) {
  twin::testing::TempDir dir;
  const std::vector<BagMessage> v = AllTypes();
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"a.mcap", "zstd"}, {"b.mcap", "lz4"}, {"c.mcap", "none"},
      {"d.bag", "lz4"},   {"e.bag", "bz2"},  {"f.bag", "none"}};
  for (const auto& kase : cases) {
    const std::string name = kase.first, compression = kase.second;  // lambdas capture them
    BagWriteOptions o;
    o.compression = compression;
    o.chunk_bytes = 1024;  // several chunks
    WriteAll(dir.path() / name, v, o);
    for (const fs::directory_entry& e : fs::directory_iterator(dir.path()))
      EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos) << e.path();
    const BagContents c = ReadBag(dir.path() / name);
    ASSERT_EQ(c.messages.size(), v.size()) << name;
    // In log-time order; of equal times, in the order written (MCAP) or by topic (ROS 1's
    // connections).
    auto key = [&](const BagMessage& m) {
      const bool ros1 = fs::path(name).extension() == ".bag";
      return std::make_pair(m.log_time_ns, ros1 ? m.topic : std::string());
    };
    std::vector<BagMessage> want = v;
    std::stable_sort(want.begin(), want.end(),
                     [&](const BagMessage& a, const BagMessage& b) { return key(a) < key(b); });
    std::vector<BagMessage> got = c.messages;
    std::stable_sort(got.begin(), got.end(),
                     [&](const BagMessage& a, const BagMessage& b) { return key(a) < key(b); });
    for (size_t i = 0; i < v.size(); ++i) EXPECT_EQ(got[i], want[i]) << name << " #" << i;
    EXPECT_TRUE(std::is_sorted(
        c.messages.begin(), c.messages.end(),
        [](const BagMessage& a, const BagMessage& b) { return a.log_time_ns < b.log_time_ns; }));
    EXPECT_EQ(c.topics.at("/l").count, 5u);
    EXPECT_EQ(c.topics.at("/l").type, "sensor_msgs/Image");
    EXPECT_EQ(c.topics.at("/cloud").type, "sensor_msgs/PointCloud2");
    EXPECT_EQ(c.topics.at("/tf_static").type, "tf2_msgs/TFMessage");
    // A topic filter decodes only those, and still lists every topic.
    const BagContents only = ReadBag(dir.path() / name, {"/info"});
    EXPECT_EQ(only.messages.size(), 5u);
    EXPECT_EQ(only.topics.size(), c.topics.size());
  }
}

TEST(Bag, AWriterThatIsNotClosedLeavesNothing) {
  twin::testing::TempDir dir;
  for (const char* name : {"x.mcap", "x.bag"}) {
    {
      BagWriteOptions o;
      o.compression = "none";
      auto w = BagWriter::Open(dir.path() / name, o);
      w->Write(AllTypes()[1]);
    }
    EXPECT_TRUE(fs::is_empty(dir.path())) << name;
  }
  // A killed writer's temporary goes when the next writer opens; a live one's stays.
  Spit(dir.path() / "x.mcap.tmp.2147483646.0", "partial");
  Spit(dir.path() / ("x.mcap.tmp." + std::to_string(::getppid()) + ".0"), "partial");
  BagWriter::Open(dir.path() / "x.mcap");
  EXPECT_FALSE(fs::exists(dir.path() / "x.mcap.tmp.2147483646.0"));
  EXPECT_TRUE(fs::exists(dir.path() / ("x.mcap.tmp." + std::to_string(::getppid()) + ".0")));
  fs::remove(dir.path() / ("x.mcap.tmp." + std::to_string(::getppid()) + ".0"));
  EXPECT_THROW(BagWriter::Open(dir.path() / "x.txt"), InputError);
  BagWriteOptions bad;
  bad.compression = "bz2";
  EXPECT_THROW(BagWriter::Open(dir.path() / "x.mcap", bad), InputError);
  bad.compression = "zstd";
  EXPECT_THROW(BagWriter::Open(dir.path() / "x.bag", bad), InputError);
}

TEST(Bag, MalformedFilesAreOneInputError) {
  twin::testing::TempDir dir;
  for (const char* name : {"ok.mcap", "ok.bag"}) {
    BagWriteOptions o;
    o.compression = std::string(name).find("mcap") != std::string::npos ? "zstd" : "lz4";
    WriteAll(dir.path() / name, AllTypes(), o);
    const std::string good = Slurp(dir.path() / name);
    const std::string ext = fs::path(name).extension().string();
    const fs::path bad = dir.path() / ("bad" + ext);
    // Truncated anywhere, including at zero bytes.
    for (size_t n = 0; n < good.size(); n += 1 + good.size() / 23) {
      Spit(bad, good.substr(0, n));
      EXPECT_THROW(ReadBag(bad), InputError) << name << " cut at " << n;
    }
    Spit(bad, "not a bag at all");
    EXPECT_THROW(ReadBag(bad), InputError);
    EXPECT_THROW(ReadBag(dir.path() / ("missing" + ext)), InputError);
  }
  // A flipped byte inside an MCAP chunk fails its CRC (or its decompression), named as such.
  std::string flipped = Slurp(dir.path() / "ok.mcap");
  flipped[flipped.size() / 3] ^= 0x40;
  Spit(dir.path() / "flip.mcap", flipped);
  try {
    ReadBag(dir.path() / "flip.mcap");
    FAIL() << "a flipped byte was read";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("flip.mcap"), std::string::npos) << e.what();
  }
}

// Walks an MCAP's records (op, content offset, length) outside chunks.
std::vector<std::tuple<uint8_t, size_t, uint64_t>> Records(const std::string& f) {
  std::vector<std::tuple<uint8_t, size_t, uint64_t>> out;
  for (size_t at = 8; at + 9 <= f.size() - 8;) {
    uint64_t n;
    std::memcpy(&n, f.data() + at + 1, 8);
    out.emplace_back(static_cast<uint8_t>(f[at]), at + 9, n);
    at += 9 + n;
  }
  return out;
}

TEST(Bag, AnUnknownSchemaOnAWantedTopicIsNamed) {
  twin::testing::TempDir dir;
  BagWriteOptions o;
  o.compression = "none";
  WriteAll(dir.path() / "a.mcap", AllTypes(), o);
  std::string f = Slurp(dir.path() / "a.mcap");
  // Rename the schema (same length) and drop the CRCs that would otherwise catch the edit first.
  for (size_t at = 0; (at = f.find("sensor_msgs/msg/PointCloud2", at)) != std::string::npos;)
    f[at + 26] = '3';
  for (const auto& [op, at, n] : Records(f)) {
    if (op == 0x06) std::memset(&f[at + 24], 0, 4);  // the chunk's uncompressed CRC
    if (op == 0x0F) std::memset(&f[at], 0, 4);       // DataEnd's data-section CRC
  }
  Spit(dir.path() / "b.mcap", f);
  // Not wanted: read, and listed under its own type.
  const BagContents c = ReadBag(dir.path() / "b.mcap", {"/l"});
  EXPECT_EQ(c.topics.at("/cloud").type, "sensor_msgs/PointCloud3");
  try {
    ReadBag(dir.path() / "b.mcap", {"/cloud"});
    FAIL() << "an unknown type was decoded";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'/cloud' carries sensor_msgs/msg/PointCloud3"),
              std::string::npos)
        << e.what();
  }
}

TEST(Bag, StereoPairsAreMatchedByStampOrRefusedWithTheGap) {
  twin::testing::TempDir dir;
  const std::vector<BagMessage> v = AllTypes();
  WriteAll(dir.path() / "a.mcap", v, {});
  const StereoBag s = ReadStereoBag(dir.path() / "a.mcap", "/l", "/r", 1000000);
  ASSERT_EQ(s.pairs.size(), 5u);
  EXPECT_EQ(s.pairs[2].stamp_ns, kT0 + 2 * 66666667ull);
  // rgb8 becomes OpenCV's BGR: pixel 0 of the left image of pair 1 is (1, 8, 15) in RGB.
  EXPECT_EQ(s.pairs[1].left.at<cv::Vec3b>(0, 0), cv::Vec3b(15, 8, 1));
  auto message = [&](const std::string& l, const std::string& r, uint64_t tol,
                     const fs::path& p) -> std::string {
    try {
      ReadStereoBag(p, l, r, tol);
    } catch (const InputError& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(message("/l", "/nope", 0, dir.path() / "a.mcap").find("has no topic '/nope'"),
            std::string::npos);
  EXPECT_NE(message("/l", "/info", 0, dir.path() / "a.mcap").find("not sensor_msgs/Image"),
            std::string::npos);
  // The right images 3 ms late: refused at 1 ms, naming the gap; paired at 5 ms.
  std::vector<BagMessage> late = v;
  for (BagMessage& m : late)
    if (m.topic == "/r") std::get<Image>(m.message).header.stamp_ns += 3000000;
  WriteAll(dir.path() / "late.bag", late, {.compression = "lz4"});
  EXPECT_NE(message("/l", "/r", 1000000, dir.path() / "late.bag")
                .find("has no right image within 1 ms (the nearest is 3.000 ms away)"),
            std::string::npos);
  EXPECT_EQ(ReadStereoBag(dir.path() / "late.bag", "/l", "/r", 5000000).pairs.size(), 5u);
}

TEST(Bag, TheCameraInfoCalibrationIsTheCamerasRectification) {
  // Two converged cameras, 100 mm apart, 7 degrees each.
  const cv::Mat K = (cv::Mat_<double>(3, 3) << 5000, 0, 320, 0, 5000, 240, 0, 0, 1);
  const cv::Mat D = (cv::Mat_<double>(1, 5) << 0.05, -0.1, 1e-4, 2e-4, 0);
  const double a = 14 * CV_PI / 180;
  const cv::Mat R = (cv::Mat_<double>(3, 3) << std::cos(a), 0, -std::sin(a), 0, 1, 0, std::sin(a),
                     0, std::cos(a));
  const cv::Mat T = (cv::Mat_<double>(3, 1) << -99.25, 0, 12.19);
  const pipeline::PinholeStereo s =
      pipeline::PinholeFromCameras(K, D, K, D, R, T, cv::Size(640, 480), cv::Vec3d(0, 0, 400));
  auto info = [](const cv::Mat& k, const cv::Mat& d, const cv::Mat& r, const cv::Mat& p) {
    CameraInfo c;
    c.width = 640;
    c.height = 480;
    c.distortion_model = "plumb_bob";
    c.d.assign(d.begin<double>(), d.end<double>());
    for (int i = 0; i < 9; ++i)
      c.k[i] = k.at<double>(i / 3, i % 3), c.r[i] = r.at<double>(i / 3, i % 3);
    for (int i = 0; i < 12; ++i) c.p[i] = p.at<double>(i / 4, i % 4) / (i % 4 == 3 ? 1000 : 1);
    return c;
  };
  const CameraInfo l = info(K, D, s.R1, s.P1), r = info(K, D, s.R2, s.P2);
  const pipeline::PinholeStereo back = PinholeFromCameraInfo(l, r, "test");
  constexpr double kTol = 1e-9;  // the same numbers, through a division by f
  EXPECT_LT(cv::norm(back.R, R, cv::NORM_INF), kTol);
  EXPECT_LT(cv::norm(back.T, T, cv::NORM_INF), 1e-9 * 100);
  EXPECT_LT(cv::norm(back.Q, s.Q, cv::NORM_INF), kTol);
  EXPECT_LT(cv::norm(back.P2, s.P2, cv::NORM_INF), 1e-6);
  // Not a rectified pair: the left's P with a translation.
  CameraInfo bad = l;
  bad.p[3] = 0.01;
  EXPECT_THROW(PinholeFromCameraInfo(bad, r, "test"), InputError);
  bad = l;
  bad.distortion_model = "equidistant";
  bad.d = {0.1, 0.2, 0.3, 0.4};
  EXPECT_THROW(PinholeFromCameraInfo(bad, r, "test"), InputError);
}

}  // namespace
}  // namespace twin::bag
