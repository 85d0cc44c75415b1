// `bench bag`: a sequence's bags against its folder, frame by frame from memory.
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <iterator>
#include <nlohmann/json.hpp>
#include <tuple>
#include <vector>

#include "fmt/format.h"
#include "pipeline/bag/cdr.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"
#include "sim/frame_io.hpp"
#include "sim/renderer.hpp"
#include "validation/bag/frame_bag.hpp"
#include "validation/bench/bench.hpp"
#include "validation/hash.hpp"
#include "validation/report/stats.hpp"

namespace twin::validation {

namespace fs = std::filesystem;
using report::Median;
using report::Seconds;

namespace {

// A message as its topic, time and CDR bytes' size and FNV-1a: equal digests, equal messages.
using MessageDigest = std::tuple<uint64_t, std::string, size_t, uint64_t>;
MessageDigest Digest(const bag::BagMessage& m) {
  const std::string cdr = bag::EncodeCdr(m.message);
  return {m.log_time_ns, m.topic, cdr.size(), Fnv1a(cdr)};
}

// Messages read back that differ from those written (missing, extra or changed), in (time,
// topic) order: ROS 1 orders messages of one time by connection.
size_t Differences(std::vector<MessageDigest> written, const bag::BagContents& read) {
  std::vector<MessageDigest> got;
  for (const bag::BagMessage& m : read.messages) got.push_back(Digest(m));
  std::sort(written.begin(), written.end());
  std::sort(got.begin(), got.end());
  std::vector<MessageDigest> only;
  std::set_symmetric_difference(written.begin(), written.end(), got.begin(), got.end(),
                                std::back_inserter(only));
  return only.size();
}

uint64_t FolderBytes(const fs::path& dir) {
  uint64_t n = 0;
  for (const fs::directory_entry& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) n += e.file_size();
  return n;
}
}  // namespace

void RunBenchBag(const sim::Scene& scene, const BagBenchOptions& o, const Log& log) {
  if (o.json.empty()) throw InputError("--json is required");
  const int frames = o.frames > 0 ? o.frames : scene.frames;
  auto renderer = sim::MakeRenderer(scene);
  const fs::path work =
      fs::temp_directory_path() / fmt::format("mscs-twin-bench-bag.{}", ::getpid());
  fs::remove_all(work);
  fs::create_directories(work);
  struct Cleanup {
    fs::path p;
    ~Cleanup() {
      std::error_code ec;
      fs::remove_all(p, ec);
    }
  } cleanup{work};
  const double frame_bytes = sim::RenderFrameBytes(scene.rig);
  io::CheckFreeDisk(work, frames * frame_bytes * 1.2 + 4 * frame_bytes, "bench bag",
                    io::HumanBytes(frame_bytes) + " a frame, folder and bags");
  const double fps = scene.fps.value_or(kDefaultFps);
  auto mcap = bag::BagWriter::Open(work / "seq.mcap");  // each format's default compression
  auto ros1 = bag::BagWriter::Open(work / "seq.bag");
  std::vector<double> png, to_mcap, to_ros1;
  std::vector<MessageDigest> written;
  uint64_t folder = 0;
  sim::Frame frame;
  for (int i = 0; i < frames; ++i) {
    renderer->Render(i, &frame);
    // The PNGs a render writes (left, right, their labels), as it writes them.
    const fs::path pngs = work / "pngs";
    fs::create_directories(pngs);
    png.push_back(Seconds([&] {
      io::WritePng(pngs / "left.png", frame.left().rgb);
      io::WritePng(pngs / "right.png", frame.right().rgb);
      io::WritePng(pngs / "labels_left.png", frame.left().labels);
      io::WritePng(pngs / "labels_right.png", frame.right().labels);
    }));
    fs::remove_all(pngs);
    // The whole folder, for its size.
    const fs::path dir = work / "frame";
    fs::create_directories(dir);
    sim::WriteFrame(dir, scene, renderer->rig(), frame);
    folder += FolderBytes(dir);
    fs::remove_all(dir);
    // Everything `render --bag` does for a frame, for each format: its data, messages, encoding,
    // compression. The messages are kept for the read-back check.
    std::vector<bag::BagMessage> messages;
    for (const auto& ws : {std::pair{mcap.get(), &to_mcap}, {ros1.get(), &to_ros1}}) {
      bag::BagWriter* writer = ws.first;  // not a structured binding: clang < 16 cannot capture one
      ws.second->push_back(Seconds([&] {
        messages =
            FrameMessages(FrameDataOf(scene, renderer->rig(), frame), FrameStampNs(i, fps), i == 0);
        for (const bag::BagMessage& m : messages) writer->Write(m);
      }));
    }
    for (const bag::BagMessage& m : messages) written.push_back(Digest(m));
    if ((i + 1) % 15 == 0 || i + 1 == frames)
      log(fmt::format("bench bag: frame {}/{}", i + 1, frames));
  }
  to_mcap.back() += Seconds([&] { mcap->Close(); });
  to_ros1.back() += Seconds([&] { ros1->Close(); });
  auto sum = [](const std::vector<double>& v) {
    double s = 0;
    for (double x : v) s += x;
    return s;
  };
  const double png_s = sum(png), mcap_s = sum(to_mcap), ros1_s = sum(to_ros1);
  const uint64_t mcap_bytes = fs::file_size(work / "seq.mcap"),
                 ros1_bytes = fs::file_size(work / "seq.bag");
  // Every message read back (each bag whole, by the readers `reconstruct --bag` uses).
  size_t mcap_diff = 0, ros1_diff = 0;
  const double mcap_read_s =
      Seconds([&] { mcap_diff = Differences(written, bag::ReadBag(work / "seq.mcap")); });
  const double ros1_read_s =
      Seconds([&] { ros1_diff = Differences(written, bag::ReadBag(work / "seq.bag")); });
  const sim::Intrinsics& in = renderer->rig().intrinsics(sim::Side::kLeft);
  nlohmann::json j;
  j["bag"] = {{"frames", frames},
              {"width", in.width_px},
              {"height", in.height_px},
              {"scene", scene.source},
              {"png_s", png_s},
              {"png_median_ms", Median(png) * 1e3},
              {"mcap_s", mcap_s},
              {"mcap_median_ms", Median(to_mcap) * 1e3},
              {"mcap_time_ratio_to_png", mcap_s / png_s},
              {"ros1_s", ros1_s},
              {"ros1_median_ms", Median(to_ros1) * 1e3},
              {"ros1_time_ratio_to_png", ros1_s / png_s},
              {"folder_bytes", folder},
              {"mcap_bytes", mcap_bytes},
              {"mcap_size_ratio_to_folder", static_cast<double>(mcap_bytes) / folder},
              {"ros1_bytes", ros1_bytes},
              {"ros1_size_ratio_to_folder", static_cast<double>(ros1_bytes) / folder},
              {"messages", written.size()},
              {"mcap_read_s", mcap_read_s},
              {"mcap_roundtrip_differences", mcap_diff},
              {"ros1_read_s", ros1_read_s},
              {"ros1_roundtrip_differences", ros1_diff}};
  io::WriteJsonAtomic(o.json, j);
  log(fmt::format(
      "bag: {} frames of {}x{}: PNGs {:.2f} s ({:.1f} ms a frame); MCAP (zstd) "
      "{:.2f} s, {:.2f}x the PNGs, {} = {:.2f}x the folder's {}; ROS 1 (lz4) {:.2f} s, "
      "{:.2f}x, {} = {:.2f}x",
      frames, in.width_px, in.height_px, png_s, Median(png) * 1e3, mcap_s, mcap_s / png_s,
      io::HumanBytes(static_cast<double>(mcap_bytes)), static_cast<double>(mcap_bytes) / folder,
      io::HumanBytes(static_cast<double>(folder)), ros1_s, ros1_s / png_s,
      io::HumanBytes(static_cast<double>(ros1_bytes)), static_cast<double>(ros1_bytes) / folder));
  log(
      fmt::format("bag: read back {} messages: MCAP {} differences ({:.1f} s), ROS 1 {} "
                  "differences ({:.1f} s)",
                  written.size(), mcap_diff, mcap_read_s, ros1_diff, ros1_read_s));
  if (mcap_diff != 0 || ros1_diff != 0)
    throw std::runtime_error("bench bag: a bag does not read back what was written");
}

}  // namespace twin::validation
