// The stereo pipeline on synthetic images with exactly known answers (no twin: rule 1).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <functional>
#include <opencv2/imgproc.hpp>
#include <random>

#include "pipeline/calibration/calibration_io.hpp"
#include "pipeline/calibration/linear_calibration.hpp"
#include "pipeline/calibration/lm_to_camera.hpp"
#include "pipeline/calibration/pinhole_calibration.hpp"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/stereo/disparity.hpp"
#include "pipeline/stereo/linear_model.hpp"
#include "test_util.hpp"

namespace twin::pipeline {
namespace {

using ::testing::HasSubstr;
using twin::testing::TempDir;

constexpr double kExactTol = 1e-9;

// A band-limited random texture (blurred noise), 8-bit.
cv::Mat Texture(cv::Size size, unsigned seed) {
  cv::Mat noise(size, CV_32F);
  cv::RNG rng(seed);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(noise, noise, cv::Size(0, 0), 1.2);
  cv::normalize(noise, noise, 20, 235, cv::NORM_MINMAX);
  cv::Mat out;
  noise.convertTo(out, CV_8U);
  return out;
}

// out(x, y) = in(x + dx(x, y), y + dy(x, y)), bicubic.
cv::Mat Warp(const cv::Mat& in, const std::function<double(int, int)>& dx,
             const std::function<double(int, int)>& dy) {
  cv::Mat mx(in.size(), CV_32F), my(in.size(), CV_32F), out;
  for (int y = 0; y < in.rows; ++y) {
    for (int x = 0; x < in.cols; ++x) {
      mx.at<float>(y, x) = static_cast<float>(x + dx(x, y));
      my.at<float>(y, x) = static_cast<float>(y + dy(x, y));
    }
  }
  cv::remap(in, out, mx, my, cv::INTER_CUBIC, cv::BORDER_REFLECT);
  return out;
}

TEST(LineFit, ExactOnALine) {
  const LineFit f = FitLine({0, 1, 2, 3}, {1, 3.5, 6, 8.5});
  EXPECT_NEAR(f.slope, 2.5, kExactTol);
  EXPECT_NEAR(f.intercept, 1, kExactTol);
  EXPECT_NEAR(f.r2, 1, kExactTol);
  EXPECT_NEAR(f.rmse, 0, kExactTol);
  EXPECT_THROW(FitLine({1, 1}, {2, 3}), InputError);
}

TEST(DepthResponse, SlopeIsMinusHRho) {
  // Disparity falls by 3.2 px per mm of depth, i.e. rises by 3.2 per mm of stage height.
  const DepthResponse r = FitDepthResponse({-5, -1.8, 1.4, 4.6}, {0, 1, 2, 3});
  EXPECT_NEAR(r.h_rho_px_per_mm, -3.2, kExactTol);
  EXPECT_NEAR(r.rmse_mm, 0, kExactTol);
  EXPECT_THROW(FitDepthResponse({1, 2}, {0}), InputError);
}

TEST(LinearModel, DepthMapAgreesWithPointAndTheMap) {
  LinearModel m;
  m.p_rho_x_mm_per_px = 0.077;
  m.p_rho_y_mm_per_px = 0.076;
  m.cx_px = 40;
  m.cy_px = 30;
  m.h_rho_px_per_mm = -3.17;
  m.d_e_mm = 1.5;
  m.width_px = 80;
  m.height_px = 60;
  m.compensation.degree = 4;
  m.compensation.cx_px = 41;
  m.compensation.cy_px = 29;
  m.compensation.scale_px = 40;
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int i = 0; i < CompensationMap::TermCount(4); ++i) m.compensation.coeffs.push_back(u(rng));
  cv::Mat d(60, 80, CV_32F);
  cv::randu(d, -10, 10);
  d.at<float>(5, 5) = std::numeric_limits<float>::quiet_NaN();
  const cv::Mat z = DepthMap(m, d, true), zu = DepthMap(m, d, false);
  EXPECT_TRUE(std::isnan(z.at<float>(5, 5)));
  for (int y = 0; y < 60; y += 7) {
    for (int x = 0; x < 80; x += 9) {
      if (x == 5 && y == 5) continue;
      const Eigen::Vector3d p = m.Point(x, y, d.at<float>(y, x), true);
      EXPECT_NEAR(z.at<float>(y, x), p.z(), 1e-4);  // float output
      EXPECT_NEAR(zu.at<float>(y, x) - z.at<float>(y, x), m.compensation.At(x, y), 1e-4);
      EXPECT_NEAR(p.x(), (x - 40) * 0.077, kExactTol);
    }
  }
  // Round trip through the file.
  TempDir dir;
  WriteLinearModel(dir / "lm.yaml", m);
  const LinearModel back = ReadLinearModel(dir / "lm.yaml");
  EXPECT_DOUBLE_EQ(back.h_rho_px_per_mm, m.h_rho_px_per_mm);
  EXPECT_EQ(back.compensation.coeffs, m.compensation.coeffs);
  EXPECT_EQ(CalibrationKind(dir / "lm.yaml"), "linear");
}

TEST(LinearModel, MissingFieldsNameTheFileAndField) {
  TempDir dir;
  twin::testing::WriteText(dir / "bad.yaml",
                           "%YAML:1.0\n---\nmodel: linear\nP_rho_x_mm_per_px: 0.07\n");
  try {
    ReadLinearModel(dir / "bad.yaml");
    FAIL() << "no error";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr("bad.yaml"));
    EXPECT_THAT(e.what(), HasSubstr("P_rho_y_mm_per_px"));
  }
  EXPECT_THROW(ReadLinearModel(dir / "missing.yaml"), InputError);
}

// A hand-edited calibration file with a vertical_parallax of degree 15 once overflowed a fixed
// 128-term buffer in CompensationMap::At (a stack-buffer-overflow under AddressSanitizer).
TEST(LinearModel, MapDegreesBeyondTheLimitAreRejectedNotEvaluated) {
  LinearModel m;
  m.p_rho_x_mm_per_px = m.p_rho_y_mm_per_px = 0.077;
  m.h_rho_px_per_mm = -3.17;
  m.width_px = 80;
  m.height_px = 60;
  m.vertical_parallax.degree = 15;
  m.vertical_parallax.scale_px = 40;
  m.vertical_parallax.coeffs.assign(CompensationMap::TermCount(15), 1e-3);
  EXPECT_THAT([&] { m.Check(); },
              ::testing::ThrowsMessage<InputError>(HasSubstr("vertical_parallax degree 15")));
  TempDir dir;
  WriteLinearModel(dir / "deg15.yaml", m);
  EXPECT_THAT([&] { ReadLinearModel(dir / "deg15.yaml"); },
              ::testing::ThrowsMessage<InputError>(HasSubstr("deg15.yaml")));
  // A coefficient count that disagrees with the degree is an error too, and At never reads
  // beyond the coefficients it has.
  m.vertical_parallax.degree = 3;
  m.vertical_parallax.coeffs.assign(4, 1.0);
  EXPECT_THROW(m.Check(), InputError);
  m.vertical_parallax.degree = 15;
  EXPECT_DOUBLE_EQ(m.vertical_parallax.At(-40, -40),
                   m.vertical_parallax.coeffs[0] + m.vertical_parallax.coeffs[1] * (-1) +
                       m.vertical_parallax.coeffs[2] * (-1) + m.vertical_parallax.coeffs[3] * 1);
  // The fits refuse such degrees up front.
  const cv::Mat flat = cv::Mat(60, 80, CV_8UC1, cv::Scalar(128));
  EXPECT_THAT([&] { FitVerticalParallax(flat, flat, 15); },
              ::testing::ThrowsMessage<InputError>(HasSubstr("degree")));
  EXPECT_THAT([&] { FitCompensation(cv::Mat(60, 80, CV_32F, cv::Scalar(0)), 15, 40, 30); },
              ::testing::ThrowsMessage<InputError>(HasSubstr("degree")));
  LinearCalibrationOptions o;
  o.parallax_degree = 15;
  EXPECT_THAT([&] { o.Check(); },
              ::testing::ThrowsMessage<InputError>(HasSubstr("parallax_degree")));
}

TEST(Compensation, RecoversABowlOnATiltedPlane) {
  cv::Mat z(120, 200, CV_32F);
  const double cx = 99.5, cy = 59.5, s = 100;
  for (int y = 0; y < z.rows; ++y) {
    for (int x = 0; x < z.cols; ++x) {
      const double u = (x - cx) / s, v = (y - cy) / s;
      // Plane (tilt, unknown to the fit) + bowl + a quartic term.
      z.at<float>(y, x) = static_cast<float>(0.3 + 0.2 * u - 0.1 * v + 0.7 * (u * u + v * v) +
                                             0.05 * u * u * v * v);
    }
  }
  const CompensationMap c = FitCompensation(z, 4, cx, cy);
  // The residual about the best plane is reproduced; the compensated map is flat.
  double worst = 0;
  std::vector<double> flat;
  for (int y = 0; y < z.rows; y += 5) {
    for (int x = 0; x < z.cols; x += 5) flat.push_back(z.at<float>(y, x) - c.At(x, y));
  }
  // Flat means: a plane. Fit one through the compensated values and check the residual.
  Eigen::MatrixXd a(flat.size(), 3);
  Eigen::VectorXd b(flat.size());
  size_t i = 0;
  for (int y = 0; y < z.rows; y += 5) {
    for (int x = 0; x < z.cols; x += 5, ++i) {
      a.row(i) << 1, x, y;
      b(i) = flat[i];
    }
  }
  const Eigen::VectorXd r = b - a * a.colPivHouseholderQr().solve(b);
  worst = r.cwiseAbs().maxCoeff();
  EXPECT_LT(worst, 1e-5);  // float input
}

// RMS of a disparity map against a constant shift over its interior, whose valid share it checks.
double RmsAgainst(const cv::Mat& m, double d, double min_valid) {
  double s2 = 0;
  int n = 0;
  for (int y = 20; y < m.rows - 20; ++y) {
    for (int x = 40; x < m.cols - 20; ++x) {
      if (!std::isfinite(m.at<float>(y, x))) continue;
      s2 += (m.at<float>(y, x) - d) * (m.at<float>(y, x) - d);
      ++n;
    }
  }
  EXPECT_GT(n, min_valid * (m.rows - 40) * (m.cols - 60));
  return std::sqrt(s2 / n);
}

TEST(Disparity, RecoversAKnownSubPixelShiftAndRefinementHelps) {
  const cv::Mat left = Texture({320, 200}, 7);
  // right(x) = left(x + d): a point at left x appears at right x - d, so disparity = d.
  const double d = 3.3;
  const cv::Mat right = Warp(
      left, [&](int, int) { return d; }, [](int, int) { return 0.0; });
  SgbmOptions o;
  o.refine = false;
  const cv::Mat plain = ComputeDisparity(left, right, o);
  o.refine = true;
  const cv::Mat refined = ComputeDisparity(left, right, o);
  auto rms = [&](const cv::Mat& m) { return RmsAgainst(m, d, 0.9); };
  const double e_plain = rms(plain), e_refined = rms(refined);
  RecordProperty("rms_plain_px", std::to_string(e_plain));
  RecordProperty("rms_refined_px", std::to_string(e_refined));
  EXPECT_LT(e_refined, 0.05);
  EXPECT_LT(e_refined, e_plain);
}

// A sheen that differs between the views: the right image brighter by a ramp across x (up to
// 40 grey levels). The plain refinement follows the ramp; fitting an offset per window (and the
// high-pass before SGBM) does not.
TEST(Disparity, OffsetRefinementAndHighPassResistABrightnessRampBetweenViews) {
  const cv::Mat left = Texture({320, 200}, 7);
  const double d = 3.3;
  cv::Mat right = Warp(
      left, [&](int, int) { return d; }, [](int, int) { return 0.0; });
  for (int y = 0; y < right.rows; ++y) {
    for (int x = 0; x < right.cols; ++x) {
      uint8_t& v = right.at<uint8_t>(y, x);
      v = cv::saturate_cast<uint8_t>(v + 40.0 * x / right.cols);
    }
  }
  auto rms = [&](const cv::Mat& m) { return RmsAgainst(m, d, 0.8); };
  SgbmOptions o;
  const double plain = rms(ComputeDisparity(left, right, o));
  o.refine_offset = true;
  const double offset = rms(ComputeDisparity(left, right, o));
  o.highpass_sigma_px = 5;
  const double both = rms(ComputeDisparity(left, right, o));
  RecordProperty("rms_plain_px", std::to_string(plain));
  RecordProperty("rms_offset_px", std::to_string(offset));
  RecordProperty("rms_offset_highpass_px", std::to_string(both));
  constexpr double kRampHurtsPx = 0.15, kResistsPx = 0.05;
  EXPECT_GT(plain, kRampHurtsPx);  // the case is worth testing
  EXPECT_LT(offset, kResistsPx);
  EXPECT_LT(both, kResistsPx);
}

// A highlight that only one view has (a Gaussian bump of 30 grey levels, sigma 8 px, on the
// right view): the consistency check invalidates the disparity under it and keeps the rest.
TEST(Disparity, ConsistencyCheckInvalidatesAHighlightOnlyOneViewHas) {
  const cv::Mat left = Texture({320, 200}, 7);
  const double d = 3.3;
  cv::Mat right = Warp(
      left, [&](int, int) { return d; }, [](int, int) { return 0.0; });
  const cv::Point2d c(200, 100);
  constexpr double kSigma = 8, kPeak = 30;
  auto bump = [&](int x, int y) {
    return kPeak *
           std::exp(-((x - c.x) * (x - c.x) + (y - c.y) * (y - c.y)) / (2 * kSigma * kSigma));
  };
  for (int y = 0; y < right.rows; ++y) {
    for (int x = 0; x < right.cols; ++x) {
      uint8_t& v = right.at<uint8_t>(y, x);
      v = cv::saturate_cast<uint8_t>(v + bump(x, y));
    }
  }
  SgbmOptions o;
  o.consistency_max_dn = 3;
  const cv::Mat m = ComputeDisparity(left, right, o);
  // In the left view the bump sits at c + d. Inside 1 sigma it is over 18 levels: all gone.
  // Beyond 4 sigma it is under 0.01 level: kept as without the check.
  o.consistency_max_dn = 0;
  const cv::Mat plain = ComputeDisparity(left, right, o);
  int inside = 0, inside_valid = 0, outside = 0, outside_kept = 0;
  double s2 = 0;
  for (int y = 20; y < m.rows - 20; ++y) {
    for (int x = 40; x < m.cols - 20; ++x) {
      const double r = std::hypot(x - d - c.x, y - c.y);
      if (r < kSigma) {
        ++inside;
        inside_valid += std::isfinite(m.at<float>(y, x));
      } else if (r > 4 * kSigma && std::isfinite(plain.at<float>(y, x))) {
        ++outside;
        if (std::isfinite(m.at<float>(y, x))) {
          ++outside_kept;
          s2 += (m.at<float>(y, x) - d) * (m.at<float>(y, x) - d);
        }
      }
    }
  }
  RecordProperty("outside_kept", std::to_string(static_cast<double>(outside_kept) / outside));
  EXPECT_EQ(inside_valid, 0) << "of " << inside;
  EXPECT_GT(outside_kept, 0.99 * outside);
  EXPECT_LT(std::sqrt(s2 / outside_kept), 0.05);
  o.consistency_max_dn = -1;
  EXPECT_THROW(o.Check(), InputError);
  o.consistency_max_dn = 3;
  o.consistency_sigma_px = 0;
  EXPECT_THROW(o.Check(), InputError);
}

// Occlusion filling: a gap takes the farther (smaller) disparity of its two ends, a gap at the
// border its one end's, and a row with no disparity stays empty.
TEST(Disparity, FillingTakesTheFartherNeighbourAlongTheRow) {
  const float n = std::numeric_limits<float>::quiet_NaN();
  cv::Mat d = (cv::Mat_<float>(3, 6) << n, 5, n, n, 2, n,  //
               7, n, n, n, 9, 9,                           //
               n, n, n, n, n, n);
  FillInvalidAlongRows(&d);
  const float want[2][6] = {{5, 5, 2, 2, 2, 2}, {7, 7, 7, 7, 9, 9}};
  for (int y = 0; y < 2; ++y) {
    for (int x = 0; x < 6; ++x) EXPECT_EQ(d.at<float>(y, x), want[y][x]) << y << "," << x;
  }
  for (int x = 0; x < 6; ++x) EXPECT_TRUE(std::isnan(d.at<float>(2, x)));
  // Through ComputeDisparity: every pixel gets a value.
  const cv::Mat left = Texture({160, 100}, 3);
  const cv::Mat right = Warp(
      left, [](int, int) { return 2.0; }, [](int, int) { return 0.0; });
  SgbmOptions o;
  o.fill_invalid = true;
  EXPECT_EQ(cv::countNonZero(ComputeDisparity(left, right, o) == ComputeDisparity(left, right, o)),
            160 * 100);  // NaN != NaN: all finite
}

// The border columns SGBM leaves out: over 0..64 the left 64 columns, over -32..16 the right 32.
// With full_width the pixels there whose match lies inside the other view get the disparity, as
// accurate as the rest; without, none.
TEST(Disparity, FullWidthMatchesTheBorderColumnsSgbmLeavesOut) {
  const cv::Mat left = Texture({320, 200}, 5);
  struct Case {
    int min_disparity, num_disparities;
    double d;
    int x0, x1;  // the band the plain SGBM leaves out, less the pixels without a match
  };
  constexpr double kBandValid = 0.95, kBandRmsPx = 0.05;
  for (const Case c : {Case{0, 64, 20.4, 20 + 6, 64}, Case{-32, 48, -5.6, 320 - 32, 320 - 6 - 6}}) {
    SCOPED_TRACE(c.min_disparity);
    const cv::Mat right = Warp(
        left, [&](int, int) { return c.d; }, [](int, int) { return 0.0; });
    SgbmOptions o;
    o.min_disparity = c.min_disparity;
    o.num_disparities = c.num_disparities;
    const cv::Mat plain = ComputeDisparity(left, right, o);
    o.full_width = true;
    const cv::Mat wide = ComputeDisparity(left, right, o);
    int n = 0, plain_valid = 0, wide_valid = 0;
    double s2 = 0;
    for (int y = 10; y < left.rows - 10; ++y) {
      for (int x = c.x0; x < c.x1; ++x) {
        ++n;
        plain_valid += std::isfinite(plain.at<float>(y, x));
        const float v = wide.at<float>(y, x);
        if (!std::isfinite(v)) continue;
        ++wide_valid;
        s2 += (v - c.d) * (v - c.d);
      }
    }
    EXPECT_EQ(plain_valid, 0);
    EXPECT_GT(wide_valid, kBandValid * n);
    EXPECT_LT(std::sqrt(s2 / std::max(wide_valid, 1)), kBandRmsPx);
    EXPECT_LT(RmsAgainst(wide, c.d, 0.9), kBandRmsPx);  // and the rest as good
  }
}

TEST(Disparity, BadInputIsAnError) {
  const cv::Mat a = Texture({64, 48}, 1), b = Texture({60, 48}, 2);
  EXPECT_THROW(ComputeDisparity(a, b, SgbmOptions{}), InputError);
  SgbmOptions o;
  o.num_disparities = 40;
  EXPECT_THROW(o.Check(), InputError);
  o = SgbmOptions{};
  o.block_size = 4;
  EXPECT_THROW(o.Check(), InputError);
  o = SgbmOptions{};
  o.highpass_sigma_px = -1;
  EXPECT_THROW(o.Check(), InputError);
  EXPECT_THROW(ParseBoard("9by6", 1), InputError);
  EXPECT_THROW(ParseBoard("9x6", -1), InputError);
}

TEST(VerticalParallax, RecoversAToeInField) {
  const cv::Mat left = Texture({480, 270}, 11);
  // Toe-in: v grows with x y; plus a horizontal disparity that varies across the image.
  auto v = [](double x, double y) { return 2.0 * ((x - 239.5) / 240) * ((y - 134.5) / 240) * 2; };
  const cv::Mat right = Warp(
      left, [](int x, int) { return 2.0 + 0.004 * x; }, [&](int x, int y) { return -v(x, y); });
  const CompensationMap c = FitVerticalParallax(left, right, 3);
  double worst = 0;
  for (int y = 30; y < 240; y += 10) {
    for (int x = 30; x < 450; x += 10) worst = std::max(worst, std::abs(c.At(x, y) - v(x, y)));
  }
  EXPECT_LT(worst, 0.05);
}

// The lm-to-camera map (calibration): from the linear model's frame back to the left camera.
TEST(LmToCamera, NearestRotationOfARotationIsItself) {
  const Eigen::Matrix3d r = geom::RotationXyzDeg({200, 10, 20});
  EXPECT_LT((NearestRotation(r) - r).norm(), 1e-12);
  EXPECT_LT((NearestRotation(1.3 * r) - r).norm(), 1e-12);  // scale removed
}

// An ideal converged pair (no distortion) and the linear model it implies: the lm frame maps
// back to the camera by an affine map to within the orthographic approximation over a site.
TEST(LmToCamera, LinearModelFrameMapsBackToTheCamera) {
  constexpr double kFpx = 6546, kZc = 499.82, kPhi = 7 * geom::kDegToRad;
  // Orthographic vs perspective over a 7.6 mm site and +-3 mm of depth: the image scale changes
  // by 3/500 across the depth, 0.02 mm at the site's edge.
  constexpr double kSiteTolMm = 0.03;
  PinholeStereo s;
  s.image_size = {960, 540};
  s.K1 = (cv::Mat_<double>(3, 3) << kFpx, 0, 480, 0, kFpx, 270, 0, 0, 1);
  s.K2 = s.K1.clone();
  s.D1 = cv::Mat::zeros(1, 5, CV_64F);
  s.D2 = s.D1.clone();
  // Right camera: its axis through (0, 0, zc) at 2 phi to the left one, its centre at +x.
  const Eigen::Matrix3d r =
      Eigen::AngleAxisd(2 * kPhi, Eigen::Vector3d::UnitY()).toRotationMatrix();
  const Eigen::Vector3d c(kZc * std::sin(2 * kPhi), 0, kZc * (1 - std::cos(2 * kPhi)));
  const Eigen::Vector3d t = -r * c;  // right_from_left: p_right = r p_left + t
  s.R = (cv::Mat_<double>(3, 3) << r(0, 0), r(0, 1), r(0, 2), r(1, 0), r(1, 1), r(1, 2), r(2, 0),
         r(2, 1), r(2, 2));
  s.T = (cv::Mat_<double>(3, 1) << t.x(), t.y(), t.z());
  auto project = [&](const Eigen::Vector3d& p, bool right) {
    const Eigen::Vector3d q = right ? Eigen::Vector3d(r * p + t) : p;
    return Eigen::Vector2d(kFpx * q.x() / q.z() + 480, kFpx * q.y() / q.z() + 270);
  };
  // Where the axes cross, and the linear model there.
  const Eigen::Vector3d a0(0, 0, kZc - 1), a1(0, 0, kZc + 1);
  LinearModel m;
  m.p_rho_x_mm_per_px = m.p_rho_y_mm_per_px = kZc / kFpx;
  m.cx_px = 480;
  m.cy_px = 270;
  m.width_px = 960;
  m.height_px = 540;
  m.h_rho_px_per_mm = ((project(a1, false).x() - project(a1, true).x()) -
                       (project(a0, false).x() - project(a0, true).x())) /
                      2;
  const LmToCamera map = FitLmToCamera(s, m, true, 3.0, cv::Rect(430, 220, 100, 100));
  EXPECT_NEAR(map.convergence_z_mm, kZc, 1e-6);  // the axes cross at (0, 0, zc) by construction
  EXPECT_LT(map.fit_rms_mm, kSiteTolMm);
  // Points of the site go there and back.
  for (const Eigen::Vector3d& p :
       {Eigen::Vector3d(map.convergence_z_mm * 0.003, 0.2, map.convergence_z_mm),
        Eigen::Vector3d(-1.5, 1.0, map.convergence_z_mm + 2)}) {
    const Eigen::Vector2d l = project(p, false), rr = project(p, true);
    const double d = l.x() - rr.x();
    Eigen::Vector3d q = m.Point(l.x(), l.y(), d, true);
    q.x() = (l.x() - 0.5 * d - m.cx_px) * m.p_rho_x_mm_per_px;
    EXPECT_LT((map.cam_left_from_lm * q - p).norm(), 3 * kSiteTolMm);
  }
  PinholeStereo empty;
  EXPECT_THROW(FitLmToCamera(empty, m, true), InputError);
}

}  // namespace
}  // namespace twin::pipeline
