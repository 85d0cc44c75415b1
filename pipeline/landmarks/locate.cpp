#include "pipeline/landmarks/locate.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "fmt/format.h"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/labels.hpp"
#include "pipeline/segmentation/segmenter.hpp"

namespace twin::pipeline {
namespace {

constexpr uint8_t kInterfrontal = 1, kSagittal = 2, kCoronal = 3, kLambdoid = 4;
constexpr double kAdultBregmaLambdaMm = 4.2;

double Median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + m, v.end());
  return v[m];
}

// A line through `p` along the unit `u`, fitted to the midline sutures' pixels by RANSAC (pairs
// drawn from a fixed-seed generator: the same labels give the same line) and refined by least
// squares on the inliers.
struct Line {
  Eigen::Vector2d p{0, 0}, u{0, 1};
  int inliers = 0;
};

Line FitMidline(const std::vector<Eigen::Vector2d>& pts, double tol_px) {
  Line best;
  if (pts.size() < 2) return best;
  cv::RNG rng(0x5eed);
  const int n = static_cast<int>(pts.size());
  for (int it = 0; it < 300; ++it) {
    const Eigen::Vector2d& a = pts[rng.uniform(0, n)];
    const Eigen::Vector2d& b = pts[rng.uniform(0, n)];
    if ((b - a).norm() < 4 * tol_px) continue;
    const Eigen::Vector2d u = (b - a).normalized(), v(-u.y(), u.x());
    int count = 0;
    for (const Eigen::Vector2d& q : pts) count += std::abs((q - a).dot(v)) <= tol_px;
    if (count > best.inliers) best = {a, u, count};
  }
  if (best.inliers < 2) return best;
  // Least squares on the inliers: their mean and principal direction.
  const Eigen::Vector2d v0(-best.u.y(), best.u.x());
  std::vector<Eigen::Vector2d> in;
  for (const Eigen::Vector2d& q : pts) {
    if (std::abs((q - best.p).dot(v0)) <= tol_px) in.push_back(q);
  }
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const Eigen::Vector2d& q : in) mean += q / static_cast<double>(in.size());
  Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
  for (const Eigen::Vector2d& q : in) cov += (q - mean) * (q - mean).transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(cov);
  Eigen::Vector2d u = es.eigenvectors().col(1);
  if (u.dot(best.u) < 0) u = -u;
  best.p = mean;
  best.u = u;
  return best;
}

// The depth of the band next to each junction whose parietal share is measured, mm.
constexpr double kParietalBandMm = 0.5;

// Where a transverse suture (coronal or lambdoid) meets the midline: its pixels near the line,
// in the line's frame (t along, n across, px), fitted with t = a + b n + c n^2 (the sutures bend
// away from the junction) with two rounds of dropping outliers; the junction is t = a. Falls back
// to the median t when the fit is ill-posed (pixels on one side only).
bool Junction(const std::vector<Eigen::Vector2d>& tn, int min_pixels, double* t, int* support,
              double* slope, double* curvature) {
  *slope = *curvature = std::nan("");
  *support = static_cast<int>(tn.size());
  if (static_cast<int>(tn.size()) < min_pixels) return false;
  // A junction has its suture on both sides of the midline.
  const auto left =
      std::count_if(tn.begin(), tn.end(), [](const Eigen::Vector2d& q) { return q.y() < 0; });
  const double share = static_cast<double>(left) / tn.size();
  if (share < 0.2 || share > 0.8) return false;
  std::vector<Eigen::Vector2d> use = tn;
  double a = 0;
  for (int round = 0; round < 3; ++round) {
    Eigen::MatrixXd A(use.size(), 3);
    Eigen::VectorXd y(use.size());
    double n_min = 1e9, n_max = -1e9;
    for (size_t i = 0; i < use.size(); ++i) {
      const double n = use[i].y();
      A.row(static_cast<Eigen::Index>(i)) << 1, n, n * n;
      y[static_cast<Eigen::Index>(i)] = use[i].x();
      n_min = std::min(n_min, n);
      n_max = std::max(n_max, n);
    }
    std::vector<double> ts;
    for (const Eigen::Vector2d& q : use) ts.push_back(q.x());
    if (!(n_min < 0 && n_max > 0) || use.size() < 6) {
      a = Median(ts);
    } else {
      const Eigen::Vector3d c = A.colPivHouseholderQr().solve(y);
      a = c[0];
      *slope = c[1];
      *curvature = c[2];
      // Residuals: drop those beyond 3 MADs (a vessel or a stray label crossing the midline).
      std::vector<double> res;
      for (size_t i = 0; i < use.size(); ++i)
        res.push_back(
            std::abs(y[static_cast<Eigen::Index>(i)] - A.row(static_cast<Eigen::Index>(i)).dot(c)));
      const double mad = std::max(1.0, Median(res));
      std::vector<Eigen::Vector2d> kept;
      for (size_t i = 0; i < use.size(); ++i) {
        if (res[i] <= 3 * mad) kept.push_back(use[i]);
      }
      if (kept.size() == use.size() || static_cast<int>(kept.size()) < min_pixels) break;
      use = std::move(kept);
    }
  }
  *t = a;
  *support = static_cast<int>(use.size());
  return std::isfinite(a);
}

// The value at (0, 0) of the plane z = a + b x + c y fitted to the samples (x, y, z): least
// squares, then again without the samples beyond 3 robust standard deviations. With fewer than
// 6 samples, their median; NaN with none.
double PlaneAtOrigin(const std::vector<Eigen::Vector3d>& samples) {
  if (samples.empty()) return std::nan("");
  std::vector<double> z;
  for (const Eigen::Vector3d& v : samples) z.push_back(v.z());
  if (samples.size() < 6) return Median(z);
  auto fit = [](const std::vector<Eigen::Vector3d>& v) {
    Eigen::MatrixXd a(v.size(), 3);
    Eigen::VectorXd b(v.size());
    for (size_t i = 0; i < v.size(); ++i) {
      a.row(static_cast<Eigen::Index>(i)) << 1, v[i].x(), v[i].y();
      b[static_cast<Eigen::Index>(i)] = v[i].z();
    }
    return Eigen::Vector3d(a.colPivHouseholderQr().solve(b));
  };
  const Eigen::Vector3d c = fit(samples);
  std::vector<double> res;
  for (const Eigen::Vector3d& v : samples)
    res.push_back(std::abs(c[0] + c[1] * v.x() + c[2] * v.y() - v.z()));
  const double limit = 3 * 1.4826 * Median(res);
  std::vector<Eigen::Vector3d> kept;
  for (size_t i = 0; i < samples.size(); ++i)
    if (res[i] <= limit) kept.push_back(samples[i]);
  return kept.size() >= 6 ? fit(kept)[0] : c[0];
}

}  // namespace

void LocateOptions::Check() const {
  if (!(working_pixel_um > 0 && working_pixel_um < 1000))
    throw InputError(
        fmt::format("locate: working_pixel_um must be in (0, 1000), got {}", working_pixel_um));
  if (!(max_working_megapixels > 0 && max_working_megapixels <= 64))
    throw InputError(fmt::format("locate: max_working_megapixels must be in (0, 64], got {}",
                                 max_working_megapixels));
  if (!(midline_tolerance_mm > 0) || !(junction_reach_mm > 0))
    throw InputError("locate: midline_tolerance_mm and junction_reach_mm must be > 0");
  if (min_junction_pixels < 3 || min_midline_pixels < 3)
    throw InputError("locate: min_junction_pixels and min_midline_pixels must be >= 3");
  if (!(min_parietal_separation >= 0 && min_parietal_separation <= 1))
    throw InputError("locate: min_parietal_separation must be in [0, 1]");
  if (!(max_coronal_caudal_bend_mm >= 0 && max_coronal_caudal_bend_mm <= 10) ||
      !(max_lambdoid_caudal_bend_mm >= 0 && max_lambdoid_caudal_bend_mm <= 10))
    throw InputError("locate: the largest caudal bends must be in [0, 10] mm");
  if (!(min_parietal_fill >= 0 && min_parietal_fill <= 1))
    throw InputError("locate: min_parietal_fill must be in [0, 1]");
  if (!(max_coronal_slope >= 0 && max_coronal_slope <= 100))
    throw InputError("locate: max_coronal_slope must be in [0, 100]");
  if (!(min_bregma_lambda_mm > 0 && max_bregma_lambda_mm > min_bregma_lambda_mm))
    throw InputError("locate: need 0 < min_bregma_lambda_mm < max_bregma_lambda_mm");
}

namespace {

// What the steps of LocateFromLabels share: the labels, their suture pixels, the midline (t along
// it, n across, px) and the junctions on it.
struct Sutures {
  const cv::Mat& labels;
  const LocateOptions& o;
  const double mm_px;
  std::vector<Eigen::Vector2d> midline{}, coronal{}, lambdoid{};
  Line line{};
  Eigen::Vector2d v{0, 0};  // across the line
  double reach_px = 0;
  double tb = 0, tl = 0, cb = 0, cl = 0;  // the junctions along the line, and their curvatures
  double lo = 0, hi = 0, rostral = 0;     // the junctions' span, and the sign of rostral along t
};

// The pixels of each suture, counted into r.
void CollectSutures(Sutures& s, LocateResult& r) {
  const cv::Mat& labels = s.labels;
  for (int y = 0; y < labels.rows; ++y) {
    const uint8_t* row = labels.ptr<uint8_t>(y);
    for (int x = 0; x < labels.cols; ++x) {
      const uint8_t l = row[x];
      if (l < 5) ++r.suture_pixels[l];
      if (l == kInterfrontal || l == kSagittal) s.midline.emplace_back(x, y);
      if (l == kCoronal) s.coronal.emplace_back(x, y);
      if (l == kLambdoid) s.lambdoid.emplace_back(x, y);
    }
  }
}

// The straight midline through the sagittal and interfrontal pixels. False (r.reason set) when
// there is none.
bool FitLine(Sutures& s, LocateResult& r) {
  const LocateOptions& o = s.o;
  if (static_cast<int>(s.midline.size()) < o.min_midline_pixels) {
    r.reason = fmt::format("no midline: {} sagittal or interfrontal pixels (needs {})",
                           s.midline.size(), o.min_midline_pixels);
    return false;
  }
  s.line = FitMidline(s.midline, std::max(1.5, o.midline_tolerance_mm / s.mm_px));
  r.midline_pixels = s.line.inliers;
  if (s.line.inliers < o.min_midline_pixels) {
    r.reason = fmt::format("no straight midline: {} pixels on the best line (needs {})",
                           s.line.inliers, o.min_midline_pixels);
    return false;
  }
  s.v = Eigen::Vector2d(-s.line.u.y(), s.line.u.x());
  s.reach_px = o.junction_reach_mm / s.mm_px;
  return true;
}

// The points near the midline in its frame (t, n).
std::vector<Eigen::Vector2d> NearLine(const Sutures& s, const std::vector<Eigen::Vector2d>& pts) {
  std::vector<Eigen::Vector2d> tn;
  for (const Eigen::Vector2d& q : pts) {
    const double t = (q - s.line.p).dot(s.line.u), n = (q - s.line.p).dot(s.v);
    if (std::abs(n) <= s.reach_px) tn.emplace_back(t, n);
  }
  return tn;
}

// Bregma and lambda where the coronal and lambdoid sutures meet the midline, a plausible distance
// apart. False (r.reason set) when either is missing or the distance is not.
bool FindJunctions(Sutures& s, LocateResult& r) {
  const LocateOptions& o = s.o;
  const double mm_px = s.mm_px, reach_px = s.reach_px;
  const Line& line = s.line;
  const bool fb = Junction(NearLine(s, s.coronal), o.min_junction_pixels, &s.tb,
                           &r.bregma.suture_pixels, &r.bregma.slope, &s.cb);
  const bool fl = Junction(NearLine(s, s.lambdoid), o.min_junction_pixels, &s.tl,
                           &r.lambda.suture_pixels, &r.lambda.slope, &s.cl);
  // Support: the junction's pixels against what a suture of 0.1 mm half-width over the reach on
  // both sides would give.
  const double full = 2 * reach_px * std::max(2.0, 0.2 / mm_px);
  r.bregma.confidence = std::min(1.0, r.bregma.suture_pixels / full);
  r.lambda.confidence = std::min(1.0, r.lambda.suture_pixels / full);
  if (!fb || !fl) {
    r.reason = fmt::format(
        "no {} junction with the midline ({} coronal, {} lambdoid pixels near it; "
        "needs {})",
        !fb ? "coronal" : "lambdoid", r.bregma.suture_pixels, r.lambda.suture_pixels,
        o.min_junction_pixels);
    return false;
  }
  const double tb = s.tb, tl = s.tl;
  const double d_mm = std::abs(tb - tl) * mm_px;
  if (d_mm < o.min_bregma_lambda_mm || d_mm > o.max_bregma_lambda_mm) {
    r.reason = fmt::format("bregma and lambda {:.2f} mm apart, outside [{}, {}] mm", d_mm,
                           o.min_bregma_lambda_mm, o.max_bregma_lambda_mm);
    return false;
  }
  r.pair_measured = true;
  r.bregma.px = line.p + tb * line.u;  // on the straight line until the checks pass
  r.lambda.px = line.p + tl * line.u;
  s.lo = std::min(tb, tl);
  s.hi = std::max(tb, tl);
  s.rostral = tb > tl ? 1 : -1;
  // t = a + b n + c n^2 in pixels: at n = 1 mm the parabola is c / mm_px mm along the line.
  r.bregma.bend_mm = s.rostral * s.cb / mm_px;
  r.lambda.bend_mm = s.rostral * s.cl / mm_px;
  return true;
}

// The midline sutures' pixels near the line: the sagittal ones, and those between the junctions;
// the interfrontal ones, and those on bregma's far side.
struct MidlineCounts {
  int between = 0, sagittal = 0, beyond = 0, interfrontal = 0;
};

// The sagittal suture lies between them; the interfrontal, where seen, on bregma's far side.
MidlineCounts CountMidline(const Sutures& s) {
  const cv::Mat& labels = s.labels;
  const Line& line = s.line;
  const double mm_px = s.mm_px, lo = s.lo, hi = s.hi, tb = s.tb, rostral = s.rostral;
  MidlineCounts c;
  for (int y = 0; y < labels.rows; ++y) {
    const uint8_t* row = labels.ptr<uint8_t>(y);
    for (int x = 0; x < labels.cols; ++x) {
      if (row[x] != kSagittal && row[x] != kInterfrontal) continue;
      const Eigen::Vector2d q(x, y);
      if (std::abs((q - line.p).dot(s.v)) > s.reach_px) continue;
      const double t = (q - line.p).dot(line.u);
      if (row[x] == kSagittal) {
        ++c.sagittal;
        c.between += t >= lo - 0.3 / mm_px && t <= hi + 0.3 / mm_px;
      } else {
        ++c.interfrontal;
        c.beyond += (t - tb) * rostral > -0.3 / mm_px;
      }
    }
  }
  return c;
}

// The parietals' pixels between the junctions on either side of the midline.
struct ParietalSides {
  double left_total = 0, right_total = 0, apart = 0;
};

// The parietals: the left on one side of the midline and the right on the other, between the
// junctions (a line through one parietal, or along the vault's edge, has both on one side).
// Also each junction's parietal fill, into r.
ParietalSides MeasureParietals(const Sutures& s, LocateResult& r) {
  const cv::Mat& labels = s.labels;
  const Line& line = s.line;
  const double mm_px = s.mm_px, reach_px = s.reach_px, lo = s.lo, hi = s.hi;
  int side[2][2] = {{0, 0}, {0, 0}};  // [left, right parietal][n < 0, n >= 0]
  const double band_px = kParietalBandMm / mm_px;
  int near_bregma = 0, near_lambda = 0;
  for (int y = 0; y < labels.rows; ++y) {
    const uint8_t* row = labels.ptr<uint8_t>(y);
    for (int x = 0; x < labels.cols; ++x) {
      if (row[x] != 5 && row[x] != 6) continue;
      const Eigen::Vector2d q(x, y);
      const double t = (q - line.p).dot(line.u), n = (q - line.p).dot(s.v);
      if (t < lo || t > hi || std::abs(n) > reach_px) continue;
      ++side[row[x] - 5][n >= 0];
      near_bregma += std::abs(t - s.tb) <= band_px;
      near_lambda += std::abs(t - s.tl) <= band_px;
    }
  }
  const double band_area = 2 * reach_px * band_px;
  r.bregma.parietal_fill = near_bregma / band_area;
  r.lambda.parietal_fill = near_lambda / band_area;
  ParietalSides p;
  p.left_total = side[0][0] + side[0][1];
  p.right_total = side[1][0] + side[1][1];
  p.apart = p.left_total > 0 && p.right_total > 0
                ? std::max(side[0][0] * side[1][1], side[0][1] * side[1][0]) /
                      (p.left_total * p.right_total)
                : 0;
  return p;
}

// The plausibility checks of a measured pair: the parietals either side, the coronal suture
// square to the midline, neither suture bent caudally nor without parietal bone beside it, and
// the midline sutures where they belong. False (r.reason set) at the first that fails.
bool CheckPlausible(const LocateOptions& o, const MidlineCounts& m, const ParietalSides& p,
                    LocateResult& r) {
  if (p.left_total < 4 * o.min_junction_pixels || p.right_total < 4 * o.min_junction_pixels ||
      p.apart < o.min_parietal_separation) {
    r.reason = fmt::format(
        "the parietals do not lie either side of the midline ({:.0f} left and {:.0f} right "
        "pixels, {:.2f} apart; needs {})",
        p.left_total, p.right_total, p.apart, o.min_parietal_separation);
    return false;
  }
  if (std::abs(r.bregma.slope) > o.max_coronal_slope) {
    r.reason = fmt::format(
        "the coronal suture crosses the midline askew (slope {:.2f}, at most {}): the midline is "
        "not the sagittal suture",
        r.bregma.slope, o.max_coronal_slope);
    return false;
  }
  struct Suture {
    const char* name;
    const LandmarkPoint* p;
    double max_caudal_bend_mm;
  };
  for (const auto& [name, p, max_caudal_bend_mm] :
       {Suture{"coronal", &r.bregma, o.max_coronal_caudal_bend_mm},
        Suture{"lambdoid", &r.lambda, o.max_lambdoid_caudal_bend_mm}}) {
    if (p->bend_mm < -max_caudal_bend_mm) {
      r.reason = fmt::format(
          "the {} suture bends caudally ({:.3f} mm at 1 mm from the midline, at most {} "
          "allowed): the skull upside down?",
          name, -p->bend_mm, max_caudal_bend_mm);
      return false;
    }
    if (!(p->parietal_fill >= o.min_parietal_fill)) {
      r.reason = fmt::format(
          "no parietal bone next to the {} junction ({:.2f} of the band within {} mm, needs {}): "
          "a stray suture label?",
          name, p->parietal_fill, kParietalBandMm, o.min_parietal_fill);
      return false;
    }
  }
  if (m.sagittal < o.min_junction_pixels || m.between < 0.6 * m.sagittal) {
    r.reason = fmt::format("the sagittal suture does not lie between them ({} of {} pixels)",
                           m.between, m.sagittal);
    return false;
  }
  if (m.interfrontal >= o.min_junction_pixels && m.beyond < 0.6 * m.interfrontal) {
    r.reason = fmt::format(
        "the interfrontal suture is not rostral of bregma ({} of {} pixels): lambda and bregma "
        "swapped?",
        m.beyond, m.interfrontal);
    return false;
  }
  return true;
}

// The midline sutures meander about the fitted line: each point sits where they are at its
// junction (the mean offset of their pixels within 0.3 mm along the line and near it).
Eigen::Vector2d OnSuture(const Sutures& s, double tj) {
  const Line& line = s.line;
  const double mm_px = s.mm_px;
  std::vector<double> offsets;
  for (const Eigen::Vector2d& q : s.midline) {
    const double t = (q - line.p).dot(line.u), n = (q - line.p).dot(s.v);
    if (std::abs(t - tj) <= 0.3 / mm_px && std::abs(n) <= 3 * s.o.midline_tolerance_mm / mm_px)
      offsets.push_back(n);
  }
  double n = 0;
  for (double x : offsets) n += x / static_cast<double>(offsets.size());
  return Eigen::Vector2d(line.p + tj * line.u + n * s.v);
}

}  // namespace

LocateResult LocateFromLabels(const cv::Mat& labels, double pixel_um, const LocateOptions& o) {
  o.Check();
  if (labels.empty() || labels.type() != CV_8UC1)
    throw InputError("locate: labels must be a non-empty 8-bit single-channel image");
  if (!(pixel_um > 0 && std::isfinite(pixel_um)))
    throw InputError(fmt::format("locate: pixel_um must be > 0, got {}", pixel_um));
  LocateResult r;
  r.pixel_um = pixel_um;
  Sutures s{labels, o, pixel_um / 1000};
  CollectSutures(s, r);
  if (!FitLine(s, r) || !FindJunctions(s, r)) return r;
  const MidlineCounts m = CountMidline(s);
  const ParietalSides p = MeasureParietals(s, r);
  if (!CheckPlausible(o, m, p, r)) return r;
  r.bregma.found = r.lambda.found = true;
  r.bregma.px = OnSuture(s, s.tb);
  r.lambda.px = OnSuture(s, s.tl);
  r.success = true;
  return r;
}

LocateResult Locate(const cv::Mat& bgr, std::optional<double> pixel_um, const Segmenter& model,
                    const LocateOptions& o) {
  o.Check();
  if (bgr.empty() || bgr.type() != CV_8UC3)
    throw InputError("locate: the image must be 8-bit with 3 channels");
  auto at_scale = [&](double um) {
    const double k = WorkingScale(bgr.size(), um, o.working_pixel_um, o.max_working_megapixels);
    const cv::Mat work = ResampleToWorkingScale(bgr, k, false);
    const double kx = static_cast<double>(work.cols) / bgr.cols,
                 ky = static_cast<double>(work.rows) / bgr.rows;
    // The model knows skulls turned up to about 45 degrees from rostral-up: the image is
    // segmented as it is and upside down. (Quarter turns were tried too: a skull seen sideways
    // gave consistent-looking wrong pairs, so an image turned further is refused instead.)
    // Each way up gives a candidate: passed, measured (a plausible pair that a later check
    // refused) or nothing.
    struct Candidate {
      LocateResult r;
      cv::Mat labels;  // in the working image's frame
      double support = 0;
    };
    std::vector<Candidate> turns;
    for (bool upside_down : {false, true}) {
      // A new buffer for the turned image: rotating into `work`'s would turn the caller's image.
      cv::Mat turned;
      if (upside_down) {
        cv::rotate(work, turned, cv::ROTATE_180);
      } else {
        turned = work;
      }
      cv::Mat labels = model.Segment(turned);
      LocateResult r = LocateFromLabels(labels, um / kx, o);
      r.upside_down = upside_down;
      // Back to the working image.
      const double w = work.cols - 1.0, h = work.rows - 1.0;
      if (upside_down) {
        r.bregma.px = {w - r.bregma.px.x(), h - r.bregma.px.y()};
        r.lambda.px = {w - r.lambda.px.x(), h - r.lambda.px.y()};
        cv::rotate(labels, labels, cv::ROTATE_180);
      }
      const double support = r.bregma.suture_pixels + r.lambda.suture_pixels + r.midline_pixels;
      turns.push_back({std::move(r), labels, support});
    }
    // The passed candidate first (the one with more support when both passed); when neither
    // passed, the one that got further (its reason and labels are reported).
    std::sort(turns.begin(), turns.end(), [](const Candidate& a, const Candidate& b) {
      if (a.r.success != b.r.success) return a.r.success;
      if (a.r.pair_measured != b.r.pair_measured) return a.r.pair_measured;
      return a.support > b.support;
    });
    // Where the other way up gives a pair at a plausible distance with bregma elsewhere, it
    // weighs against the first: kept when only the first's coronal bends rostrally, else when it
    // has clearly more support; otherwise the orientation is open and no point is reported. (A
    // skull read upside down can pass every check in the turned frame, and the right way up fail
    // a late one.)
    const Candidate& first = turns[0];
    const Candidate& other = turns[1];
    LocateResult r = first.r;
    cv::Mat labels = first.labels;
    const bool rival = first.r.success && other.r.pair_measured &&
                       (other.r.bregma.px - first.r.bregma.px).norm() * um / kx / 1000 > 0.5;
    if (rival) {
      auto rostral = [](const LocateResult& c) { return c.bregma.bend_mm > 0; };
      const bool settled_by_bend = rostral(first.r) && !rostral(other.r);
      const bool settled_by_support = other.support <= 0.7 * first.support;
      if (!settled_by_bend && !settled_by_support) {
        r.success = r.bregma.found = r.lambda.found = false;
        r.reason = fmt::format(
            "ambiguous orientation: the image as it is and upside down give different pairs with "
            "support {:.0f} and {:.0f}{}",
            first.support, other.support,
            other.r.success ? "" : " (the other refused: " + other.r.reason + ")");
      }
    }
    r.pixel_um = um;
    auto back = [&](Eigen::Vector2d& p) {
      p = {(p.x() + 0.5) / kx - 0.5, (p.y() + 0.5) / ky - 0.5};
    };
    back(r.bregma.px);
    back(r.lambda.px);
    if (k != 1) {
      cv::resize(labels, r.labels, bgr.size(), 0, 0, cv::INTER_NEAREST);
    } else {
      r.labels = labels;
    }
    return r;
  };
  if (pixel_um) {
    if (!(*pixel_um > 0 && std::isfinite(*pixel_um)))
      throw InputError(fmt::format("locate: --pixel-um must be > 0, got {}", *pixel_um));
    return at_scale(*pixel_um);
  }
  // The scale search: the candidate whose found pair is nearest 4.2 mm apart, within 20 %.
  LocateResult best;
  double best_err = std::log(1.2);
  std::string reasons;
  for (double um = 10; um <= 121; um *= std::sqrt(2.0)) {
    LocateResult r = at_scale(um);
    if (!r.success) continue;
    const double d_mm = (r.bregma.px - r.lambda.px).norm() * um / 1000;
    const double err = std::abs(std::log(d_mm / kAdultBregmaLambdaMm));
    if (err < best_err) {
      best_err = err;
      best = std::move(r);
      best.pixel_um = um;
      best.scale_found = true;
    }
  }
  if (!best.success) {
    best = LocateResult();
    best.reason =
        "the image's scale was not found (no scale from 10 to 120 µm a pixel gave a consistent "
        "bregma and lambda); give --pixel-um";
  }
  return best;
}

std::vector<Eigen::Vector3d> PointsFromStereo(const PinholeStereo& s, const cv::Mat& left,
                                              const cv::Mat& right, const SgbmOptions& sgbm,
                                              const std::vector<Eigen::Vector2d>& px, int window) {
  if (left.size() != s.image_size || right.size() != s.image_size)
    throw InputError(fmt::format("the calibration is for {}x{} images, the pair is {}x{} and {}x{}",
                                 s.image_size.width, s.image_size.height, left.cols, left.rows,
                                 right.cols, right.rows));
  const PinholeDepth depth = ReconstructPinhole(s, MakeRectifyMaps(s), left, right, sgbm);
  std::vector<cv::Point2d> in, rect;
  for (const Eigen::Vector2d& p : px) in.emplace_back(p.x(), p.y());
  if (!in.empty()) cv::undistortPoints(in, rect, s.K1, s.D1, s.R1, s.P1);
  Eigen::Matrix4d q4;
  Eigen::Matrix3d r1;
  cv::cv2eigen(s.Q, q4);
  cv::cv2eigen(s.R1, r1);
  std::vector<Eigen::Vector3d> out;
  for (const cv::Point2d& q : rect) {
    // The disparity at the exact sub-pixel point, from a plane through the window's valid
    // disparities (least squares, once more without those beyond 3 robust deviations): the
    // vault slopes, and a nearest pixel's depth is off by the slope times half a pixel.
    std::vector<Eigen::Vector3d> samples;  // (dx, dy, disparity)
    const int cx = static_cast<int>(std::lround(q.x)), cy = static_cast<int>(std::lround(q.y));
    for (int y = cy - window; y <= cy + window; ++y) {
      for (int x = cx - window; x <= cx + window; ++x) {
        if (x < 0 || y < 0 || x >= depth.disparity.cols || y >= depth.disparity.rows) continue;
        const float d = depth.disparity.at<float>(y, x);
        if (std::isfinite(d) && std::isfinite(depth.xyz.at<cv::Vec3f>(y, x)[2]))
          samples.emplace_back(x - q.x, y - q.y, d);
      }
    }
    const double disparity = PlaneAtOrigin(samples);
    if (!std::isfinite(disparity)) {
      out.emplace_back(std::nan(""), std::nan(""), std::nan(""));
      continue;
    }
    const Eigen::Vector4d h = q4 * Eigen::Vector4d(q.x, q.y, disparity, 1);
    const Eigen::Vector3d p_rect = h.head<3>() / h[3];
    out.push_back(r1.transpose() * p_rect);  // x_rect = R1 x_left
  }
  return out;
}

cv::Mat LocateOverlay(const cv::Mat& bgr, const LocateResult& r) {
  cv::Mat out = bgr.clone();
  if (!r.labels.empty() && r.labels.size() == bgr.size()) {
    cv::Mat colour(bgr.size(), CV_8UC3, cv::Scalar(0, 0, 0));
    for (int y = 0; y < r.labels.rows; ++y) {
      for (int x = 0; x < r.labels.cols; ++x) {
        const uint8_t l = r.labels.at<uint8_t>(y, x);
        if (l == 0) continue;
        const auto rgb = io::LabelColor8(l);
        colour.at<cv::Vec3b>(y, x) = cv::Vec3b(rgb[2], rgb[1], rgb[0]);
      }
    }
    cv::Mat mask = r.labels > 0, blended;
    cv::addWeighted(bgr, 0.55, colour, 0.45, 0, blended);
    blended.copyTo(out, mask);
  }
  const int radius = std::max(4, bgr.cols / 120);
  auto mark = [&](const LandmarkPoint& p, const cv::Scalar& c, const char* name) {
    if (!p.found) return;
    const cv::Point2d q(p.px.x(), p.px.y());
    cv::circle(out, q, radius, c, 2, cv::LINE_AA);
    cv::line(out, q - cv::Point2d(2 * radius, 0), q + cv::Point2d(2 * radius, 0), c, 1,
             cv::LINE_AA);
    cv::line(out, q - cv::Point2d(0, 2 * radius), q + cv::Point2d(0, 2 * radius), c, 1,
             cv::LINE_AA);
    cv::putText(out, fmt::format("{} {:.2f}", name, p.confidence), q + cv::Point2d(radius + 4, -4),
                cv::FONT_HERSHEY_SIMPLEX, std::max(0.4, bgr.cols / 1600.0), c, 1, cv::LINE_AA);
  };
  mark(r.bregma, cv::Scalar(255, 0, 255), "bregma");
  mark(r.lambda, cv::Scalar(255, 255, 0), "lambda");
  if (!r.success) {
    cv::putText(out, "not found: " + r.reason.substr(0, 80), cv::Point(10, 24),
                cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 255), 1, cv::LINE_AA);
  }
  return out;
}

}  // namespace twin::pipeline
