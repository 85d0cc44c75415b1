#include "pipeline/bag/bag.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <cstdlib>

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
  if (compression != "zstd" && compression != "lz4" && compression != "bz2" &&
      compression != "none")
    throw InputError(fmt::format("--compression: '{}' is not zstd, lz4, bz2 or none", compression));
  if (chunk_bytes < 1024 || chunk_bytes > (1ull << 30))
    throw InputError(fmt::format("chunk size {} is outside [1 KiB, 1 GiB]", chunk_bytes));
  if (zstd_level < 1 || zstd_level > 19)
    throw InputError(fmt::format("zstd level {} is outside [1, 19]", zstd_level));
}

fs::path TemporaryBagName(const fs::path& path) {
  return fs::path(fmt::format("{}.tmp.{}", path.string(), static_cast<long>(::getpid())));
}

void CommitBag(const fs::path& tmp, const fs::path& path) {
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw InputError(fmt::format("cannot write '{}'", path.string()));
  }
}

namespace {

// A killed writer's temporary ("<name>.tmp.<pid>" of a process that is gone) beside `path`.
void RemoveStaleTemporaries(const fs::path& path) {
  const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
  const std::string prefix = path.filename().string() + ".tmp.";
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(prefix, 0) != 0) continue;
    char* rest = nullptr;
    const long pid = std::strtol(name.c_str() + prefix.size(), &rest, 10);
    if (rest && *rest == '\0' && pid > 0 && io::WriterIsGone(pid)) fs::remove(it->path(), ec);
  }
}

}  // namespace

std::unique_ptr<BagWriter> BagWriter::Open(const fs::path& path, const BagWriteOptions& o) {
  o.Check();
  const BagFormat format = FormatOf(path);
  RemoveStaleTemporaries(path);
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
