// The renderer's images and ground truth against exact geometry (issue: the rendering twin).
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <numbers>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>

#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "sim/objects.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "test_scenes.hpp"
#include "test_util.hpp"
#include "validation/render/render_files.hpp"

namespace twin {
namespace {

using testing::FrontoParallelPlate;
using testing::ReadTestScene;
using testing::TempDir;
using testing::TestData;
using testing::WriteText;

constexpr double kCornerRmsTolPx = 0.1;    // the bound for detected vs true corners
constexpr double kDisparityTolPx = 1e-3;   // GT disparity vs reprojected GT depth
constexpr double kPlateDepthTolMm = 1e-4;  // rendered vs analytic plate depth
constexpr double kNormalTol = 1e-6;

struct Camera {
  cv::Mat K, dist;
  int width = 0, height = 0;
};

struct RenderedFrame {
  cv::Mat left, right, depth_left, disparity, vparallax, labels_left, normals_left;
  Camera cam[2];
  cv::Matx44d right_from_left, left_from_rig;
  nlohmann::json poses;
};

cv::Matx44d ToMatx(const nlohmann::json& m) {
  cv::Matx44d out;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) out(r, c) = m.at(r).at(c).get<double>();
  }
  return out;
}

// Renders frame 0 of the scene file `scene` through the CLI's code path and reads every file back.
RenderedFrame RenderSceneFile(const std::filesystem::path& scene,
                              const std::vector<std::string>& overrides = {}) {
  TempDir dir;
  validation::RenderArgs args;
  args.scene.scene = scene;
  args.scene.overrides = overrides;
  args.out_dir = dir / "out";
  validation::RunRender(args, [](const std::string&) {});
  const auto f = dir / "out" / "frame_0000";
  RenderedFrame r;
  r.left = cv::imread((f / "left.png").string(), cv::IMREAD_COLOR);
  r.right = cv::imread((f / "right.png").string(), cv::IMREAD_COLOR);
  r.depth_left = cv::imread((f / "depth_left.tiff").string(), cv::IMREAD_UNCHANGED);
  r.disparity = cv::imread((f / "disparity_left.tiff").string(), cv::IMREAD_UNCHANGED);
  r.vparallax = cv::imread((f / "vparallax_left.tiff").string(), cv::IMREAD_UNCHANGED);
  r.labels_left = cv::imread((f / "labels_left.png").string(), cv::IMREAD_UNCHANGED);
  r.normals_left = cv::imread((f / "normals_left.tiff").string(), cv::IMREAD_UNCHANGED);
  const nlohmann::json cams = io::ReadJson(f / "cameras.json");
  const char* names[2] = {"left", "right"};
  for (int c = 0; c < 2; ++c) {
    const auto& j = cams.at(names[c]);
    r.cam[c].K = cv::Mat(3, 3, CV_64F);
    for (int i = 0; i < 3; ++i) {
      for (int k = 0; k < 3; ++k) r.cam[c].K.at<double>(i, k) = j.at("K").at(i).at(k).get<double>();
    }
    r.cam[c].dist = cv::Mat(1, 5, CV_64F);
    for (int i = 0; i < 5; ++i) r.cam[c].dist.at<double>(i) = j.at("dist").at(i).get<double>();
    r.cam[c].width = j.at("width");
    r.cam[c].height = j.at("height");
  }
  r.right_from_left = ToMatx(cams.at("right_from_left"));
  r.left_from_rig = ToMatx(cams.at("left_from_rig"));
  r.poses = io::ReadJson(f / "poses.json");
  EXPECT_FALSE(r.left.empty());
  EXPECT_EQ(r.depth_left.type(), CV_32F);
  EXPECT_EQ(r.normals_left.type(), CV_32FC3);
  return r;
}

// RenderSceneFile of the scene text `scene_yaml`, written to a file first.
RenderedFrame RenderScene(const std::string& scene_yaml,
                          const std::vector<std::string>& overrides = {}) {
  TempDir dir;
  WriteText(dir / "scene.yaml", scene_yaml);
  return RenderSceneFile(dir / "scene.yaml", overrides);
}

std::vector<cv::Point2d> Project(const std::vector<cv::Point3d>& pts,
                                 const cv::Matx44d& cam_from_obj, const Camera& cam) {
  const cv::Matx33d r = cam_from_obj.get_minor<3, 3>(0, 0);
  cv::Vec3d rvec;
  cv::Rodrigues(r, rvec);
  const cv::Vec3d t(cam_from_obj(0, 3), cam_from_obj(1, 3), cam_from_obj(2, 3));
  std::vector<cv::Point2d> px;
  cv::projectPoints(pts, rvec, t, cam.K, cam.dist, px);
  return px;
}

// Detected corners (OpenCV sub-pixel finder) vs the true corners projected through the files.
double CornerRms(const RenderedFrame& r, int side) {
  const cv::Mat& img = side == 0 ? r.left : r.right;
  cv::Mat gray;
  cv::cvtColor(img, gray, cv::COLOR_BGR2GRAY);
  std::vector<cv::Point2f> found;
  EXPECT_TRUE(cv::findChessboardCorners(gray, cv::Size(11, 8), found)) << "side " << side;
  if (found.size() != 88u) return 1e9;
  cv::cornerSubPix(gray, found, cv::Size(11, 11), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 100, 1e-4));
  std::vector<cv::Point3d> corners;
  for (const Eigen::Vector3d& c : sim::CheckerboardCorners(12, 9, 2.5))
    corners.emplace_back(c.x(), c.y(), c.z());
  cv::Matx44d cam_from_board = ToMatx(r.poses.at("cam_left_from_board"));
  if (side == 1) cam_from_board = r.right_from_left * cam_from_board;
  const std::vector<cv::Point2d> truth = Project(corners, cam_from_board, r.cam[side]);
  // Match by nearest neighbour: the detector's ordering convention is not the board's.
  double sum2 = 0;
  for (const cv::Point2f& f : found) {
    double best = 1e18;
    for (const cv::Point2d& t : truth) best = std::min(best, std::hypot(f.x - t.x, f.y - t.y));
    EXPECT_LT(best, 2.0);
    sum2 += best * best;
  }
  return std::sqrt(sum2 / found.size());
}

TEST(Checkerboard, CornersLieWhereTheFilesProjectThemWithoutDistortion) {
  const RenderedFrame r = RenderSceneFile(TestData("scenes/checkerboard.yaml"));
  for (int side = 0; side < 2; ++side) {
    const double rms = CornerRms(r, side);
    RecordProperty(side == 0 ? "rms_left_px" : "rms_right_px", std::to_string(rms));
    EXPECT_LT(rms, kCornerRmsTolPx) << "side " << side;
  }
}

TEST(Checkerboard, CornersLieWhereTheFilesProjectThemWithDistortion) {
  // About 10 px of barrel-free pincushion at the frame's edge plus tangential terms.
  const RenderedFrame r =
      RenderSceneFile(TestData("scenes/checkerboard.yaml"),
                      {"rig.distortion={k1: 4.0, k2: -20.0, k3: 0, p1: 0.002, p2: -0.001}"});
  for (int side = 0; side < 2; ++side) {
    const double rms = CornerRms(r, side);
    RecordProperty(side == 0 ? "rms_left_px" : "rms_right_px", std::to_string(rms));
    EXPECT_LT(rms, kCornerRmsTolPx) << "side " << side;
  }
}

// Undistorts (u, v), lifts to depth z, moves to the right camera and projects: the disparity and
// vertical parallax of that point, computed with OpenCV from the files alone.
void CheckDisparityAgainstDepth(const RenderedFrame& r) {
  std::vector<cv::Point2d> px;
  std::vector<float> z;
  for (int y = 0; y < r.depth_left.rows; ++y) {
    for (int x = 0; x < r.depth_left.cols; ++x) {
      if (!std::isfinite(r.disparity.at<float>(y, x))) continue;
      ASSERT_TRUE(std::isfinite(r.depth_left.at<float>(y, x))) << x << "," << y;
      px.emplace_back(x, y);
      z.push_back(r.depth_left.at<float>(y, x));
    }
  }
  // Most of the frame sees a surface that the right camera sees too.
  ASSERT_GT(px.size(), static_cast<size_t>(0.9 * r.depth_left.total()));
  std::vector<cv::Point2d> norm;
  cv::undistortPoints(
      px, norm, r.cam[0].K, r.cam[0].dist, cv::noArray(), cv::noArray(),
      cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 200, 1e-15));
  std::vector<cv::Point3d> p_left(px.size());
  for (size_t i = 0; i < px.size(); ++i) p_left[i] = {norm[i].x * z[i], norm[i].y * z[i], z[i]};
  const std::vector<cv::Point2d> right = Project(p_left, r.right_from_left, r.cam[1]);
  double worst_d = 0, worst_v = 0;
  for (size_t i = 0; i < px.size(); ++i) {
    const auto x = static_cast<int>(px[i].x), y = static_cast<int>(px[i].y);
    worst_d = std::max(worst_d, std::abs(r.disparity.at<float>(y, x) - (px[i].x - right[i].x)));
    worst_v = std::max(worst_v, std::abs(r.vparallax.at<float>(y, x) - (right[i].y - px[i].y)));
  }
  EXPECT_LT(worst_d, kDisparityTolPx);
  EXPECT_LT(worst_v, kDisparityTolPx);
}

TEST(GroundTruth, DisparityAgreesWithReprojectedDepth) {
  CheckDisparityAgainstDepth(RenderScene(sim::DefaultSceneText()));
}

TEST(GroundTruth, DisparityAgreesWithReprojectedDepthUnderDistortion) {
  CheckDisparityAgainstDepth(RenderScene(
      sim::DefaultSceneText(), {"rig.distortion.k1=3.0", "rig.distortion.p1=0.001",
                                "rig.distortion_right.k1=-2.0", "rig.distortion_right.p2=0.002"}));
}

TEST(GroundTruth, FrontoParallelPlateDepthIsAnalytic) {
  for (const std::string dist : {"{k1: 0}", "{k1: 3.0, k2: -10.0, p1: 0.001, p2: 0.001}"}) {
    const double d = 503.25;
    const RenderedFrame r = RenderSceneFile(TestData("scenes/fronto_parallel_plate.yaml"),
                                            FrontoParallelPlate(d, dist));
    double worst = 0, worst_n = 0;
    for (int y = 0; y < r.depth_left.rows; ++y) {
      for (int x = 0; x < r.depth_left.cols; ++x) {
        const float z = r.depth_left.at<float>(y, x);
        ASSERT_TRUE(std::isfinite(z)) << "the plate fills the view; " << x << "," << y;
        worst = std::max(worst, std::abs(z - d));
        // The file holds (x, y, z); cv::imread turns 3-channel TIFFs from RGB into BGR order.
        const cv::Vec3f bgr = r.normals_left.at<cv::Vec3f>(y, x);
        worst_n =
            std::max(worst_n, cv::norm(cv::Vec3d(bgr[2], bgr[1], bgr[0]) - cv::Vec3d(0, 0, -1)));
      }
    }
    EXPECT_LT(worst, kPlateDepthTolMm) << dist;
    EXPECT_LT(worst_n, kNormalTol) << dist;
  }
}

TEST(GroundTruth, LabelsOfTheSkullStandInArePresent) {
  const RenderedFrame r = RenderScene(sim::DefaultSceneText());
  std::array<int, 256> counts{};
  for (int y = 0; y < r.labels_left.rows; ++y) {
    for (int x = 0; x < r.labels_left.cols; ++x) ++counts[r.labels_left.at<uint8_t>(y, x)];
  }
  for (int c = 1; c <= 6; ++c) EXPECT_GT(counts[c], 50) << "class " << c;
  for (int c = 7; c < 256; ++c) EXPECT_EQ(counts[c], 0) << "class " << c;
}

TEST(Meshes, ImageTextureAndLabelsByMaterialOfAnObjFile) {
  TempDir dir;
  // A 40 x 40 mm quad: left half material "bone", right half "suture"; UVs span the texture.
  WriteText(dir / "quad.mtl", "newmtl bone\nKd 1 1 1\nnewmtl suture\nKd 1 1 1\n");
  WriteText(dir / "quad.obj",
            "mtllib quad.mtl\n"
            "v -20 -20 0\nv 0 -20 0\nv 0 20 0\nv -20 20 0\nv 20 -20 0\nv 20 20 0\n"
            "vt 0 0\nvt 0.5 0\nvt 0.5 1\nvt 0 1\nvt 1 0\nvt 1 1\n"
            "usemtl bone\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
            "usemtl suture\nf 2/2 5/5 6/6\nf 2/2 6/6 3/3\n");
  // Texture: top half red, bottom half blue (image rows; v = 1 is the top).
  cv::Mat tex(64, 64, CV_8UC3, cv::Scalar(255, 0, 0));
  tex.rowRange(0, 32).setTo(cv::Scalar(0, 0, 255));
  cv::imwrite((dir / "tex.png").string(), tex);
  const RenderedFrame r =
      RenderSceneFile(TestData("scenes/textured_quad.yaml"),
                      {"objects.0.path=" + (dir / "quad.obj").string(),
                       "objects.0.material.image=" + (dir / "tex.png").string()});
  // The quad's +x is the rig's +x (image right); its +y is the rig's -y (image up).
  const int cy = 269, cx = 479;
  EXPECT_EQ(r.labels_left.at<uint8_t>(cy, cx - 100), 5);
  EXPECT_EQ(r.labels_left.at<uint8_t>(cy, cx + 100), 2);
  const cv::Vec3b up = r.left.at<cv::Vec3b>(cy - 100, cx),
                  down = r.left.at<cv::Vec3b>(cy + 100, cx);
  EXPECT_GT(up[2], 100);  // red above
  EXPECT_LT(up[0], 10);
  EXPECT_GT(down[0], 100);  // blue below
  EXPECT_LT(down[2], 10);
}

bool SameBytes(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), a.cols * a.elemSize()) != 0) return false;
  }
  return true;
}

void ExpectSameFrames(const sim::Frame& a, const sim::Frame& b) {
  for (int c = 0; c < 2; ++c) {
    EXPECT_TRUE(SameBytes(a.camera[c].rgb, b.camera[c].rgb)) << "rgb " << c;
    EXPECT_TRUE(SameBytes(a.camera[c].depth_mm, b.camera[c].depth_mm)) << "depth " << c;
    EXPECT_TRUE(SameBytes(a.camera[c].labels, b.camera[c].labels)) << "labels " << c;
    EXPECT_TRUE(SameBytes(a.camera[c].normals, b.camera[c].normals)) << "normals " << c;
  }
  EXPECT_TRUE(SameBytes(a.disparity_left, b.disparity_left));
  EXPECT_TRUE(SameBytes(a.vparallax_left, b.vparallax_left));
}

TEST(Determinism, SameImagesForOneAndTwoThreads) {
  for (const std::vector<std::string>& extra :
       {std::vector<std::string>{},
        std::vector<std::string>{"render.samples_per_pixel=4", "rig.defocus.enabled=true",
                                 "rig.sensor.binning=4", "rig.distortion.k1=2.0",
                                 "render.shadows=true"}}) {
    std::vector<std::string> one = extra, two = extra;
    one.push_back("render.threads=1");
    two.push_back("render.threads=2");
    const sim::Frame a = sim::MakeEmbreeRenderer(sim::LoadDefaultScene(one))->Render(0);
    const sim::Frame b = sim::MakeEmbreeRenderer(sim::LoadDefaultScene(two))->Render(0);
    ExpectSameFrames(a, b);
    // And noise differs between frames but not between runs.
    const sim::Frame c = sim::MakeEmbreeRenderer(sim::LoadDefaultScene(two))->Render(1);
    EXPECT_FALSE(SameBytes(a.left().rgb, c.left().rgb));
  }
}

// The bench's floors cast exactly the render's chief rays: a ray hits in a floor where the
// render has a depth, in both layouts. A small plate and distortion, so that some rays miss and
// some are not invertible.
TEST(RawFloor, CastsTheChiefRaysOfTheRender) {
  const sim::Scene scene =
      sim::LoadDefaultScene({"objects.1.size_mm=[30, 20]", "rig.distortion.k1=0.8"});
  auto renderer = sim::MakeEmbreeRenderer(scene);
  sim::Frame frame;
  renderer->Render(0, &frame);
  size_t with_depth = 0, pixels = 0;
  for (const sim::CameraImages* view : {&frame.left(), &frame.right()}) {
    const cv::Mat& depth = view->depth_mm;
    pixels += depth.total();
    for (int y = 0; y < depth.rows; ++y) {
      for (int x = 0; x < depth.cols; ++x) with_depth += std::isfinite(depth.at<float>(y, x));
    }
  }
  ASSERT_GT(with_depth, pixels / 20);
  ASSERT_LT(with_depth, pixels - pixels / 20);  // the precondition: hits and misses
  EXPECT_EQ(renderer->TraceRawPrimaryRays(0), with_depth);
  const std::optional<size_t> soa = renderer->TraceRawPrimaryRaysSoa(0);
  ASSERT_TRUE(soa.has_value());
  EXPECT_EQ(*soa, with_depth);
}

// DESIGN.md's numbers from first principles, measured on the ground truth.
TEST(DesignNumbers, DisparityPerMillimetreAndVerticalParallax) {
  const sim::Scene scene =
      sim::ParseScene(ReadTestScene("plate_stage_step.yaml"), "design.yaml", ".", {});
  auto renderer = sim::MakeEmbreeRenderer(scene);
  const sim::Frame at = renderer->Render(0), deeper = renderer->Render(1);
  const sim::StereoRig& rig = renderer->rig();
  const sim::Intrinsics& in = rig.intrinsics(sim::Side::kLeft);
  // Along the axis: d(disparity)/dz = -2 f_px sin(phi) / d_w (closed form at the convergence
  // point).
  const double closed = -2 * in.fx_px * std::sin(rig.phi_rad()) / rig.working_distance_mm();
  const double measured =
      deeper.disparity_left.at<float>(269, 479) - at.disparity_left.at<float>(269, 479);
  RecordProperty("disparity_px_per_mm", std::to_string(measured));
  EXPECT_NEAR(measured, closed, 0.01);
  EXPECT_NEAR(std::abs(measured), 3.17, 0.01);  // DESIGN.md's "about 2.4" does not hold
  // Vertical parallax at rig points on the plate at the convergence distance.
  const Eigen::Isometry3d left_from_rig = rig.rig_from_cam(sim::Side::kLeft).inverse();
  auto vpar_at = [&](double x, double y) {
    Eigen::Vector2d px;
    EXPECT_TRUE(sim::ProjectToPixel(
        in, left_from_rig * Eigen::Vector3d(x, y, rig.convergence_distance_mm()), &px));
    return std::abs(at.vparallax_left.at<float>(static_cast<int>(std::lround(px.y())),
                                                static_cast<int>(std::lround(px.x()))));
  };
  const double v_10_10 = vpar_at(10, 10), v_20_10 = vpar_at(20, 10);
  const double v_corner = std::abs(at.vparallax_left.at<float>(0, 0));
  RecordProperty("vparallax_10_10_px", std::to_string(v_10_10));
  RecordProperty("vparallax_20_10_px", std::to_string(v_20_10));
  RecordProperty("vparallax_corner_px", std::to_string(v_corner));
  std::printf(
      "disparity per mm %.4f px (closed form %.4f); vertical parallax (10,10) %.4f px, (20,10) "
      "%.4f px, "
      "corner %.4f px\n",
      measured, closed, v_10_10, v_20_10, v_corner);
  // Parallax grows with x*y: doubling x doubles it.
  EXPECT_NEAR(v_20_10 / v_10_10, 2.0, 0.05);
  EXPECT_GT(v_corner, 3.0);
}

}  // namespace
}  // namespace twin
