#include "pipeline/io/images.hpp"

#include <cstdint>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::io {
namespace {

void Encode(const std::filesystem::path& path, const std::string& ext, const cv::Mat& image,
            const std::vector<int>& params) {
  std::vector<uchar> buf;
  if (!cv::imencode(ext, image, buf, params)) {
    throw InputError(fmt::format("cannot encode '{}'", path.string()));
  }
  WriteFileAtomic(path, std::string_view(reinterpret_cast<const char*>(buf.data()), buf.size()));
}

}  // namespace

void WritePng(const std::filesystem::path& path, const cv::Mat& image) {
  if (image.depth() != CV_8U || (image.channels() != 1 && image.channels() != 3)) {
    throw InputError(
        fmt::format("'{}': PNG output needs an 8-bit 1- or 3-channel image", path.string()));
  }
  // Level 1: a good size at a fraction of the default level's time for noisy images.
  Encode(path, ".png", image, {cv::IMWRITE_PNG_COMPRESSION, 1});
}

void WriteFloatTiff(const std::filesystem::path& path, const cv::Mat& image) {
  if (image.depth() != CV_32F || (image.channels() != 1 && image.channels() != 3)) {
    throw InputError(
        fmt::format("'{}': TIFF output needs a float32 1- or 3-channel image", path.string()));
  }
  cv::Mat out = image;
  // OpenCV's TIFF encoder swaps BGR to RGB for 3 channels; pre-swap so the file keeps our order.
  if (image.channels() == 3) cv::cvtColor(image, out, cv::COLOR_RGB2BGR);
  Encode(path, ".tiff", out, {cv::IMWRITE_TIFF_COMPRESSION, 1 /*none*/});
}

namespace {

uint32_t BigEndian32(const std::string& b, size_t at) {
  return (static_cast<uint32_t>(static_cast<uint8_t>(b[at])) << 24) |
         (static_cast<uint32_t>(static_cast<uint8_t>(b[at + 1])) << 16) |
         (static_cast<uint32_t>(static_cast<uint8_t>(b[at + 2])) << 8) |
         static_cast<uint32_t>(static_cast<uint8_t>(b[at + 3]));
}

// Why the bytes are not a whole PNG or JPEG file ("" when they look whole). The decoders would
// print their own lines for these (libpng's "Read Error") before failing or returning half an
// image; this names the problem in one line first.
std::string StructureProblem(const std::string& b) {
  static const std::string kPng("\x89PNG\r\n\x1a\n", 8);
  if (b.compare(0, kPng.size(), kPng) == 0) {
    // Chunks: length, type, data, CRC; the file ends with IEND.
    for (size_t at = kPng.size(); at + 8 <= b.size();) {
      const uint64_t end = at + 12 + static_cast<uint64_t>(BigEndian32(b, at));
      if (end > b.size()) return fmt::format("truncated PNG (a chunk runs past byte {})", b.size());
      if (b.compare(at + 4, 4, "IEND") == 0) return "";
      at = end;
    }
    return "truncated PNG (no IEND chunk)";
  }
  if (b.size() >= 2 && static_cast<uint8_t>(b[0]) == 0xFF && static_cast<uint8_t>(b[1]) == 0xD8) {
    // The end-of-image marker after the last start of scan (entropy-coded data stuffs every 0xFF
    // byte, so none is a false hit); anything may follow it (padding, an appended trailer).
    const size_t sos = b.rfind("\xFF\xDA");
    if (sos == std::string::npos) return "truncated JPEG (no start of scan)";
    if (b.find("\xFF\xD9", sos + 2) == std::string::npos)
      return "truncated JPEG (no end-of-image marker)";
    return "";
  }
  return "";
}

}  // namespace

cv::Mat ReadImage(const std::filesystem::path& path, int flags) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec))
    throw InputError(fmt::format("cannot read image '{}': no such file", path.string()));
  if (std::filesystem::is_directory(path, ec))
    throw InputError(fmt::format("cannot read image '{}': it is a folder", path.string()));
  const std::string bytes = ReadFile(path);
  if (bytes.empty())
    throw InputError(fmt::format("cannot read image '{}': the file is empty", path.string()));
  if (const std::string why = StructureProblem(bytes); !why.empty())
    throw InputError(fmt::format("cannot read image '{}': {}", path.string(), why));
  cv::Mat image;
  try {
    image = cv::imdecode(
        cv::Mat(1, static_cast<int>(bytes.size()), CV_8U, const_cast<char*>(bytes.data())), flags);
  } catch (const cv::Exception& e) {
    throw InputError(fmt::format("cannot read image '{}': {}", path.string(), e.msg));
  }
  if (image.empty())
    throw InputError(fmt::format("cannot read image '{}': not a readable image", path.string()));
  return image;
}

}  // namespace twin::io
