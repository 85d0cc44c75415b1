#include "pipeline/registration/masked_cloud.hpp"

#include <cmath>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/labels.hpp"

namespace twin::pipeline {

io::ColoredCloud MaskedCloud(const LinearModel& m, const cv::Mat& disparity, const cv::Mat& labels,
                             const MaskOptions& o) {
  if (labels.type() != CV_8UC1) {
    throw InputError("label image: must be 8-bit single-channel class ids");
  }
  if (disparity.type() != CV_32FC1) {
    throw InputError("disparity: must be float32 single-channel pixels (x_left - x_right)");
  }
  if (labels.size() != disparity.size()) {
    throw InputError(fmt::format("label image is {}x{} but the disparity is {}x{}", labels.cols,
                                 labels.rows, disparity.cols, disparity.rows));
  }
  const cv::Mat z = DepthMap(m, disparity, o.compensate);
  std::array<Eigen::Matrix<uint8_t, 3, 1>, 256> colour{};
  std::array<bool, 256> known{};
  for (const io::LabelClass& c : io::LabelTable()) {
    colour[c.id] = io::LabelColor8(c.id);
    known[c.id] = c.id != 0;
  }
  io::ColoredCloud cloud;
  for (int y = 0; y < z.rows; ++y) {
    const float* zr = z.ptr<float>(y);
    const float* dr = disparity.ptr<float>(y);
    const uint8_t* lr = labels.ptr<uint8_t>(y);
    for (int x = 0; x < z.cols; ++x) {
      if (!known[lr[x]] || !std::isfinite(zr[x])) continue;
      const double col = LmColumnPx(x, dr[x], o.deshear);
      cloud.points_mm.emplace_back(static_cast<float>((col - m.cx_px) * m.p_rho_x_mm_per_px),
                                   static_cast<float>((y - m.cy_px) * m.p_rho_y_mm_per_px), zr[x]);
      cloud.rgb.push_back(colour[lr[x]]);
      cloud.labels.push_back(lr[x]);
    }
  }
  return cloud;
}

}  // namespace twin::pipeline
