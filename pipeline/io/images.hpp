// Image files in the formats DESIGN.md promises: 8-bit PNG for RGB and labels, uncompressed
// float32 TIFF for depth, disparity, parallax and normals (Fiji, OpenCV, tifffile open them).
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>

namespace twin::io {

// 8-bit 1- or 3-channel (BGR in memory, RGB in the file) PNG, written atomically.
void WritePng(const std::filesystem::path& path, const cv::Mat& image);

// CV_32FC1 or CV_32FC3 TIFF without compression, written atomically. For 3 channels the
// in-memory channel order is kept in the file (channel 0 is the first sample).
void WriteFloatTiff(const std::filesystem::path& path, const cv::Mat& image);

// Reads an image (as stored by default, else cv::imread's `flags`); throws InputError naming the
// file and why in one line: missing, a folder, empty, a truncated PNG or JPEG, not decodable.
cv::Mat ReadImage(const std::filesystem::path& path, int flags = -1 /*IMREAD_UNCHANGED*/);

}  // namespace twin::io
