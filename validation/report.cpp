#include "validation/report.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "pipeline/io/images.hpp"

namespace twin::validation {
namespace {

// A "nice" tick step (1, 2 or 5 times a power of ten) giving about `target` ticks.
double TickStep(double range, int target) {
  const double raw = range / target;
  const double mag = std::pow(10, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    if (raw <= m * mag) return m * mag;
  }
  return 10 * mag;
}

}  // namespace

void WritePlot(const std::filesystem::path& path, const std::string& title,
               const std::string& x_label, const std::string& y_label,
               const std::vector<Series>& series) {
  const int w = 960, h = 640, left = 90, right = 30, top = 50, bottom = 70;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  for (const Series& s : series) {
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      x0 = std::min(x0, s.x[i]);
      x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, s.y[i]);
      y1 = std::max(y1, s.y[i]);
    }
  }
  if (!(x1 > x0)) x1 = x0 + 1;
  if (!(y1 > y0)) y1 = y0 + 1;
  const double px = 0.04 * (x1 - x0), py = 0.06 * (y1 - y0);
  x0 -= px, x1 += px, y0 -= py, y1 += py;
  auto to_px = [&](double x, double y) {
    return cv::Point(static_cast<int>(left + (x - x0) / (x1 - x0) * (w - left - right)),
                     static_cast<int>(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom)));
  };
  const cv::Scalar black(0, 0, 0), grey(220, 220, 220);
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  for (int axis = 0; axis < 2; ++axis) {
    const double lo = axis == 0 ? x0 : y0, hi = axis == 0 ? x1 : y1;
    const double step = TickStep(hi - lo, 8);
    for (double t = std::ceil(lo / step) * step; t <= hi; t += step) {
      const cv::Point a = axis == 0 ? to_px(t, y0) : to_px(x0, t);
      const cv::Point b = axis == 0 ? to_px(t, y1) : to_px(x1, t);
      cv::line(img, a, b, grey, 1);
      const std::string label = fmt::format("{:g}", std::abs(t) < step * 1e-6 ? 0.0 : t);
      if (axis == 0) {
        cv::putText(img, label, a + cv::Point(-12, 22), font, 0.5, black, 1, cv::LINE_AA);
      } else {
        cv::putText(img, label, a + cv::Point(-46, 5), font, 0.45, black, 1, cv::LINE_AA);
      }
    }
  }
  cv::rectangle(img, to_px(x0, y1), to_px(x1, y0), black, 1);
  for (const Series& s : series) {
    std::vector<cv::Point> pts;
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) pts.push_back(to_px(s.x[i], s.y[i]));
    }
    if (s.line) {
      cv::polylines(img, pts, false, s.color, 2, cv::LINE_AA);
    } else {
      for (const cv::Point& p : pts) cv::circle(img, p, 2, s.color, cv::FILLED, cv::LINE_AA);
    }
  }
  cv::putText(img, title, {left, 32}, font, 0.7, black, 2, cv::LINE_AA);
  cv::putText(img, x_label, {w / 2 - 60, h - 20}, font, 0.6, black, 1, cv::LINE_AA);
  cv::Mat ylab(40, 400, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::putText(ylab, y_label, {5, 28}, font, 0.6, black, 1, cv::LINE_AA);
  cv::rotate(ylab, ylab, cv::ROTATE_90_COUNTERCLOCKWISE);
  ylab.copyTo(img(cv::Rect(2, std::max(0, h / 2 - 200), ylab.cols, ylab.rows)));
  int ly = top + 20;
  for (const Series& s : series) {
    if (s.label.empty()) continue;  // drawn, not listed
    const cv::Point p(left + 20, ly);
    if (s.line) {
      cv::line(img, p - cv::Point(0, 5), p + cv::Point(25, -5), s.color, 2, cv::LINE_AA);
    } else {
      cv::circle(img, p + cv::Point(12, -5), 4, s.color, cv::FILLED, cv::LINE_AA);
    }
    cv::putText(img, s.label, p + cv::Point(35, 0), font, 0.5, black, 1, cv::LINE_AA);
    ly += 22;
  }
  io::WritePng(path, img);
}

void WriteCsv(const std::filesystem::path& path, const std::vector<std::string>& header,
              const std::vector<std::vector<std::string>>& rows) {
  std::string out;
  auto add = [&](const std::vector<std::string>& cells) {
    for (size_t i = 0; i < cells.size(); ++i) out += (i ? "," : "") + cells[i];
    out += "\n";
  };
  add(header);
  for (const auto& r : rows) add(r);
  io::WriteFileAtomic(path, out);
}

}  // namespace twin::validation
