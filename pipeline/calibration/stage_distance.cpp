// The plate's distance from the homologies between its images at known stage heights.
#include "pipeline/calibration/stage_distance.hpp"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/stereo/disparity.hpp"

namespace twin::pipeline {
namespace {

// The homology's two eigenvalues: `ratio` of the repeated one (points on its axis) over the
// distinct one (its vertex), and the vertex.
void Homology(const Eigen::Matrix3d& h, double* ratio, Eigen::Vector3d* vertex) {
  const Eigen::EigenSolver<Eigen::Matrix3d> es(h);
  const Eigen::Vector3d ev = es.eigenvalues().real();
  int distinct = 0;
  double best = -1;
  for (int a = 0; a < 3; ++a) {
    double nearest = std::numeric_limits<double>::infinity();
    for (int b = 0; b < 3; ++b)
      if (a != b) nearest = std::min(nearest, std::abs(ev[a] - ev[b]));
    if (nearest > best) best = nearest, distinct = a;
  }
  *ratio = (ev.sum() - ev[distinct]) / 2 / ev[distinct];
  *vertex = es.eigenvectors().col(distinct).real();
}

}  // namespace

StageDistance MeasureStageDistance(const std::vector<cv::Mat>& images,
                                   const std::vector<double>& heights_mm,
                                   const StageDistanceOptions& options, const std::string& what) {
  const size_t n = images.size();
  if (n != heights_mm.size()) {
    throw InputError(
        fmt::format("{}: {} images but {} heights", what, images.size(), heights_mm.size()));
  }
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), size_t{0});
  std::sort(order.begin(), order.end(),
            [&](size_t a, size_t b) { return heights_mm[a] < heights_mm[b]; });
  if (n < 3 || heights_mm[order.front()] == heights_mm[order.back()]) {
    throw InputError(fmt::format("{}: need images at three or more heights", what));
  }
  for (size_t i = 0; i < n; ++i) {
    if (images[i].empty() || images[i].size() != images[0].size()) {
      throw InputError(fmt::format("{}: image {} is empty or of another size", what, i));
    }
    if (!std::isfinite(heights_mm[i]))
      throw InputError(fmt::format("{}: height {} is not finite", what, i));
  }
  const cv::Size size = images[0].size();
  const int b = options.border_px;
  if (size.width <= 2 * b + 16 || size.height <= 2 * b + 16)
    throw InputError(
        fmt::format("{}: images of {}x{} px are too small", what, size.width, size.height));
  std::vector<cv::Mat> grey(n);
  for (size_t i = 0; i < n; ++i)
    ToGray8(images[i], fmt::format("{}: image {}", what, i)).convertTo(grey[i], CV_32F, 1.0 / 255);
  cv::Mat mask = cv::Mat::zeros(size, CV_8U);
  mask(cv::Rect(b, b, size.width - 2 * b, size.height - 2 * b)) = 255;

  // ECC from the reference outwards: each image starts from its neighbour's homography (the
  // first ones from phase correlation), so long travels register step by step.
  const size_t mid = n / 2, ref = order[mid];
  StageDistance out;
  out.reference = ref;
  std::vector<cv::Mat> h(n);  // CV_32F, reference pixel -> image i pixel
  auto register_one = [&](size_t i, const cv::Mat& start) {
    cv::Mat w = start.clone();
    double cc = 0;
    try {
      cc = cv::findTransformECC(grey[ref], grey[i], w, cv::MOTION_HOMOGRAPHY,
                                cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                                 options.max_iterations, 1e-9),
                                mask, 1);
    } catch (const cv::Exception&) {
      cc = 0;
    }
    if (!(cc >= options.min_correlation)) {
      throw InputError(fmt::format(
          "{}: image {} (height {} mm) does not register to image {} (height {} mm): correlation "
          "{:.3f}, need {}",
          what, i, heights_mm[i], ref, heights_mm[ref], cc, options.min_correlation));
    }
    out.min_correlation = std::min(out.min_correlation, cc);
    h[i] = w;
  };
  for (int dir : {-1, 1}) {
    cv::Mat start, previous = cv::Mat::eye(3, 3, CV_32F);
    for (int k = static_cast<int>(mid) + dir; k >= 0 && k < static_cast<int>(n); k += dir) {
      const size_t i = order[k];
      if (start.empty()) {
        const cv::Point2d shift = cv::phaseCorrelate(grey[ref], grey[i]);
        start = (cv::Mat_<float>(3, 3) << 1, 0, shift.x, 0, 1, shift.y, 0, 0, 1);
      }
      register_one(i, start);
      // The next start: the last two homographies extrapolated to the next height (steps are
      // near even), which leaves ECC a fraction of a pixel to go.
      const size_t next = k + dir >= 0 && k + dir < static_cast<int>(n) ? order[k + dir] : i;
      const double last =
          heights_mm[i] -
          (k - dir == static_cast<int>(mid) ? heights_mm[ref] : heights_mm[order[k - dir]]);
      const double step = heights_mm[next] - heights_mm[i];
      start = last != 0 ? h[i] + (h[i] - previous) * (step / last) : h[i].clone();
      previous = h[i];
    }
  }

  // Normalized coordinates (centre 0, half-width 1) keep the fit well conditioned.
  const double cx = (size.width - 1) / 2.0, cy = (size.height - 1) / 2.0,
               sc = std::max(size.width, size.height) / 2.0;
  Eigen::Matrix3d nrm;
  nrm << 1 / sc, 0, -cx / sc, 0, 1 / sc, -cy / sc, 0, 0, 1;
  std::vector<Eigen::Matrix3d> hn(n);
  for (size_t i = 0; i < n; ++i) {
    if (i == ref) continue;
    Eigen::Matrix3f hf;
    cv::cv2eigen(h[i], hf);
    hn[i] = nrm * hf.cast<double>() * nrm.inverse();
  }
  // Start: the distance from each homology's ratio alone (D - h_ref = k (D - h_i)), the vertex
  // from the image farthest from the reference.
  const double href = heights_mm[ref];
  double num = 0, den = 0;
  Eigen::Vector3d vertex(0, 0, 1);
  double farthest = -1;
  for (size_t i = 0; i < n; ++i) {
    if (i == ref) continue;
    double k;
    Eigen::Vector3d v;
    Homology(hn[i], &k, &v);
    num += (k - 1) * (k * heights_mm[i] - href);
    den += (k - 1) * (k - 1);
    if (std::abs(heights_mm[i] - href) > farthest) {
      farthest = std::abs(heights_mm[i] - href);
      vertex = v;
    }
  }
  Eigen::Matrix<double, 5, 1> q;
  q << num / den, vertex.x() / vertex.z(), vertex.y() / vertex.z(), 0, 0;
  if (!q.allFinite()) throw InputError(fmt::format("{}: the images show no change of scale", what));

  // One homology per image, H_i = I + (mu_i - 1) v l^T / (l^T v), with a common vertex v and
  // axis l and mu_i = (D - h_i) / (D - h_ref): 5 unknowns, fitted to where each registered
  // homography takes a grid of points (Gauss-Newton, numeric Jacobian).
  std::vector<Eigen::Vector3d> grid;
  const double gx0 = (b - cx) / sc, gx1 = (size.width - 1 - b - cx) / sc;
  const double gy0 = (b - cy) / sc, gy1 = (size.height - 1 - b - cy) / sc;
  for (int gy = 0; gy < 5; ++gy)
    for (int gx = 0; gx < 9; ++gx)
      grid.emplace_back(gx0 + (gx1 - gx0) * gx / 8, gy0 + (gy1 - gy0) * gy / 4, 1);
  auto residual = [&](const Eigen::Matrix<double, 5, 1>& p) {
    Eigen::VectorXd r(static_cast<Eigen::Index>(2 * grid.size() * (n - 1)));
    const Eigen::Vector3d v(p[1], p[2], 1), l(p[3], p[4], 1);
    Eigen::Index at = 0;
    for (size_t i = 0; i < n; ++i) {
      if (i == ref) continue;
      const double mu = (p[0] - heights_mm[i]) / (p[0] - href);
      const Eigen::Matrix3d hm =
          Eigen::Matrix3d::Identity() + (mu - 1) * v * l.transpose() / l.dot(v);
      for (const Eigen::Vector3d& g : grid) {
        const Eigen::Vector3d a = hm * g, e = hn[i] * g;
        r[at++] = sc * (a.x() / a.z() - e.x() / e.z());
        r[at++] = sc * (a.y() / a.z() - e.y() / e.z());
      }
    }
    return r;
  };
  double rms = std::numeric_limits<double>::infinity();
  for (int it = 0; it < 50; ++it) {
    const Eigen::VectorXd r0 = residual(q);
    Eigen::MatrixXd jac(r0.size(), 5);
    for (int c = 0; c < 5; ++c) {
      Eigen::Matrix<double, 5, 1> qq = q;
      const double step = c == 0 ? 1e-6 * std::max(1.0, std::abs(q[0])) : 1e-7;
      qq[c] += step;
      jac.col(c) = (residual(qq) - r0) / step;
    }
    const Eigen::Matrix<double, 5, 1> dq = jac.colPivHouseholderQr().solve(-r0);
    if (!dq.allFinite()) break;
    q += dq;
    rms = std::sqrt(residual(q).squaredNorm() / static_cast<double>(r0.size()));
    if (dq.norm() < 1e-12 * std::max(1.0, std::abs(q[0]))) break;
  }
  const double max_h = heights_mm[order.back()];
  if (!q.allFinite() || !(q[0] > max_h) || !(rms <= options.max_rms_px)) {
    throw InputError(fmt::format(
        "{}: the images do not fit one plate moved along a line (homology fit RMS {:.4f} px, "
        "limit {}; distance {:.3f} mm)",
        what, rms, options.max_rms_px, q[0]));
  }
  out.distance_mm = q[0];
  out.vertex_px = {q[1] * sc + cx, q[2] * sc + cy};
  out.line = nrm.transpose() * Eigen::Vector3d(q[3], q[4], 1);
  out.rms_px = rms;
  return out;
}

}  // namespace twin::pipeline
