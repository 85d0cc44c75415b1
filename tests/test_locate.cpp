// Locating bregma and lambda from labels (pipeline/landmarks): on labels drawn from an exact
// suture layout, turned any way and at several scales, the points come back where they were
// drawn; with a suture missing, a pair too close, or the sutures in an impossible order, nothing
// is reported as found.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "pipeline/io/errors.hpp"
#include "pipeline/landmarks/locate.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;

// Labels of a vault seen from above at `pixel_um`: bregma at `bregma_px`, lambda `bl_mm` caudal
// along the image direction `caudal_deg` (0: +x, 90: +y), sutures of half-width `w_mm`, the
// coronal and lambdoid bending rostrally with the square of the distance from the midline.
struct Drawn {
  cv::Mat labels;
  Eigen::Vector2d bregma, lambda;
};

struct Bends {
  double coronal = 0.07, lambdoid = 0.04;  // mm rostral per mm^2 from the midline
  double coronal_slope = 0;                // mm rostral per mm to the animal's right
};

Drawn DrawVault(double pixel_um, double caudal_deg, const Eigen::Vector2d& bregma_px,
                double bl_mm = 4.2, double w_mm = 0.08, bool coronal = true, bool lambdoid = true,
                bool swap_interfrontal = false, const Bends& bends = {}) {
  const int size = 900;
  Drawn d;
  d.labels = cv::Mat::zeros(size, size, CV_8U);
  const double a = caudal_deg * std::numbers::pi / 180, mm = pixel_um / 1000;
  const Eigen::Vector2d caudal(std::cos(a), std::sin(a)), lateral(-caudal.y(), caudal.x());
  d.bregma = bregma_px;
  d.lambda = bregma_px + caudal * (bl_mm / mm);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      const Eigen::Vector2d q = (Eigen::Vector2d(x, y) - bregma_px) * mm;
      const double s = -q.dot(caudal), n = q.dot(lateral);  // s: mm rostral of bregma
      if (std::abs(n) > 4.5 || s > 6 || s < -bl_mm - 3) continue;
      const double cor = bends.coronal * n * n + bends.coronal_slope * n,
                   lam = -bl_mm + bends.lambdoid * n * n;
      uint8_t l = 0;
      if (s < cor && s > lam) l = n < 0 ? 5 : 6;
      if (std::abs(n) < w_mm) {
        const bool rostral = swap_interfrontal ? s < lam : s > cor;
        if (rostral) l = 1;
        if (s < cor && s > lam) l = 2;
      }
      if (coronal && std::abs(s - cor) < w_mm) l = 3;
      if (lambdoid && std::abs(s - lam) < w_mm) l = 4;
      d.labels.at<uint8_t>(y, x) = l;
    }
  }
  return d;
}

TEST(Locate, FindsTheJunctionsAtAnyTurnAndScale) {
  // One pixel: labels are whole pixels, so a symmetric band drawn about a line at a fraction of a
  // pixel is off by up to half a pixel, and the junction's fit adds a little (up to 0.71 px seen).
  constexpr double kTolerancePx = 1.0;
  const pipeline::LocateOptions o;
  for (double um : {20.0, 30.0, 45.0}) {
    for (double deg : {90.0, -90.0, 33.0, 180.0, 217.0}) {
      const Drawn d = DrawVault(um, deg, {440.3, 430.6});
      const pipeline::LocateResult r = pipeline::LocateFromLabels(d.labels, um, o);
      ASSERT_TRUE(r.success) << um << " um, " << deg << " deg: " << r.reason;
      EXPECT_LT((r.bregma.px - d.bregma).norm(), kTolerancePx) << um << " um, " << deg << " deg";
      EXPECT_LT((r.lambda.px - d.lambda).norm(), kTolerancePx) << um << " um, " << deg << " deg";
      EXPECT_GT(r.bregma.confidence, 0.3);
      EXPECT_GT(r.lambda.confidence, 0.3);
      // The drawn bends (Bends: 0.07 and 0.04 mm at 1 mm), square crossings, parietals up to
      // both sutures; whole-pixel labels blur each by a little.
      constexpr double kBendToleranceMm = 0.015, kSlopeTolerance = 0.03;
      EXPECT_NEAR(r.bregma.bend_mm, 0.07, kBendToleranceMm) << um << " um, " << deg << " deg";
      EXPECT_NEAR(r.lambda.bend_mm, 0.04, kBendToleranceMm) << um << " um, " << deg << " deg";
      EXPECT_NEAR(r.bregma.slope, 0, kSlopeTolerance) << um << " um, " << deg << " deg";
      EXPECT_GT(r.bregma.parietal_fill, 0.5);
      EXPECT_GT(r.lambda.parietal_fill, 0.5);
    }
  }
}

TEST(Locate, ReportsNothingItCannotSupport) {
  const pipeline::LocateOptions o;
  auto fails = [&](const Drawn& d, double um, const std::string& says) {
    const pipeline::LocateResult r = pipeline::LocateFromLabels(d.labels, um, o);
    EXPECT_FALSE(r.success) << says;
    EXPECT_FALSE(r.bregma.found || r.lambda.found) << says;
    EXPECT_THAT(r.reason, HasSubstr(says));
  };
  fails(DrawVault(30, 90, {450, 300}, 4.2, 0.08, false, true), 30, "no coronal junction");
  fails(DrawVault(30, 90, {450, 300}, 4.2, 0.08, true, false), 30, "no lambdoid junction");
  // A pair 1.5 mm apart is no adult's bregma and lambda (or the scale is wrong).
  fails(DrawVault(30, 90, {450, 300}, 1.5), 30, "apart");
  // The same labels read at three times the scale: 12.6 mm apart.
  fails(DrawVault(30, 90, {450, 300}), 90, "apart");
  // The interfrontal suture caudal of lambda: the sutures are in an impossible order.
  fails(DrawVault(30, 90, {450, 250}, 4.2, 0.08, true, true, true), 30, "interfrontal");
  fails(Drawn{cv::Mat::zeros(200, 200, CV_8U), {}, {}}, 30, "no midline");
  // Sutures that bend caudally away from the midline: a skull read upside down.
  fails(DrawVault(30, 90, {450, 250}, 4.2, 0.08, true, true, false, {-0.07, 0.04, 0}), 30,
        "coronal suture bends caudally");
  fails(DrawVault(30, 90, {450, 250}, 4.2, 0.08, true, true, false, {0.07, -0.4, 0}), 30,
        "lambdoid suture bends caudally");
  // A coronal that crosses the midline at 40 degrees: the line is not the sagittal suture.
  fails(DrawVault(30, 90, {450, 250}, 4.2, 0.08, true, true, false, {0.07, 0.04, 0.84}), 30,
        "askew");
  // No parietal bone within 0.8 mm of lambda: a lambdoid label there is a stray one.
  {
    Drawn d = DrawVault(30, 90, {450, 250});
    for (int y = 0; y < d.labels.rows; ++y) {
      for (int x = 0; x < d.labels.cols; ++x) {
        uint8_t& l = d.labels.at<uint8_t>(y, x);
        if ((l == 5 || l == 6) && std::abs(y - d.lambda.y()) < 0.8 / 0.030) l = 0;
      }
    }
    fails(d, 30, "no parietal bone next to the lambdoid");
  }
  EXPECT_THROW(pipeline::LocateFromLabels(cv::Mat(), 30, o), InputError);
  EXPECT_THROW(pipeline::LocateFromLabels(cv::Mat::zeros(8, 8, CV_8U), -1, o), InputError);
  pipeline::LocateOptions bad;
  bad.working_pixel_um = 0;
  EXPECT_THROW(bad.Check(), InputError);
  for (auto set : {+[](pipeline::LocateOptions* x) { x->max_working_megapixels = 0; },
                   +[](pipeline::LocateOptions* x) { x->max_coronal_caudal_bend_mm = -1; },
                   +[](pipeline::LocateOptions* x) { x->min_parietal_fill = 2; },
                   +[](pipeline::LocateOptions* x) { x->max_coronal_slope = std::nan(""); }}) {
    pipeline::LocateOptions b;
    set(&b);
    EXPECT_THROW(b.Check(), InputError);
  }
}

}  // namespace
}  // namespace twin
