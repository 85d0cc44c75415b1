#include "pipeline/bag/bag.hpp"

#include <fmt/format.h>

#include "pipeline/bag/bag_internal.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::bag {

namespace fs = std::filesystem;

BagFormat FormatOf(const fs::path& path) {
  const std::string ext = path.extension().string();
  if (ext == ".mcap") return BagFormat::kMcap;
  if (ext == ".bag") return BagFormat::kRos1;
  throw InputError(
      fmt::format("bag '{}': the name must end in .mcap (ROS 2) or .bag (ROS 1)", path.string()));
}

void BagWriteOptions::Check() const {
  if (!compression.empty() && compression != "zstd" && compression != "lz4" &&
      compression != "bz2" && compression != "none")
    throw InputError(fmt::format("--compression: '{}' is not zstd, lz4, bz2 or none", compression));
  if (chunk_bytes < 1024 || chunk_bytes > (1ull << 30))
    throw InputError(fmt::format("chunk size {} is outside [1 KiB, 1 GiB]", chunk_bytes));
  if (zstd_level < 1 || zstd_level > 19)
    throw InputError(fmt::format("zstd level {} is outside [1, 19]", zstd_level));
}

void CommitBag(const fs::path& tmp, const fs::path& path) {
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw InputError(fmt::format("cannot write '{}'", path.string()));
  }
}

std::unique_ptr<BagWriter> BagWriter::Open(const fs::path& path, const BagWriteOptions& given) {
  given.Check();
  const BagFormat format = FormatOf(path);
  BagWriteOptions o = given;
  if (o.compression.empty()) o.compression = format == BagFormat::kMcap ? "zstd" : "lz4";
  // A killed writer's temporary beside it goes (the names io::TempName gives).
  io::RemoveStaleTemporaries(path.parent_path().empty() ? fs::path(".") : path.parent_path());
  if (format == BagFormat::kMcap && o.compression == "bz2")
    throw InputError("--compression bz2: MCAP chunks are zstd, lz4 or none");
  if (format == BagFormat::kRos1 && o.compression == "zstd")
    throw InputError("--compression zstd: ROS 1 bags are lz4, bz2 or none");
  return format == BagFormat::kMcap ? OpenMcap(path, o) : OpenRos1(path, o);
}

BagContents ReadBag(const fs::path& path, const std::set<std::string>& topics) {
  return FormatOf(path) == BagFormat::kMcap ? ReadMcap(path, topics) : ReadRos1(path, topics);
}

}  // namespace twin::bag
