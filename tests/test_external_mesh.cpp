// External skull meshes: any format, any frame and units, placed and textured from landmarks.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <chrono>

#include "fmt/format.h"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "sim/skull.hpp"
#include "test_util.hpp"

namespace twin::sim {
namespace {

using ::testing::HasSubstr;
using twin::testing::ReadTestScene;
using twin::testing::TempDir;
using twin::testing::WriteText;

constexpr double kPlacementTolMm = 2e-3;  // float vertices in micrometres

struct ForeignMesh {
  Eigen::Isometry3d mesh_from_skull;  // in the mesh's units (um)
  Eigen::Vector3d bregma, lambda, dorsal;
};

// The procedural skull moved into an arbitrary frame and into micrometres.
ForeignMesh MakeForeign(const Skull& skull, TriangleMesh* out) {
  ForeignMesh f;
  f.mesh_from_skull = Eigen::Isometry3d::Identity();
  f.mesh_from_skull.linear() =
      Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix() * 1000;
  f.mesh_from_skull.translation() = Eigen::Vector3d(1234, -567, 8910);
  *out = skull.mesh;
  for (Eigen::Vector3f& v : out->vertices_mm)
    v = (f.mesh_from_skull * v.cast<double>()).cast<float>();
  out->normals.clear();
  f.bregma = f.mesh_from_skull * skull.landmarks.at("bregma");
  f.lambda = f.mesh_from_skull * skull.landmarks.at("lambda");
  f.dorsal = f.mesh_from_skull.linear() * Eigen::Vector3d::UnitZ() / 1000;
  return f;
}

// The scene of the mesh file `path`, placed from f's landmarks.
Scene MeshScene(const std::filesystem::path& path, const ForeignMesh& f) {
  auto v = [](const Eigen::Vector3d& p) {
    return fmt::format("[{:.9g}, {:.9g}, {:.9g}]", p.x(), p.y(), p.z());
  };
  return ParseScene(
      ReadTestScene("external_skull_mesh.yaml"), "t.yaml", path.parent_path(),
      {"objects.0.path=" + path.string(), "objects.0.landmarks.bregma=" + v(f.bregma),
       "objects.0.landmarks.lambda=" + v(f.lambda), "objects.0.dorsal=" + v(f.dorsal)});
}

class ExternalMesh : public ::testing::TestWithParam<std::pair<std::string, std::string>> {};

TEST_P(ExternalMesh, PlacedAndTexturedFromLandmarks) {
  const auto& [format_id, ext] = GetParam();
  const Skull skull = GenerateSkull(2, 60, 256);
  TriangleMesh foreign;
  const ForeignMesh f = MakeForeign(skull, &foreign);
  TempDir dir;
  const auto path = dir / ("skull." + ext);
  ExportMesh(foreign, path, format_id);
  const Scene scene = MeshScene(path, f);
  EXPECT_TRUE(scene.warnings.empty()) << scene.warnings[0];  // closed once welded
  const SceneObject& o = scene.objects[0];
  // In the skull frame: bregma at the origin, lambda on -y, the vertices where they were.
  const Eigen::Vector3d b = skull.landmarks.at("bregma"), l = skull.landmarks.at("lambda");
  EXPECT_LT((o.landmarks.at("lambda") - Eigen::Vector3d(0, -(l - b).norm(), 0)).norm(),
            kPlacementTolMm);
  ASSERT_EQ(o.mesh.faces.size(), skull.mesh.faces.size());
  // Direction bregma -> lambda is -y exactly by construction; the rest of the skull is rotated
  // by the tiny angle between that line and the y axis of the procedural frame.
  const Eigen::Vector3d dir_bl = (l - b).normalized();
  const double tilt = std::acos(std::clamp(-dir_bl.y(), -1.0, 1.0));
  // Loaders may split or reorder vertices (STL, OBJ) but keep the face order.
  for (size_t i = 0; i < o.mesh.faces.size(); i += 97) {
    for (int k = 0; k < 3; ++k) {
      const Eigen::Vector3d got = o.mesh.vertices_mm[o.mesh.faces[i][k]].cast<double>();
      const Eigen::Vector3d want =
          skull.mesh.vertices_mm[skull.mesh.faces[i][k]].cast<double>() - b;
      ASSERT_LT((got - want).norm(), kPlacementTolMm + tilt * 15) << "face " << i;
    }
  }
  // Rendered labels sit where the sutures are laid out from the landmarks.
  auto renderer = MakeEmbreeRenderer(scene);
  const Frame frame = renderer->Render(0);
  const Intrinsics& in = renderer->rig().intrinsics(Side::kLeft);
  const Eigen::Isometry3d skull_from_left = frame.cam_left_from_object[0].inverse();
  std::array<int, 7> count{};
  int misplaced = 0;
  for (int y = 0; y < in.height_px; ++y) {
    for (int x = 0; x < in.width_px; ++x) {
      const uint8_t label = frame.left().labels.at<uint8_t>(y, x);
      if (label == 0) continue;
      ++count[label];
      Eigen::Vector3d ray;
      ASSERT_TRUE(PixelToRay(in, {x, y}, &ray));
      const Eigen::Vector3d p = skull_from_left * (ray * frame.left().depth_mm.at<float>(y, x));
      const double lambda_y = -(l - b).norm();
      const bool ok = label == 2   ? std::abs(p.x()) < 0.25 && p.y() > lambda_y - 0.3 && p.y() < 0.3
                      : label == 5 ? p.x() < 0.1
                      : label == 6 ? p.x() > -0.1
                                   : true;
      misplaced += !ok;
    }
  }
  for (int c = 1; c <= 6; ++c) EXPECT_GT(count[c], 20) << "class " << c;
  EXPECT_EQ(misplaced, 0);
}

INSTANTIATE_TEST_SUITE_P(Formats, ExternalMesh,
                         ::testing::Values(std::make_pair("plyb", "ply"),
                                           std::make_pair("stl", "stl"),
                                           std::make_pair("obj", "obj"),
                                           std::make_pair("gltf2", "gltf")),
                         [](const auto& info) { return info.param.first; });

TEST(ExternalMesh, OpenMeshesAreRenderedWithAWarning) {
  TempDir dir;
  WriteText(dir / "open.obj",
            "v -5 -5 0\nv 5 -5 0\nv 5 5 0\nv -5 5 0\nv 0 0 0\nf 1 2 3\nf 1 3 4\nf 1 5 5\n");
  const Scene s =
      ParseScene(ReadTestScene("mesh_object.yaml"), "t.yaml", dir.path(),
                 {"objects.0.path=open.obj", "objects.0.pose.translation_mm=[0, 0, 500]"});
  ASSERT_EQ(s.warnings.size(), 2u);
  EXPECT_THAT(s.warnings[0], HasSubstr("dropped 1 zero-area faces"));
  EXPECT_THAT(s.warnings[1], HasSubstr("4 boundary edges"));
}

TEST(ExternalMesh, AMillionTrianglesLoadAndRender) {
  const Skull big = GenerateSkull(0, 500, 256);
  ASSERT_GE(big.mesh.faces.size(), 1000000u);
  TriangleMesh foreign;
  const ForeignMesh f = MakeForeign(big, &foreign);
  TempDir dir;
  const auto path = dir / "big.ply";
  ExportMesh(foreign, path, "plyb");
  const auto t0 = std::chrono::steady_clock::now();
  const Scene scene = MeshScene(path, f);
  const auto t1 = std::chrono::steady_clock::now();
  const Frame frame = MakeEmbreeRenderer(scene)->Render(0);
  const auto t2 = std::chrono::steady_clock::now();
  std::printf("1M-triangle mesh: load and texture %.2f s, BVH and render %.2f s\n",
              std::chrono::duration<double>(t1 - t0).count(),
              std::chrono::duration<double>(t2 - t1).count());
  EXPECT_EQ(scene.objects[0].mesh.faces.size(), big.mesh.faces.size());
  // Every class is laid out on the big mesh, and the parietals cover most of the vault.
  const cv::Mat& labels = frame.left().labels;
  for (int c = 1; c <= 4; ++c) EXPECT_GT(cv::countNonZero(labels == c), 50) << "class " << c;
  for (int c = 5; c <= 6; ++c) EXPECT_GT(cv::countNonZero(labels == c), 2000) << "class " << c;
}

}  // namespace
}  // namespace twin::sim
