// Checkerboard targets shared by both calibrations.
#include "pipeline/calibration/board.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::pipeline {

std::vector<cv::Point3f> BoardPoints(const BoardSpec& b) {
  std::vector<cv::Point3f> pts;
  for (int j = 0; j < b.inner_corners.height; ++j) {
    for (int i = 0; i < b.inner_corners.width; ++i) {
      pts.emplace_back(static_cast<float>(i * b.square_mm), static_cast<float>(j * b.square_mm),
                       0.0f);
    }
  }
  return pts;
}

BoardSpec ParseBoard(const std::string& text, double square_mm) {
  static const std::regex re(R"((\d+)[xX](\d+))");
  std::smatch m;
  if (!std::regex_match(text, m, re)) {
    throw InputError(
        fmt::format("--board '{}': expected COLSxROWS of inner corners, e.g. 9x6", text));
  }
  BoardSpec b{{std::stoi(m[1]), std::stoi(m[2])}, square_mm};
  if (b.inner_corners.width < 2 || b.inner_corners.height < 2) {
    throw InputError(fmt::format("--board '{}': needs at least 2x2 inner corners", text));
  }
  if (!(square_mm > 0)) throw InputError(fmt::format("--square-mm must be > 0, got {}", square_mm));
  return b;
}

bool DetectCorners(const cv::Mat& image, cv::Size inner, std::vector<cv::Point2f>* corners) {
  const cv::Mat gray = ToGray8(image, "checkerboard image");
  if (!cv::findChessboardCorners(gray, inner, *corners,
                                 cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE)) {
    return false;
  }
  // Window: a third of the smallest corner spacing, at least 3 px, so it stays inside a square.
  double spacing = 1e9;
  for (int j = 0; j < inner.height; ++j) {
    for (int i = 0; i + 1 < inner.width; ++i) {
      const cv::Point2f d = (*corners)[j * inner.width + i + 1] - (*corners)[j * inner.width + i];
      spacing = std::min(spacing, static_cast<double>(std::hypot(d.x, d.y)));
    }
  }
  const int win = std::clamp(static_cast<int>(spacing / 3), 3, 15);
  cv::cornerSubPix(gray, *corners, cv::Size(win, win), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 1e-4));
  return true;
}
}  // namespace twin::pipeline
