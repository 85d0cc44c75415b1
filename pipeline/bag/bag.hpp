// Bags: ROS 2's MCAP (CDR messages, ros2msg schemas, compressed chunks and an index, as
// `ros2 bag record -s mcap` writes) and ROS 1's .bag (through Debian's librosbag). The format is
// chosen by the file's extension, .mcap or .bag. The MCAP reader and writer are written here
// against the published specification (mcap.dev/spec): Debian has no MCAP library.
#pragma once

#include <filesystem>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "pipeline/bag/messages.hpp"

namespace twin::bag {

enum class BagFormat { kMcap, kRos1 };

// From the extension; InputError naming the file for any other.
BagFormat FormatOf(const std::filesystem::path& path);

struct BagWriteOptions {
  // MCAP: "zstd", "lz4" or "none"; ROS 1: "lz4", "bz2" or "none". Empty: the format's default
  // (zstd for MCAP, lz4 for ROS 1).
  std::string compression;
  uint64_t chunk_bytes = 8u << 20;  // uncompressed bytes a chunk holds (MCAP and ROS 1)
  int zstd_level = 1;
  void Check() const;  // InputError naming the option
};

// Writes messages in the order given into a temporary beside `path`, renamed to `path` by
// Close(): an interrupted export leaves no partial bag under the final name. Destroying a writer
// that was not closed removes the temporary.
class BagWriter {
 public:
  static std::unique_ptr<BagWriter> Open(const std::filesystem::path& path,
                                         const BagWriteOptions& options = {});
  virtual ~BagWriter() = default;
  virtual void Write(const BagMessage& m) = 0;
  virtual void Close() = 0;
};

struct TopicInfo {
  std::string type;  // ROS 1 form: "sensor_msgs/Image"
  uint64_t count = 0;
};

struct BagContents {
  std::map<std::string, TopicInfo> topics;  // every topic of the bag
  std::vector<BagMessage> messages;         // those of the topics asked for, in log-time order
};

// Reads a bag, decoding the messages of `topics` (all when empty). A malformed file (bad magic,
// a truncated or inconsistent record, a failed CRC, an unknown compression, a message that does
// not decode) is an InputError naming the file and what is wrong; so is a message of a wanted
// topic whose type the bench does not know. The ROS 1 reader (librosbag) runs in a child process:
// a corrupt bag that crashes the library costs one error line.
BagContents ReadBag(const std::filesystem::path& path, const std::set<std::string>& topics = {});

}  // namespace twin::bag
