// Checkerboard targets of both calibrations. Board frame: corner (i, j) at (i s, j s, 0) mm.
#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace twin::pipeline {

struct BoardSpec {
  cv::Size inner_corners;  // columns x rows of inner corners
  double square_mm = 0;
};

// A principal point whose standard deviation from calibrateCamera exceeds this (px) is not
// determined by the views (long focal lengths, small fields) and is fixed at the image centre.
inline constexpr double kPrincipalPointStdPx = 3.0;

// Parses "COLSxROWS" (inner corners); throws InputError on anything else.
BoardSpec ParseBoard(const std::string& cols_x_rows, double square_mm);

// The inner corners in the board frame (mm), row by row, as DetectCorners orders them.
std::vector<cv::Point3f> BoardPoints(const BoardSpec& board);

// findChessboardCorners and cornerSubPix on an 8-bit image of any size; false if not found.
bool DetectCorners(const cv::Mat& image, cv::Size inner_corners, std::vector<cv::Point2f>* corners);

}  // namespace twin::pipeline
