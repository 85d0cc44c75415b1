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

// The images at their heights, and what the steps of MeasureStageDistance share.
struct Stack {
  const std::vector<double>& heights_mm;
  const StageDistanceOptions& options;
  const std::string& what;
  const size_t n;
  std::vector<size_t> order{};  // the images by height
  cv::Size size{};
  size_t mid = 0, ref = 0;  // the reference: order[mid], the median height
  std::vector<cv::Mat> grey{};
  cv::Mat mask{};
  std::vector<cv::Mat> h{};  // CV_32F, reference pixel -> image i pixel
  double cx = 0, cy = 0, sc = 0;
  Eigen::Matrix3d nrm = Eigen::Matrix3d::Identity();  // pixels to normalized coordinates
  std::vector<Eigen::Matrix3d> hn{};                  // h in normalized coordinates
};

// Checks the images and heights, orders them by height, and makes the grey images and the mask
// inside the border.
void PrepareStack(const std::vector<cv::Mat>& images, Stack& s) {
  const size_t n = s.n;
  const std::vector<double>& heights_mm = s.heights_mm;
  const std::string& what = s.what;
  if (n != heights_mm.size()) {
    throw InputError(
        fmt::format("{}: {} images but {} heights", what, images.size(), heights_mm.size()));
  }
  std::vector<size_t>& order = s.order;
  order.resize(n);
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
  const cv::Size size = s.size = images[0].size();
  const int b = s.options.border_px;
  if (size.width <= 2 * b + 16 || size.height <= 2 * b + 16)
    throw InputError(
        fmt::format("{}: images of {}x{} px are too small", what, size.width, size.height));
  s.grey.resize(n);
  for (size_t i = 0; i < n; ++i)
    ToGray8(images[i], fmt::format("{}: image {}", what, i))
        .convertTo(s.grey[i], CV_32F, 1.0 / 255);
  s.mask = cv::Mat::zeros(size, CV_8U);
  s.mask(cv::Rect(b, b, size.width - 2 * b, size.height - 2 * b)) = 255;
}

// Registers image i to the reference by ECC from `start` into s.h[i]; throws InputError when the
// correlation is too low.
void RegisterToReference(Stack& s, size_t i, const cv::Mat& start, StageDistance& out) {
  const StageDistanceOptions& options = s.options;
  const size_t ref = s.ref;
  cv::Mat w = start.clone();
  double cc = 0;
  try {
    cc = cv::findTransformECC(s.grey[ref], s.grey[i], w, cv::MOTION_HOMOGRAPHY,
                              cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS,
                                               options.max_iterations, 1e-9),
                              s.mask, 1);
  } catch (const cv::Exception&) {
    cc = 0;
  }
  if (!(cc >= options.min_correlation)) {
    throw InputError(fmt::format(
        "{}: image {} (height {} mm) does not register to image {} (height {} mm): correlation "
        "{:.3f}, need {}",
        s.what, i, s.heights_mm[i], ref, s.heights_mm[ref], cc, options.min_correlation));
  }
  out.min_correlation = std::min(out.min_correlation, cc);
  s.h[i] = w;
}

// ECC from the reference outwards: each image starts from its neighbour's homography (the
// first ones from phase correlation), so long travels register step by step.
void RegisterOutwards(Stack& s, StageDistance& out) {
  const size_t n = s.n, mid = s.mid, ref = s.ref;
  const std::vector<size_t>& order = s.order;
  const std::vector<double>& heights_mm = s.heights_mm;
  std::vector<cv::Mat>& h = s.h;
  h.resize(n);
  for (int dir : {-1, 1}) {
    cv::Mat start, previous = cv::Mat::eye(3, 3, CV_32F);
    for (int k = static_cast<int>(mid) + dir; k >= 0 && k < static_cast<int>(n); k += dir) {
      const size_t i = order[k];
      if (start.empty()) {
        const cv::Point2d shift = cv::phaseCorrelate(s.grey[ref], s.grey[i]);
        start = (cv::Mat_<float>(3, 3) << 1, 0, shift.x, 0, 1, shift.y, 0, 0, 1);
      }
      RegisterToReference(s, i, start, out);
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
}

// Normalized coordinates (centre 0, half-width 1) keep the fit well conditioned.
void Normalise(Stack& s) {
  const cv::Size size = s.size;
  s.cx = (size.width - 1) / 2.0;
  s.cy = (size.height - 1) / 2.0;
  s.sc = std::max(size.width, size.height) / 2.0;
  const double cx = s.cx, cy = s.cy, sc = s.sc;
  s.nrm << 1 / sc, 0, -cx / sc, 0, 1 / sc, -cy / sc, 0, 0, 1;
  s.hn.resize(s.n);
  for (size_t i = 0; i < s.n; ++i) {
    if (i == s.ref) continue;
    Eigen::Matrix3f hf;
    cv::cv2eigen(s.h[i], hf);
    s.hn[i] = s.nrm * hf.cast<double>() * s.nrm.inverse();
  }
}

using Params = Eigen::Matrix<double, 5, 1>;  // D, the vertex (x, y) and the axis (x, y)

// Start: the distance from each homology's ratio alone (D - h_ref = k (D - h_i)), the vertex
// from the image farthest from the reference.
Params StartParams(const Stack& s) {
  const std::vector<double>& heights_mm = s.heights_mm;
  const double href = heights_mm[s.ref];
  double num = 0, den = 0;
  Eigen::Vector3d vertex(0, 0, 1);
  double farthest = -1;
  for (size_t i = 0; i < s.n; ++i) {
    if (i == s.ref) continue;
    double k;
    Eigen::Vector3d v;
    Homology(s.hn[i], &k, &v);
    num += (k - 1) * (k * heights_mm[i] - href);
    den += (k - 1) * (k - 1);
    if (std::abs(heights_mm[i] - href) > farthest) {
      farthest = std::abs(heights_mm[i] - href);
      vertex = v;
    }
  }
  Params q;
  q << num / den, vertex.x() / vertex.z(), vertex.y() / vertex.z(), 0, 0;
  if (!q.allFinite())
    throw InputError(fmt::format("{}: the images show no change of scale", s.what));
  return q;
}

// Where the model's homology of each image takes the grid, against its registered homography,
// px.
Eigen::VectorXd HomologyResidual(const Stack& s, const std::vector<Eigen::Vector3d>& grid,
                                 const Params& p) {
  const size_t n = s.n;
  const double href = s.heights_mm[s.ref];
  Eigen::VectorXd r(static_cast<Eigen::Index>(2 * grid.size() * (n - 1)));
  const Eigen::Vector3d v(p[1], p[2], 1), l(p[3], p[4], 1);
  Eigen::Index at = 0;
  for (size_t i = 0; i < n; ++i) {
    if (i == s.ref) continue;
    const double mu = (p[0] - s.heights_mm[i]) / (p[0] - href);
    const Eigen::Matrix3d hm =
        Eigen::Matrix3d::Identity() + (mu - 1) * v * l.transpose() / l.dot(v);
    for (const Eigen::Vector3d& g : grid) {
      const Eigen::Vector3d a = hm * g, e = s.hn[i] * g;
      r[at++] = s.sc * (a.x() / a.z() - e.x() / e.z());
      r[at++] = s.sc * (a.y() / a.z() - e.y() / e.z());
    }
  }
  return r;
}

// One homology per image, H_i = I + (mu_i - 1) v l^T / (l^T v), with a common vertex v and
// axis l and mu_i = (D - h_i) / (D - h_ref): 5 unknowns, fitted to where each registered
// homography takes a grid of points (Gauss-Newton, numeric Jacobian). Returns the fit's RMS, px.
double FitHomologies(const Stack& s, Params& q) {
  const int b = s.options.border_px;
  const cv::Size size = s.size;
  const double cx = s.cx, cy = s.cy, sc = s.sc;
  std::vector<Eigen::Vector3d> grid;
  const double gx0 = (b - cx) / sc, gx1 = (size.width - 1 - b - cx) / sc;
  const double gy0 = (b - cy) / sc, gy1 = (size.height - 1 - b - cy) / sc;
  for (int gy = 0; gy < 5; ++gy)
    for (int gx = 0; gx < 9; ++gx)
      grid.emplace_back(gx0 + (gx1 - gx0) * gx / 8, gy0 + (gy1 - gy0) * gy / 4, 1);
  double rms = std::numeric_limits<double>::infinity();
  for (int it = 0; it < 50; ++it) {
    const Eigen::VectorXd r0 = HomologyResidual(s, grid, q);
    Eigen::MatrixXd jac(r0.size(), 5);
    for (int c = 0; c < 5; ++c) {
      Params qq = q;
      const double step = c == 0 ? 1e-6 * std::max(1.0, std::abs(q[0])) : 1e-7;
      qq[c] += step;
      jac.col(c) = (HomologyResidual(s, grid, qq) - r0) / step;
    }
    const Params dq = jac.colPivHouseholderQr().solve(-r0);
    if (!dq.allFinite()) break;
    q += dq;
    rms = std::sqrt(HomologyResidual(s, grid, q).squaredNorm() / static_cast<double>(r0.size()));
    if (dq.norm() < 1e-12 * std::max(1.0, std::abs(q[0]))) break;
  }
  return rms;
}

}  // namespace

StageDistance MeasureStageDistance(const std::vector<cv::Mat>& images,
                                   const std::vector<double>& heights_mm,
                                   const StageDistanceOptions& options, const std::string& what) {
  Stack s{heights_mm, options, what, images.size()};
  PrepareStack(images, s);
  s.mid = s.n / 2;
  s.ref = s.order[s.mid];
  StageDistance out;
  out.reference = s.ref;
  RegisterOutwards(s, out);
  Normalise(s);
  Params q = StartParams(s);
  const double rms = FitHomologies(s, q);
  const double max_h = heights_mm[s.order.back()];
  if (!q.allFinite() || !(q[0] > max_h) || !(rms <= options.max_rms_px)) {
    throw InputError(fmt::format(
        "{}: the images do not fit one plate moved along a line (homology fit RMS {:.4f} px, "
        "limit {}; distance {:.3f} mm)",
        what, rms, options.max_rms_px, q[0]));
  }
  out.distance_mm = q[0];
  out.vertex_px = {q[1] * s.sc + s.cx, q[2] * s.sc + s.cy};
  out.line = s.nrm.transpose() * Eigen::Vector3d(q[3], q[4], 1);
  out.rms_px = rms;
  return out;
}

}  // namespace twin::pipeline
