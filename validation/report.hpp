// Report files: line plots as PNG (drawn with OpenCV, no plotting program needed) and CSV tables.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace twin::validation {

struct Series {
  std::string label;  // empty: not in the legend
  std::vector<double> x, y;
  cv::Scalar color;   // BGR
  bool line = false;  // false: points
};

// Axes with ticks, labelled, and a legend; written atomically.
void WritePlot(const std::filesystem::path& path, const std::string& title,
               const std::string& x_label, const std::string& y_label,
               const std::vector<Series>& series);

// Rows of already-formatted cells under a header; written atomically.
void WriteCsv(const std::filesystem::path& path, const std::vector<std::string>& header,
              const std::vector<std::vector<std::string>>& rows);

}  // namespace twin::validation
