#include "pipeline/io/images.hpp"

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

cv::Mat ReadImage(const std::filesystem::path& path) {
  if (!std::filesystem::exists(path)) {
    throw InputError(fmt::format("cannot read image '{}': no such file", path.string()));
  }
  cv::Mat image = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
  if (image.empty()) {
    throw InputError(fmt::format("cannot read image '{}': not a readable image", path.string()));
  }
  return image;
}

}  // namespace twin::io
