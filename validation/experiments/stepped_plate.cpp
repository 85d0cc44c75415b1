#include "validation/experiments/stepped_plate.hpp"

#include <cmath>
#include <opencv2/core.hpp>

#include "fmt/format.h"
#include "sim/rig.hpp"

namespace twin::validation {
namespace {

// Sample windows of the paper's figure: top-left, top-right, bottom-left, centre.
struct Position {
  const char* name;
  double fx, fy;
};
constexpr Position kPositions[kStepPositions] = {{"top_left", 0.2, 0.2},
                                                 {"top_right", 0.8, 0.2},
                                                 {"bottom_left", 0.2, 0.8},
                                                 {"centre", 0.5, 0.5}};
constexpr int kWindowPx = 31;

cv::Rect Window(cv::Size s, const Position& p) {
  return {static_cast<int>(p.fx * s.width) - kWindowPx / 2,
          static_cast<int>(p.fy * s.height) - kWindowPx / 2, kWindowPx, kWindowPx};
}

// L.M. height (towards the camera, mm) at a window: minus the compensated lm depth.
double LinearHeight(const pipeline::LinearModel& m, const cv::Mat& disparity, const cv::Rect& w) {
  const double d = pipeline::MedianDisparity(disparity, w);
  const double cx = w.x + w.width / 2.0, cy = w.y + w.height / 2.0;
  return -m.Point(cx, cy, d, true).z();
}

// P.M.: the median 3-D point (rectified left frame) at a window of the rectified pair.
cv::Vec3d PinholePoint(const pipeline::PinholeStereo& s, const cv::Mat& disparity,
                       const cv::Rect& w) {
  const double d = pipeline::MedianDisparity(disparity, w);
  const double x = w.x + w.width / 2.0, y = w.y + w.height / 2.0;
  const cv::Matx44d q(s.Q);
  const cv::Vec4d h = q * cv::Vec4d(x, y, d, 1);
  return {h[0] / h[3], h[1] / h[3], h[2] / h[3]};
}

}  // namespace

HeightFit FitHeights(const std::vector<double>& truth, const std::vector<double>& measured) {
  const pipeline::LineFit f = pipeline::FitLine(truth, measured);
  HeightFit s{f.r2, 0, 0, f.slope, f.intercept};
  for (size_t i = 0; i < truth.size(); ++i) {
    s.rmse_mm += (measured[i] - truth[i]) * (measured[i] - truth[i]);
    s.mae_mm += std::abs(measured[i] - truth[i]);
  }
  s.rmse_mm = std::sqrt(s.rmse_mm / truth.size());
  s.mae_mm /= truth.size();
  return s;
}

std::vector<std::string> StepCsvHeader() {
  return {"step", "true_height_mm", "position", "capture", "lm_height_mm", "pm_height_mm"};
}

StepRun RunSteps(const sim::Scene& base, const Calibrations& cal, const pipeline::SgbmOptions& sgbm,
                 const std::vector<double>& heights, double start_offset_mm, int captures,
                 bool with_pinhole, const Log& log) {
  const sim::StereoRig rig(base.rig);
  const double zc = rig.convergence_distance_mm();
  pipeline::RectifyMaps maps;
  if (with_pinhole) maps = pipeline::MakeRectifyMaps(cal.pinhole);
  const pipeline::RowAlignment align = pipeline::MakeRowAlignment(cal.linear);
  const size_t np = std::size(kPositions);
  // raw[step][capture][position]
  std::vector<std::vector<std::vector<double>>> lm_raw(heights.size()), pm_raw(heights.size());
  cv::Vec3d normal(0, 0, -1);
  std::vector<cv::Vec3d> pm_ref(np, cv::Vec3d(0, 0, 0));
  for (size_t s = 0; s < heights.size(); ++s) {
    const sim::Scene scene = WithObjects(
        base,
        PlateYaml(zc + start_offset_mm - heights[s], TargetScale(rig, kWideFill), PlateSize(rig)));
    auto renderer = sim::MakeRenderer(scene);
    for (int c = 0; c < captures; ++c) {
      const sim::Frame f = renderer->Render(static_cast<int>(s) * captures + c);
      const cv::Mat d = pipeline::ComputeDisparity(f.left().rgb, align.Apply(f.right().rgb), sgbm);
      std::vector<double> lm(np), pm(np);
      for (size_t k = 0; k < np; ++k)
        lm[k] = LinearHeight(cal.linear, d, Window(d.size(), kPositions[k]));
      if (with_pinhole) {
        const pipeline::PinholeDepth depth =
            pipeline::ReconstructPinhole(cal.pinhole, maps, f.left().rgb, f.right().rgb, sgbm);
        const cv::Mat& dr = depth.disparity;
        if (s == 0 && c == 0) {
          // The reference plane's normal, from the whole first capture.
          std::vector<cv::Point3f> pts;
          for (int y = 0; y < depth.xyz.rows; y += 4) {
            for (int x = 0; x < depth.xyz.cols; x += 4) {
              const cv::Vec3f p = depth.xyz.at<cv::Vec3f>(y, x);
              if (std::isfinite(p[2])) pts.emplace_back(p);
            }
          }
          cv::PCA pca(cv::Mat(pts).reshape(1), cv::noArray(), cv::PCA::DATA_AS_ROW);
          cv::Mat ev;
          pca.eigenvectors.row(2).convertTo(ev, CV_64F);
          normal = cv::Vec3d(ev.at<double>(0), ev.at<double>(1), ev.at<double>(2));
          if (normal[2] > 0) normal = -normal;  // towards the camera
        }
        for (size_t k = 0; k < np; ++k) {
          const cv::Vec3d p = PinholePoint(cal.pinhole, dr, Window(dr.size(), kPositions[k]));
          pm[k] = normal.dot(p);
        }
      }
      lm_raw[s].push_back(lm);
      pm_raw[s].push_back(pm);
    }
    log(fmt::format("step {}/{}: height {:.2f} mm", s + 1, heights.size(), heights[s]));
  }
  StepRun run;
  std::vector<double> lm0(np, 0), pm0(np, 0);
  for (int c = 0; c < captures; ++c) {
    for (size_t k = 0; k < np; ++k) {
      lm0[k] += lm_raw[0][c][k] / captures;
      pm0[k] += pm_raw[0][c][k] / captures;
    }
  }
  for (size_t s = 0; s < heights.size(); ++s) {
    for (int c = 0; c < captures; ++c) {
      for (size_t k = 0; k < np; ++k) {
        const double lm = lm_raw[s][c][k] - lm0[k], pm = pm_raw[s][c][k] - pm0[k];
        run.truth.push_back(heights[s] - heights[0]);
        run.lm.push_back(lm);
        run.pm.push_back(pm);
        run.rows.push_back({fmt::format("{}", s), fmt::format("{:.4f}", heights[s] - heights[0]),
                            kPositions[k].name, fmt::format("{}", c), fmt::format("{:.5f}", lm),
                            with_pinhole ? fmt::format("{:.5f}", pm) : std::string("")});
      }
    }
  }
  return run;
}

std::vector<double> Range(double lo, double step, int n) {
  std::vector<double> v;
  for (int i = 0; i < n; ++i) v.push_back(lo + step * i);
  return v;
}

}  // namespace twin::validation
