#include "pipeline/stereo/disparity.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::pipeline {
namespace {

int SgbmMode(const std::string& mode) {
  if (mode == "sgbm") return cv::StereoSGBM::MODE_SGBM;
  if (mode == "3way") return cv::StereoSGBM::MODE_SGBM_3WAY;
  if (mode == "hh") return cv::StereoSGBM::MODE_HH;
  if (mode == "hh4") return cv::StereoSGBM::MODE_HH4;
  throw InputError(fmt::format("sgbm mode '{}' is not one of sgbm, 3way, hh, hh4", mode));
}

// The search must fit the rows it searches, and SGBM's buffers the memory limit: OpenCV throws
// from inside its parallel loop otherwise, which ends the process. The buffers, estimated from
// OpenCV 4.6's StereoSGBM: the full cost volume and its aggregate for the hh modes (two shorts
// per pixel and disparity), a few rows of them for sgbm and 3way.
void CheckSgbmFits(const cv::Size& image, const SgbmOptions& o) {
  const int width = image.width + (o.full_width ? std::max(0, o.min_disparity + o.num_disparities) +
                                                      std::max(0, -o.min_disparity)
                                                : 0);
  if (o.num_disparities >= width || std::abs(o.min_disparity) >= width) {
    throw InputError(fmt::format(
        "--min-disparity {} and --num-disparities {} do not fit the image's {} px rows: SGBM "
        "searches within a row",
        o.min_disparity, o.num_disparities, width));
  }
  const double cells = static_cast<double>(width) * o.num_disparities;
  const bool full_volume = o.mode == "hh" || o.mode == "hh4";
  const double mb = (full_volume ? cells * image.height * 4.0 : cells * 2.0 * 64) / 1e6;
  const double limit = io::MemoryLimitMb(0);
  if (mb > limit) {
    throw InputError(fmt::format(
        "SGBM ({}) with --num-disparities {} on {}x{} images needs about {:.0f} MB, above the "
        "memory limit of {:.0f} MB",
        o.mode, o.num_disparities, image.width, image.height, mb, limit));
  }
}

}  // namespace

cv::Mat HighPass(const cv::Mat& gray, double sigma_px) {
  cv::Mat blurred, out;
  cv::GaussianBlur(gray, blurred, cv::Size(), sigma_px, sigma_px, cv::BORDER_REPLICATE);
  cv::addWeighted(gray, 1.0, blurred, -1.0, 128.0, out, CV_8U);
  return out;
}

void SgbmOptions::Check() const {
  if (num_disparities <= 0 || num_disparities % 16 != 0) {
    throw InputError(fmt::format("--num-disparities must be a positive multiple of 16, got {}",
                                 num_disparities));
  }
  if (block_size < 1 || block_size % 2 == 0 || block_size > 51) {
    throw InputError(fmt::format("--block-size must be odd and in [1, 51], got {}", block_size));
  }
  if (p1 < 0 || p2 < 0 || (p2 != 0 && p2 <= p1)) {
    throw InputError(fmt::format("SGBM penalties need 0 <= P1 < P2, got P1={} P2={}", p1, p2));
  }
  if (uniqueness_ratio < 0 || uniqueness_ratio > 100) {
    throw InputError(fmt::format("--uniqueness must be in [0, 100], got {}", uniqueness_ratio));
  }
  if (speckle_window < 0 || speckle_range < 0)
    throw InputError("speckle window and range must be >= 0");
  SgbmMode(mode);
  if (!(highpass_sigma_px >= 0 && highpass_sigma_px <= 100)) {
    throw InputError(
        fmt::format("--highpass must be in [0, 100] px (0: off), got {}", highpass_sigma_px));
  }
  if (!(consistency_max_dn >= 0 && consistency_max_dn <= 255)) {
    throw InputError(fmt::format("--consistency must be in [0, 255] grey levels (0: off), got {}",
                                 consistency_max_dn));
  }
  if (consistency_max_dn > 0 && !(consistency_sigma_px > 0 && consistency_sigma_px <= 50)) {
    throw InputError(
        fmt::format("the consistency sigma must be in (0, 50] px, got {}", consistency_sigma_px));
  }
  if (refine && (refine_window < 3 || refine_window % 2 == 0 || refine_iterations < 1)) {
    throw InputError(
        fmt::format("refinement needs an odd window >= 3 and >= 1 iteration, got {} and {}",
                    refine_window, refine_iterations));
  }
}

cv::Mat ToGray8(const cv::Mat& image, const std::string& name) {
  if (image.depth() != CV_8U) throw InputError(fmt::format("{}: expected an 8-bit image", name));
  cv::Mat gray;
  switch (image.channels()) {
    case 1:
      return image;
    case 3:
      cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
      return gray;
    case 4:
      cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
      return gray;
    default:
      throw InputError(
          fmt::format("{}: expected 1, 3 or 4 channels, got {}", name, image.channels()));
  }
}

cv::Ptr<cv::StereoSGBM> MakeSgbm(const SgbmOptions& o) {
  o.Check();
  const int area = o.block_size * o.block_size;
  return cv::StereoSGBM::create(o.min_disparity, o.num_disparities, o.block_size,
                                o.p1 ? o.p1 : 8 * area, o.p2 ? o.p2 : 32 * area, o.disp12_max_diff,
                                0, o.uniqueness_ratio, o.speckle_window, o.speckle_range,
                                SgbmMode(o.mode));
}

cv::Mat ComputeDisparity(const cv::Mat& left, const cv::Mat& right, const SgbmOptions& o) {
  o.Check();
  if (left.size() != right.size()) {
    throw InputError(fmt::format("left and right images differ in size: {}x{} vs {}x{}", left.cols,
                                 left.rows, right.cols, right.rows));
  }
  cv::Mat l = ToGray8(left, "left image"), r = ToGray8(right, "right image");
  CheckSgbmFits(l.size(), o);
  const cv::Mat l_plain = l, r_plain = r;
  if (o.highpass_sigma_px > 0) {
    l = HighPass(l, o.highpass_sigma_px);
    r = HighPass(r, o.highpass_sigma_px);
  }
  const cv::Ptr<cv::StereoSGBM> sgbm = MakeSgbm(o);
  cv::Mat fixed;
  if (o.full_width) {
    const int pad_left = std::max(0, o.min_disparity + o.num_disparities);
    const int pad_right = std::max(0, -o.min_disparity);
    cv::Mat lw, rw, wide;
    cv::copyMakeBorder(l, lw, 0, 0, pad_left, pad_right, cv::BORDER_REPLICATE);
    cv::copyMakeBorder(r, rw, 0, 0, pad_left, pad_right, cv::BORDER_REPLICATE);
    sgbm->compute(lw, rw, wide);
    fixed = wide(cv::Rect(pad_left, 0, l.cols, l.rows));
  } else {
    sgbm->compute(l, r, fixed);  // CV_16S, 1/16 px; invalid = (min_disparity - 1) * 16
  }
  cv::Mat disparity(fixed.size(), CV_32F);
  const short invalid = static_cast<short>((o.min_disparity - 1) * 16);
  constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
  cv::parallel_for_(cv::Range(0, fixed.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const short* in = fixed.ptr<short>(y);
      float* out = disparity.ptr<float>(y);
      for (int x = 0; x < fixed.cols; ++x) out[x] = in[x] <= invalid ? kNaN : in[x] * (1.0f / 16);
    }
  });
  if (o.refine) {
    RefineDisparity(l, r, o.refine_window, o.refine_iterations, &disparity, o.refine_offset);
  }
  // On the images as taken: the high-pass removes the broad part of a sheen from what is matched,
  // not from what the surface did.
  if (o.consistency_max_dn > 0) {
    InvalidateInconsistent(l_plain, r_plain, o.consistency_sigma_px, o.consistency_max_dn,
                           &disparity);
  }
  if (o.fill_invalid) FillInvalidAlongRows(&disparity);
  return disparity;
}

void FillInvalidAlongRows(cv::Mat* disparity) {
  if (disparity->type() != CV_32F) throw InputError("filling: expected a float disparity");
  cv::parallel_for_(cv::Range(0, disparity->rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      float* d = disparity->ptr<float>(y);
      const int w = disparity->cols;
      for (int x = 0; x < w;) {
        if (std::isfinite(d[x])) {
          ++x;
          continue;
        }
        int end = x;
        while (end < w && !std::isfinite(d[end])) ++end;
        const bool has_left = x > 0, has_right = end < w;
        if (has_left || has_right) {
          const float v =
              has_left && has_right ? std::min(d[x - 1], d[end]) : (has_left ? d[x - 1] : d[end]);
          for (int i = x; i < end; ++i) d[i] = v;
        }
        x = end;
      }
    }
  });
}

void InvalidateInconsistent(const cv::Mat& left_gray, const cv::Mat& right_gray, double sigma_px,
                            double max_dn, cv::Mat* disparity) {
  const cv::Size size = disparity->size();
  if (disparity->type() != CV_32F || left_gray.size() != size || right_gray.size() != size)
    throw InputError("consistency check: expected a float disparity the size of both images");
  cv::Mat lf, rf;
  left_gray.convertTo(lf, CV_32F);
  right_gray.convertTo(rf, CV_32F);
  cv::Mat map_x(size, CV_32F), map_y(size, CV_32F), valid(size, CV_32F);
  for (int y = 0; y < size.height; ++y) {
    const float* d = disparity->ptr<float>(y);
    auto* mx = map_x.ptr<float>(y);
    auto* my = map_y.ptr<float>(y);
    auto* v = valid.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      const bool ok = std::isfinite(d[x]) && x - d[x] >= 0 && x - d[x] <= size.width - 1;
      mx[x] = ok ? x - d[x] : 0;
      my[x] = static_cast<float>(y);
      v[x] = ok ? 1 : 0;
    }
  }
  cv::Mat warped;
  cv::remap(rf, warped, map_x, map_y, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
  // The mean residual over the pixels with a disparity: sum(v e) / sum(v) under the Gaussian.
  cv::Mat residual = (lf - warped).mul(valid), sum_e, sum_v;
  cv::GaussianBlur(residual, sum_e, cv::Size(), sigma_px, sigma_px, cv::BORDER_CONSTANT);
  cv::GaussianBlur(valid, sum_v, cv::Size(), sigma_px, sigma_px, cv::BORDER_CONSTANT);
  constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
  const auto limit = static_cast<float>(max_dn);
  for (int y = 0; y < size.height; ++y) {
    float* d = disparity->ptr<float>(y);
    const float* e = sum_e.ptr<float>(y);
    const float* w = sum_v.ptr<float>(y);
    const float* v = valid.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      if (v[x] > 0 && std::abs(e[x]) > limit * w[x]) d[x] = kNaN;
    }
  }
}

void RefineDisparity(const cv::Mat& left_gray, const cv::Mat& right_gray, int window,
                     int iterations, cv::Mat* disparity, bool offset) {
  // Each window pixel i is warped by its own disparity d_i (so one remap serves all windows) and
  // its residual moved to the centre's disparity d by the first-order term:
  //   e_i(d) = e_i(d_i) + (d - d_i) g_i,  e = left - right(x - d),  g = d right / dx.
  // The Gauss-Newton step of sum_i e_i(d + delta)^2 then gives the new disparity in closed form,
  //   d + delta = (sum d_i g_i^2 - sum e_i(d_i) g_i) / sum g_i^2,
  // three box filters per iteration, stable because it averages the window. With `offset`, the
  // views may differ by a brightness c per window (a sheen that moves with the viewpoint):
  // least squares of sum_i (e_i(d) - c)^2 over (d, c), with E = sum (e_i - d_i g_i), G = sum g_i
  // and n valid pixels, adds E G / n above and subtracts G^2 / n below; three more box filters.
  cv::Mat lf, rf, grad;
  left_gray.convertTo(lf, CV_32F);
  right_gray.convertTo(rf, CV_32F);
  cv::Sobel(rf, grad, CV_32F, 1, 0, 3, 1.0 / 8);  // d right / dx, per pixel
  const cv::Size size = lf.size();
  cv::Mat map_x(size, CV_32F), map_y(size, CV_32F);
  cv::Mat warped, gwarped, eg(size, CV_32F), gg(size, CV_32F), dgg(size, CV_32F), sum_eg, sum_gg,
      sum_dgg;
  cv::Mat ones, g1, e1, sum_ones, sum_g, sum_e;
  if (offset) {
    ones.create(size, CV_32F);
    g1.create(size, CV_32F);
    e1.create(size, CV_32F);
  }
  cv::Mat& d = *disparity;
  const cv::Size box(window, window);
  for (int it = 0; it < iterations; ++it) {
    for (int y = 0; y < size.height; ++y) {
      const float* dp = d.ptr<float>(y);
      float* mx = map_x.ptr<float>(y);
      float* my = map_y.ptr<float>(y);
      for (int x = 0; x < size.width; ++x) {
        mx[x] = static_cast<float>(x) - (std::isfinite(dp[x]) ? dp[x] : 0.0f);
        my[x] = static_cast<float>(y);
      }
    }
    cv::remap(rf, warped, map_x, map_y, cv::INTER_CUBIC, cv::BORDER_REPLICATE);
    cv::remap(grad, gwarped, map_x, map_y, cv::INTER_CUBIC, cv::BORDER_REPLICATE);
    for (int y = 0; y < size.height; ++y) {
      const float* l = lf.ptr<float>(y);
      const float* w = warped.ptr<float>(y);
      const float* g = gwarped.ptr<float>(y);
      const float* dp = d.ptr<float>(y);
      float* a = eg.ptr<float>(y);
      float* b = gg.ptr<float>(y);
      float* c = dgg.ptr<float>(y);
      for (int x = 0; x < size.width; ++x) {
        const bool valid = std::isfinite(dp[x]);
        const float gx = valid ? g[x] : 0.0f;
        a[x] = valid ? (l[x] - w[x]) * gx : 0.0f;
        b[x] = gx * gx;
        c[x] = valid ? dp[x] * gx * gx : 0.0f;
      }
      if (offset) {
        float* n = ones.ptr<float>(y);
        float* gs = g1.ptr<float>(y);
        float* es = e1.ptr<float>(y);
        for (int x = 0; x < size.width; ++x) {
          const bool valid = std::isfinite(dp[x]);
          n[x] = valid ? 1.0f : 0.0f;
          gs[x] = valid ? g[x] : 0.0f;
          es[x] = valid ? l[x] - w[x] - dp[x] * g[x] : 0.0f;
        }
      }
    }
    cv::boxFilter(eg, sum_eg, CV_32F, box, cv::Point(-1, -1), false);
    cv::boxFilter(gg, sum_gg, CV_32F, box, cv::Point(-1, -1), false);
    cv::boxFilter(dgg, sum_dgg, CV_32F, box, cv::Point(-1, -1), false);
    if (offset) {
      cv::boxFilter(ones, sum_ones, CV_32F, box, cv::Point(-1, -1), false);
      cv::boxFilter(g1, sum_g, CV_32F, box, cv::Point(-1, -1), false);
      cv::boxFilter(e1, sum_e, CV_32F, box, cv::Point(-1, -1), false);
    }
    for (int y = 0; y < size.height; ++y) {
      float* dp = d.ptr<float>(y);
      const float* a = sum_eg.ptr<float>(y);
      const float* b = sum_gg.ptr<float>(y);
      const float* c = sum_dgg.ptr<float>(y);
      const float* n = offset ? sum_ones.ptr<float>(y) : nullptr;
      const float* gs = offset ? sum_g.ptr<float>(y) : nullptr;
      const float* es = offset ? sum_e.ptr<float>(y) : nullptr;
      for (int x = 0; x < size.width; ++x) {
        if (!std::isfinite(dp[x])) continue;
        float num = c[x] - a[x], den = b[x];
        if (offset) {
          if (n[x] < 3) continue;
          num += es[x] * gs[x] / n[x];
          den -= gs[x] * gs[x] / n[x];
        }
        if (den < 1e-3f * window * window) continue;
        const float refined = num / den;
        if (std::abs(refined - dp[x]) < 1.0f) dp[x] = refined;
      }
    }
  }
}

}  // namespace twin::pipeline
