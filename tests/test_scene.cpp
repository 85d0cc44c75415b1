// Strict scene reading, overrides and mesh loading.
#include <assimp/scene.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <assimp/Exporter.hpp>

#include "pipeline/io/errors.hpp"
#include "sim/objects.hpp"
#include "sim/scene.hpp"
#include "test_util.hpp"

namespace twin::sim {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using twin::testing::ReadTestScene;
using twin::testing::TempDir;
using twin::testing::WriteText;

std::string ErrorOf(const std::string& text, const std::vector<std::string>& overrides = {},
                    const std::filesystem::path& base = ".") {
  try {
    ParseScene(text, "test.yaml", base, overrides);
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

TEST(Scene, DefaultSceneLoads) {
  const Scene s = LoadDefaultScene();
  EXPECT_EQ(s.objects.size(), 2u);
  EXPECT_EQ(s.objects[0].name, "skull");
  EXPECT_EQ(s.lights.size(), 8u);  // the ring
  EXPECT_EQ(s.frames, 1);
  EXPECT_TRUE(s.rig.convergence_distance_mm.has_value());
}

TEST(Scene, UnknownKeysAreErrorsNamingFileAndPath) {
  const std::string plate = ReadTestScene("plate.yaml");
  EXPECT_THAT(ErrorOf("rig: {baselin_mm: 120}\nobjects: [{type: plate}]"),
              AllOf(HasSubstr("test.yaml"), HasSubstr("unknown key 'rig.baselin_mm'")));
  EXPECT_THAT(ErrorOf(plate + "    materail: {}\n"),
              HasSubstr("unknown key 'objects[0].materail'"));
  EXPECT_THAT(ErrorOf(plate + "colour: red\n"), HasSubstr("unknown key 'colour'"));
  // A key valid for one object type is unknown for another.
  EXPECT_THAT(ErrorOf("rig: {baseline_mm: 120}\nobjects: [{type: plate, squares: [3, 3]}]"),
              HasSubstr("unknown key 'objects[0].squares'"));
}

TEST(Scene, WrongTypesAndRangesNameTheKey) {
  const std::string plate = ReadTestScene("plate.yaml");
  EXPECT_THAT(ErrorOf(plate, {"rig.lens.focal_length_mm=abc"}),
              AllOf(HasSubstr("rig.lens.focal_length_mm"), HasSubstr("number")));
  EXPECT_THAT(ErrorOf(plate, {"rig.sensor.width_px=0"}), HasSubstr("rig.sensor.width_px"));
  EXPECT_THAT(ErrorOf(plate, {"rig.sensor.height_px=-540"}), HasSubstr("rig.sensor.height_px"));
  EXPECT_THAT(ErrorOf(plate, {"rig.sensor.width_px=1.5"}), HasSubstr("integer"));
  EXPECT_THAT(ErrorOf(plate, {"render.samples_per_pixel=0"}),
              HasSubstr("render.samples_per_pixel"));
  EXPECT_THAT(ErrorOf(plate, {"objects[0].type=teapot"}), HasSubstr("objects[0].type"));
  EXPECT_THAT(ErrorOf("rig: {baseline_mm: 120}\nobjects: []"), HasSubstr("at least one object"));
  EXPECT_THAT(ErrorOf("rig: [1, 2"), HasSubstr("YAML syntax error"));
}

TEST(Scene, OverridesSetNestedAndListKeys) {
  const std::string plate = ReadTestScene("plate.yaml");
  const Scene s =
      ParseScene(plate, "test.yaml", ".",
                 {"rig.baseline_mm=100", "objects.0.stage_heights_mm=[0, 0.5, 1.0]",
                  "objects[0].pose.translation_mm=[1, 2, 480]", "rig.distortion.k1=0.25"});
  EXPECT_DOUBLE_EQ(*s.rig.baseline_mm, 100);
  EXPECT_DOUBLE_EQ(s.rig.distortion_left.k1, 0.25);
  EXPECT_DOUBLE_EQ(s.rig.distortion_right.k1, 0.25);
  ASSERT_EQ(s.objects[0].stage_heights_mm.size(), 3u);
  EXPECT_EQ(s.frames, 3);
  EXPECT_DOUBLE_EQ(s.objects[0].rig_from_object.translation().z(), 480);
  // The stage lifts along the object's +z.
  EXPECT_DOUBLE_EQ(s.RigFromObject(s.objects[0], 2).translation().z(), 481);
  // A misspelt override is an unknown key, not a silent no-op.
  EXPECT_THAT(ErrorOf(plate, {"rig.lens.focal_lenght_mm=50"}),
              HasSubstr("unknown key 'rig.lens.focal_lenght_mm'"));
  EXPECT_THAT(ErrorOf(plate, {"objects.3.name=x"}), HasSubstr("past the end"));
  EXPECT_THAT(ErrorOf(plate, {"novalue"}), HasSubstr("key.path=value"));
}

TEST(Scene, BaselineOverrideReplacesConvergenceDistance) {
  const Scene s = LoadDefaultScene({"rig.baseline_mm=135"});
  EXPECT_DOUBLE_EQ(*s.rig.baseline_mm, 135);
  EXPECT_FALSE(s.rig.convergence_distance_mm.has_value());
  EXPECT_THAT(
      ErrorOf("rig: {baseline_mm: 100, convergence_distance_mm: 500}\nobjects: [{type: plate}]"),
      HasSubstr("exactly one"));
}

TEST(Scene, MissingAndBadMeshesAreErrors) {
  const std::string mesh = ReadTestScene("mesh_object.yaml");
  TempDir dir;
  EXPECT_THAT(
      ErrorOf(mesh, {"objects.0.path=nope.ply"}, dir.path()),
      AllOf(HasSubstr("objects[0].path"), HasSubstr("nope.ply"), HasSubstr("does not exist")));
  WriteText(dir / "nan.obj", "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n");
  EXPECT_THAT(ErrorOf(mesh, {"objects.0.path=nan.obj"}, dir.path()), HasSubstr("NaN"));
  WriteText(
      dir / "nofaces.ply",
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float "
      "z\n"
      "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n");
  EXPECT_THAT(ErrorOf(mesh, {"objects.0.path=nofaces.ply"}, dir.path()),
              AllOf(HasSubstr("nofaces.ply"), HasSubstr("face")));
  WriteText(dir / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n");
  EXPECT_THAT(ErrorOf(mesh, {"objects.0.path=flat.obj"}, dir.path()), HasSubstr("degenerate"));
}

// Every format the issue names loads through assimp to the same geometry, in the given units.
class MeshFormats : public ::testing::TestWithParam<std::pair<std::string, std::string>> {};

TEST_P(MeshFormats, RoundTripThroughAssimp) {
  const auto& [format_id, ext] = GetParam();
  const TriangleMesh dome = MakeDome(5, 8, 1.5, 8);
  TempDir dir;
  const auto path = dir / ("dome." + ext);
  ExportMesh(dome, path, format_id);
  TriangleMesh loaded = LoadMesh(path, 1e3);  // file in metres' worth of numbers -> x1000
  ValidateMesh(&loaded, path.string());
  ASSERT_EQ(loaded.faces.size(), dome.faces.size());
  Eigen::Vector3f lo = loaded.vertices_mm[0], hi = lo;
  for (const auto& v : loaded.vertices_mm) {
    lo = lo.cwiseMin(v);
    hi = hi.cwiseMax(v);
  }
  constexpr float kTolMm = 1e-2f;  // float text formats round at about 1e-6 of the value
  EXPECT_NEAR(hi.x(), 5000, kTolMm);
  EXPECT_NEAR(lo.x(), -5000, kTolMm);
  EXPECT_NEAR(hi.z(), 1500, kTolMm);
}

INSTANTIATE_TEST_SUITE_P(
    Assimp, MeshFormats,
    ::testing::Values(std::make_pair("ply", "ply"), std::make_pair("plyb", "ply"),
                      std::make_pair("stl", "stl"), std::make_pair("obj", "obj"),
                      std::make_pair("gltf2", "gltf"), std::make_pair("glb2", "glb")),
    [](const auto& info) { return info.param.first; });

}  // namespace
}  // namespace twin::sim
