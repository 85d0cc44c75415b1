// The plate's absolute distance from images at known stage heights (MeasureStageDistance),
// against synthetic views made by exact plane-to-image homographies of a known camera: no
// renderer, so the ground truth is the construction itself.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/calibration/stage_distance.hpp"
#include "pipeline/io/errors.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;

constexpr double kStageDistanceTolMm = 0.05;  // half the 0.10 mm end to end
constexpr double kVertexTolPx = 2.0;

struct Views {
  std::vector<cv::Mat> images;
  std::vector<double> heights_mm;
  Eigen::Vector2d vertex_px;  // where the stage's direction vanishes, exact
};

// A camera of f = 6546 px (960 x 540) turned by 7 degrees from the plate's normal, the plate at
// `distance_mm - h` along its normal for each h; the plate's texture is blurred noise (a speckle
// of about 0.2 mm), band-limited so that bilinear sampling renders it faithfully.
Views MakeViews(double distance_mm, const std::vector<double>& heights_mm, double noise = 0.004) {
  const cv::Size size(960, 540);
  Eigen::Matrix3d k;
  k << 6546, 0, 479.5, 0, 6546, 269.5, 0, 0, 1;
  const Eigen::Matrix3d r = Eigen::AngleAxisd(7 * M_PI / 180, Eigen::Vector3d::UnitY()).matrix();
  constexpr double kTexelMm = 0.04;
  const cv::Size texels(2500, 1600);  // 100 x 64 mm, more than the 78 x 45 mm the camera sees
  cv::Mat texture(texels, CV_32F);
  cv::RNG rng(7);
  rng.fill(texture, cv::RNG::UNIFORM, 0.0, 1.0);
  cv::GaussianBlur(texture, texture, cv::Size(0, 0), 2.5);
  cv::normalize(texture, texture, 0.1, 0.9, cv::NORM_MINMAX);
  // texel -> plate mm, the texture centred where the optical axis meets the plate at distance_mm
  const Eigen::Vector3d axis = r.transpose() * Eigen::Vector3d::UnitZ();
  const double x0 = distance_mm * axis.x() / axis.z();
  Eigen::Matrix3d plate_from_texel;
  plate_from_texel << kTexelMm, 0, x0 - kTexelMm * texels.width / 2.0, 0, kTexelMm,
      -kTexelMm * texels.height / 2.0, 0, 0, 1;
  Views v;
  for (double h : heights_mm) {
    Eigen::Matrix3d plane;  // plate (X, Y, 1) -> camera, the plate at (X, Y, D - h)
    plane.col(0) = r.col(0);
    plane.col(1) = r.col(1);
    plane.col(2) = r * Eigen::Vector3d(0, 0, distance_mm - h);
    const Eigen::Matrix3d m = k * plane * plate_from_texel;
    cv::Mat mcv, img;
    cv::eigen2cv(m, mcv);
    cv::warpPerspective(texture, img, mcv, size, cv::INTER_LINEAR);
    cv::Mat n(size, CV_32F), grey;
    rng.fill(n, cv::RNG::NORMAL, 0.0, noise);
    cv::Mat(img + n).convertTo(grey, CV_8U, 255);  // what a camera gives
    v.images.push_back(grey);
    v.heights_mm.push_back(h);
  }
  const Eigen::Vector3d vp = k * r * Eigen::Vector3d::UnitZ();
  v.vertex_px = vp.hnormalized();
  return v;
}

std::vector<double> Heights(double step_mm, int count) {
  std::vector<double> h;
  for (int i = 0; i < count; ++i) h.push_back(step_mm * i);
  return h;
}

TEST(StageDistance, RecoversThePlateDistanceFromThirtyMillimetresOfTravel) {
  const Views v = MakeViews(515.0, Heights(3, 11));
  const pipeline::StageDistance d = pipeline::MeasureStageDistance(v.images, v.heights_mm);
  std::printf(
      "distance %.4f mm (error %+.4f), vertex (%.2f, %.2f) px (exact %.2f, %.2f), rms %.4f\n",
      d.distance_mm, d.distance_mm - 515.0, d.vertex_px.x(), d.vertex_px.y(), v.vertex_px.x(),
      v.vertex_px.y(), d.rms_px);
  EXPECT_NEAR(d.distance_mm, 515.0, kStageDistanceTolMm);
  EXPECT_NEAR(d.vertex_px.x(), v.vertex_px.x(), kVertexTolPx);
  EXPECT_NEAR(d.vertex_px.y(), v.vertex_px.y(), kVertexTolPx);
  EXPECT_EQ(d.reference, 5u);  // the median height
  EXPECT_GT(d.min_correlation, 0.99);
  EXPECT_LT(d.rms_px, 0.01);
}

// The order of the images does not matter, nor where the stage's zero is.
TEST(StageDistance, ImagesInAnyOrderAndAnOffsetZero) {
  Views v = MakeViews(515.0, Heights(3, 11));
  std::reverse(v.images.begin(), v.images.end());
  std::reverse(v.heights_mm.begin(), v.heights_mm.end());
  for (double& h : v.heights_mm) h -= 12;  // the same plate positions, heights -12 ... 18 mm
  const pipeline::StageDistance d = pipeline::MeasureStageDistance(v.images, v.heights_mm);
  EXPECT_NEAR(d.distance_mm, 515.0 - 12, kStageDistanceTolMm);
}

TEST(StageDistance, RefusesInputThatCannotGiveADistance) {
  const Views v = MakeViews(515.0, Heights(3, 4));
  auto refused = [](const std::vector<cv::Mat>& images, const std::vector<double>& heights,
                    const std::string& says) {
    try {
      pipeline::MeasureStageDistance(images, heights, {}, "stage.yaml");
      ADD_FAILURE() << "accepted; expected: " << says;
    } catch (const InputError& e) {
      EXPECT_THAT(e.what(), HasSubstr("stage.yaml"));
      EXPECT_THAT(e.what(), HasSubstr(says));
    }
  };
  refused(v.images, {0, 3, 6}, "4 images but 3 heights");
  refused(v.images, {2, 2, 2, 2}, "three or more heights");
  std::vector<cv::Mat> other = v.images;
  other[1] = cv::Mat(v.images[0].size(), CV_8U);
  cv::randu(other[1], 0, 256);  // another plate entirely
  refused(other, v.heights_mm, "does not register");
  other = v.images;
  other[2] = cv::Mat(270, 480, CV_8U, cv::Scalar(128));
  refused(other, v.heights_mm, "of another size");
  other = v.images;
  other[0] = cv::Mat(v.images[0].size(), CV_32F, cv::Scalar(0.5));
  refused(other, v.heights_mm, "expected an 8-bit image");
}

}  // namespace
}  // namespace twin
