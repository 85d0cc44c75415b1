#include "pipeline/io/ply.hpp"

#include <bit>
#include <cstring>
#include <string>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::io {

void WritePly(const std::filesystem::path& path, const ColoredCloud& cloud) {
  const size_t n = cloud.points_mm.size();
  if (cloud.rgb.size() != n || (!cloud.labels.empty() && cloud.labels.size() != n)) {
    throw InputError(fmt::format("'{}': point, colour and label counts differ", path.string()));
  }
  const bool with_labels = !cloud.labels.empty();
  std::string header = fmt::format(
      "ply\nformat binary_little_endian 1.0\ncomment units mm\nelement vertex {}\n"
      "property float x\nproperty float y\nproperty float z\n"
      "property uchar red\nproperty uchar green\nproperty uchar blue\n",
      n);
  if (with_labels) header += "property uchar label\n";
  header += "end_header\n";
  const size_t stride = 3 * sizeof(float) + 3 + (with_labels ? 1 : 0);
  std::string bytes(header.size() + n * stride, '\0');
  std::memcpy(bytes.data(), header.data(), header.size());
  char* out = bytes.data() + header.size();
  static_assert(std::endian::native == std::endian::little, "PLY writer assumes little endian");
  for (size_t i = 0; i < n; ++i) {
    std::memcpy(out, cloud.points_mm[i].data(), 3 * sizeof(float));
    out += 3 * sizeof(float);
    std::memcpy(out, cloud.rgb[i].data(), 3);
    out += 3;
    if (with_labels) *out++ = static_cast<char>(cloud.labels[i]);
  }
  WriteFileAtomic(path, bytes);
}

}  // namespace twin::io
