#include "pipeline/io/ply.hpp"

#include <bit>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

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

namespace {

// A header line for a message: at most 60 characters, bytes that are not printable as '?'.
std::string Shown(const std::string& line) {
  std::string s = line.substr(0, 60);
  for (char& c : s)
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7e) c = '?';
  return line.size() > 60 ? s + "..." : s;
}

}  // namespace

std::string PlyProblem(const std::filesystem::path& path) {
  static const std::map<std::string, int> kSize = {
      {"char", 1},  {"uchar", 1},   {"int8", 1},   {"uint8", 1},  {"short", 2}, {"ushort", 2},
      {"int16", 2}, {"uint16", 2},  {"int", 4},    {"uint", 4},   {"int32", 4}, {"uint32", 4},
      {"float", 4}, {"float32", 4}, {"double", 8}, {"float64", 8}};
  std::ifstream file(path, std::ios::binary);
  std::string head(65536, '\0');
  file.read(head.data(), static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<size_t>(file.gcount()));
  std::istringstream in(head);
  std::string line, format;
  // Per element: rows, and bytes a row (fixed part; a list adds its count's bytes, the least).
  uint64_t rows = 0, bytes = 0, vertices = 0, count = 0, row = 0;
  bool in_element = false, ended = false;
  size_t header_end = 0;
  auto close_element = [&] {
    bytes += count * row;
    rows += count;
  };
  for (int number = 1; !ended && std::getline(in, line); ++number) {
    if (in.eof()) break;  // a last line without its newline: the header was cut
    header_end += line.size() + 1;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream w(line);
    std::vector<std::string> t;
    for (std::string word; w >> word;) t.push_back(word);
    if (number == 1) {
      if (t.size() != 1 || t[0] != "ply") return "not a PLY file (no 'ply' line first)";
      continue;
    }
    const std::string key = t.empty() ? "" : t[0];
    if (key == "comment" || key == "obj_info") continue;
    if (key == "format" && t.size() == 3 && format.empty() &&
        (t[1] == "ascii" || t[1] == "binary_little_endian" || t[1] == "binary_big_endian")) {
      format = t[1];
    } else if (key == "element" && t.size() == 3) {
      if (in_element) close_element();
      char* end = nullptr;
      const unsigned long long n = std::strtoull(t[2].c_str(), &end, 10);
      // A count beyond 2^40 rows is no real file (and would overflow the sizes below).
      if (*end != '\0' || t[2][0] == '-' || n > (1ull << 40))
        return fmt::format("bad PLY element count in header line {}: '{}'", number, Shown(line));
      count = n;
      row = 0;
      in_element = true;
      if (t[1] == "vertex") vertices = n;
    } else if (key == "property" && in_element && t.size() == 3 && kSize.count(t[1])) {
      row += static_cast<uint64_t>(kSize.at(t[1]));
    } else if (key == "property" && in_element && t.size() == 5 && t[1] == "list" &&
               kSize.count(t[2]) && kSize.count(t[3]) && t[2].find("float") == std::string::npos &&
               t[2] != "double") {
      row += static_cast<uint64_t>(kSize.at(t[2]));  // the count; the items are 0 or more
    } else if (key == "end_header" && t.size() == 1) {
      if (in_element) close_element();
      ended = true;
    } else {
      return fmt::format("PLY header line {} is not a PLY header line: '{}'", number, Shown(line));
    }
  }
  if (!ended) return "no end_header line in the first 64 KiB";
  if (format.empty()) return "the PLY header has no format line";
  std::error_code ec;
  const uintmax_t size = std::filesystem::file_size(path, ec);
  if (ec) return fmt::format("cannot read the PLY's size: {}", ec.message());
  if (format == "ascii") {
    std::ifstream f(path, std::ios::binary);
    f.seekg(static_cast<std::streamoff>(header_end));
    uint64_t lines = 0;
    for (std::string l; lines < rows && std::getline(f, l);)
      if (l.find_first_not_of(" \t\r") != std::string::npos) ++lines;
    if (lines < rows)
      return fmt::format(
          "truncated PLY: the header declares {} rows ({} vertices), the file has {}", rows,
          vertices, lines);
    return "";
  }
  if (size < header_end + bytes)
    return fmt::format(
        "truncated PLY: the header declares {} vertices ({} bytes of data), the file has {} after "
        "the header",
        vertices, bytes, size > header_end ? size - header_end : 0);
  return "";
}

}  // namespace twin::io
