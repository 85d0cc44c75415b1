// Real skulls end to end: `skull --ct` on the six strains of the Maga et al. 2017 micro-CT atlas
// (assets/mouse_ct), `skull --mesh` on a mesh in a foreign frame, the fidelity of the procedural
// template against the strains, and bad input.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_runner.hpp"
#include "pipeline/io/ply.hpp"
#include "pipeline/registration/register.hpp"
#include "sim/mesh.hpp"
#include "sim/ray_caster.hpp"
#include "test_util.hpp"

namespace twin {
namespace {

using testing::ExpectCleanFailure;
using testing::Result;
using testing::RunCli;
using testing::TempDir;
using testing::WriteText;

const char* const kStrains[] = {"A_J_", "BALB_CJ_", "C3H_HEJ_", "C57BL6_J_", "DBA_2J_", "FVB_NJ_"};
constexpr double kLandmarkOnMeshMm = 0.1;       // the issue's isosurface accuracy (median)
constexpr double kProceduralVaultRmsMm = 0.20;  // the procedural template vs the strain mean
constexpr double kSameSkullETMm = 0.10, kSameSkullERDeg = 0.5;  // the issue's minimums
constexpr double kTemplateBregmaMm = 0.30;                      // the template at bregma
// The Maga template on C57BL/6J at bregma: 0.04-0.08 mm in every frame; the 0.7 mm local
// minimum the region's wide start avoids lies far beyond.
constexpr double kTemplateSiteMm = 0.15;
constexpr double kFrameMatchMm = 0.01;  // the same mesh placed from two frames
constexpr double kOnTopMm = 0.01;       // a Cloud A point is the surface seen from above

std::string Strain(const std::string& s, const std::string& ext) {
  return std::string(TWIN_SOURCE_DIR) + "/assets/mouse_ct/strains/" + s + ext;
}

nlohmann::json ReadJson(const std::filesystem::path& p) {
  std::ifstream f(p);
  return nlohmann::json::parse(f);
}

// The six strains' specimen folders, made once by `skull --ct`.
// Specimen folders written by `skull --ct` into the build tree's test cache, remade whenever the
// CLI is newer than them: ctest runs each test in its own process, and the six strains take a
// minute to extract. A marker written after the command returned says a folder is complete
// (parallel tests may make the same folder at once; the outputs are identical).
std::filesystem::path CachedSkull(const std::string& name, const std::string& args) {
  namespace fs = std::filesystem;
  const fs::path root = TWIN_TEST_CACHE_DIR, dir = root / name, done = root / (name + ".complete");
  fs::create_directories(root);
  std::error_code ec;
  if (fs::exists(done) && fs::last_write_time(done, ec) > fs::last_write_time(TWIN_CLI_PATH, ec))
    return dir;
  TempDir log;
  const Result r = RunCli(log, "skull " + args + " --out '" + dir.string() + "'");
  EXPECT_EQ(r.exit_code, 0) << name << ": " << r.err;
  if (r.exit_code == 0) WriteText(done, "ok\n");
  return dir;
}

class RealSkulls : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    for (const char* s : kStrains) {
      dirs_[s] = CachedSkull(s, "--ct '" + Strain(s, ".nii.gz") + "' --landmarks '" +
                                    Strain(s, ".mrk.json") + "' --bregma 13 --lambda 16");
    }
  }
  static const std::filesystem::path& Dir(const std::string& strain) { return dirs_.at(strain); }
  // The Maga population template's model.
  static std::filesystem::path Template() {
    const std::string base = std::string(TWIN_SOURCE_DIR) + "/assets/mouse_ct/template/";
    return CachedSkull("template", "--ct '" + base + "low_res_skull_only.nii.gz' --landmarks '" +
                                       base +
                                       "low_res_skull_only_LM_LPS.csv' --bregma 13 --lambda 16");
  }
  static std::map<std::string, std::filesystem::path> dirs_;
};
std::map<std::string, std::filesystem::path> RealSkulls::dirs_;

TEST_F(RealSkulls, IsosurfaceHoldsTheMidlineLandmarksAndIsWatertight) {
  for (const char* s : kStrains) {
    const auto spec = ReadJson(Dir(s) / "specimen.json");
    // Dorsal midline landmarks: bregma (13), lambda (16), and 51 and 19 on the same line.
    std::vector<double> d;
    for (const char* id : {"bregma", "lambda", "51", "19"}) {
      ASSERT_TRUE(spec["landmark_to_mesh_mm"].contains(id)) << s << " " << id;
      d.push_back(spec["landmark_to_mesh_mm"][id].get<double>());
    }
    std::sort(d.begin(), d.end());
    EXPECT_LE((d[1] + d[2]) / 2, kLandmarkOnMeshMm) << s;
    // Watertight, or the holes are reported: here the isosurface closes.
    EXPECT_TRUE(spec["mesh"]["watertight"].get<bool>()) << s;
    EXPECT_EQ(spec["mesh"]["boundary_edges"].get<int>(), 0) << s;
  }
}

TEST_F(RealSkulls, FolderHoldsTheModelInTheSkullFrame) {
  for (const char* s : kStrains) {
    const std::filesystem::path f = Dir(s);
    for (const char* file : {"skull.ply", "skull.gltf", "skull_color.png", "skull_labels.png",
                             "thickness_mm.tiff", "cloud_a.ply", "plan.json"})
      EXPECT_TRUE(std::filesystem::exists(f / file)) << s << " " << file;
    const auto lm = ReadJson(f / "landmarks.json");
    EXPECT_EQ(lm["bregma"], nlohmann::json({0.0, 0.0, 0.0})) << s;
    // Lambda on -y (the frame's definition), 3.3 to 4.7 mm caudal, level with bregma.
    EXPECT_NEAR(lm["lambda"][0].get<double>(), 0, 1e-9) << s;
    EXPECT_GT(-lm["lambda"][1].get<double>(), 3.3) << s;
    EXPECT_LT(-lm["lambda"][1].get<double>(), 4.7) << s;
    EXPECT_LT(std::abs(lm["lambda"][2].get<double>()), 0.15) << s;
    // Cloud A: the dorsal vault only: every point on the mesh and the first surface seen from
    // above there (no inner table, endocast or base), within the vault's width.
    const io::ColoredCloud a = pipeline::ReadPly(f / "cloud_a.ply");
    ASSERT_GT(a.points_mm.size(), 30000u) << s;
    const sim::TriangleMesh mesh = sim::LoadMesh(f / "skull.ply", 1.0);
    const sim::MeshRayCaster caster(mesh);
    int parietal = 0, hidden = 0, checked = 0;
    for (size_t i = 0; i < a.points_mm.size(); ++i) {
      EXPECT_LT(std::abs(a.points_mm[i].x()), 6.5) << s;
      parietal += a.labels[i] == 5 || a.labels[i] == 6;
      if (i % 97 != 0) continue;
      const Eigen::Vector3d p = a.points_mm[i].cast<double>();
      const auto hit = caster.Cast(p + Eigen::Vector3d(0, 0, 50), -Eigen::Vector3d::UnitZ());
      ++checked;
      hidden += !hit.hit || std::abs(hit.point_mm.z() - p.z()) > kOnTopMm;
    }
    // Bridged gaps (where the bone is thinner than the CT resolves) are the exception, as many
    // as specimen.json reports (within the sample's spread).
    const double bridged = ReadJson(f / "specimen.json")["vault"]["bridged_fraction"].get<double>();
    EXPECT_LE(hidden, (bridged + 0.01) * checked) << s;
    EXPECT_GT(parietal, 5000) << s;
    // The plan's rim: bone thickness measured along most of it, within the CT's range.
    const auto plan = ReadJson(f / "plan.json");
    EXPECT_GE(plan["thickness_measured"].get<int>(), 54) << s;  // of 72
    EXPECT_GT(plan["thickness_mean_mm"].get<double>(), 0.15) << s;
    EXPECT_LT(plan["thickness_mean_mm"].get<double>(), 0.5) << s;
  }
}

TEST_F(RealSkulls, ProceduralTemplateIsWithinTheStrainsVault) {
  std::string skulls;
  for (const char* s : kStrains) skulls += " '" + Dir(s).string() + "'";
  TempDir out;
  const Result r =
      RunCli(out, "experiment fidelity --skulls" + skulls + " --out '" + (out / "fid").string() +
                      "' --json '" + (out / "fid.json").string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = ReadJson(out / "fid.json");
  EXPECT_LE(j["rms_mean_vs_procedural_mm"].get<double>(), kProceduralVaultRmsMm);
  EXPECT_GT(j["mean_coverage"].get<double>(), 0.7);
  // The outline: the template's within one strain standard deviation of the strains' mean.
  for (const char* k : {"width_at_bregma_mm", "width_at_lambda_mm", "length_mm"}) {
    EXPECT_NEAR(j["outline"]["procedural"][k].get<double>(), j["outline"]["mean"][k].get<double>(),
                j["outline"]["std"][k].get<double>())
        << k;
  }
  EXPECT_TRUE(std::filesystem::exists(out / "fid" / "fidelity_midline.png"));
}

// The same skull mesh moved into micrometres and a foreign frame: `skull --mesh` finds the same
// skull frame from bregma, lambda and the mesh's symmetry (no --dorsal).
TEST_F(RealSkulls, MeshInAnyFrameLandsInTheSameSkullFrame) {
  const std::filesystem::path f = Dir("C57BL6_J_");
  sim::TriangleMesh mesh = sim::LoadMesh(f / "skull.ply", 1.0);
  Eigen::Isometry3d foreign = Eigen::Isometry3d::Identity();
  foreign.linear() = (Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()) *
                      Eigen::AngleAxisd(2.1, Eigen::Vector3d::UnitX()))
                         .toRotationMatrix();
  foreign.translation() = Eigen::Vector3d(12.5, -40, 7);
  for (Eigen::Vector3f& v : mesh.vertices_mm) v = (foreign * v.cast<double>() * 1000).cast<float>();
  mesh.normals.clear();
  TempDir dir;
  sim::ExportMesh(mesh, dir / "foreign.ply", "plyb");
  const auto lm = ReadJson(f / "landmarks.json");
  auto um = [&](const char* name) {
    const Eigen::Vector3d p(lm[name][0].get<double>(), lm[name][1].get<double>(),
                            lm[name][2].get<double>());
    const Eigen::Vector3d q = foreign * p * 1000;
    return std::to_string(q.x()) + " " + std::to_string(q.y()) + " " + std::to_string(q.z());
  };
  const Result r = RunCli(dir, "skull --mesh '" + (dir / "foreign.ply").string() + "' --units um" +
                                   " --bregma " + um("bregma") + " --lambda " + um("lambda") +
                                   " --out '" + (dir / "out").string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto again = ReadJson(dir / "out" / "landmarks.json");
  for (const char* id : {"lambda"}) {
    for (int k = 0; k < 3; ++k)
      EXPECT_NEAR(again[id][k].get<double>(), lm[id][k].get<double>(), kFrameMatchMm) << id;
  }
  // The vault maps agree: the plan's rim points where they were.
  const auto p0 = ReadJson(f / "plan.json"), p1 = ReadJson(dir / "out" / "plan.json");
  for (size_t i = 0; i < p0["rim"].size(); i += 9) {
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(p1["rim"][i]["point_mm"][k].get<double>(),
                  p0["rim"][i]["point_mm"][k].get<double>(), kFrameMatchMm)
          << i;
    }
  }
}

// The registration experiment on the C57BL/6J CT sequence: the same skull's model, and the
// population template's, on the first frames (the README has all 105 on the six strains).
TEST_F(RealSkulls, RegistrationOnTheCtSequence) {
  TempDir out;
  const Result r = RunCli(out, "experiment registration --scene '" TWIN_SOURCE_DIR
                               "/scenes/ct_skull_sequence.yaml' --frames 3 --methods R+Cs+Co "
                               "--template '" +
                                   Template().string() + "' --out '" + (out / "reg").string() +
                                   "' --json '" + (out / "reg.json").string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = ReadJson(out / "reg.json");
  const auto& same = j["methods"]["R+Cs+Co"];
  EXPECT_EQ(same["successes"].get<int>(), 3) << same.dump();
  EXPECT_LE(same["e_t_mm"]["mean"].get<double>(), kSameSkullETMm) << same.dump();
  EXPECT_LE(same["e_r_deg"]["mean"].get<double>(), kSameSkullERDeg) << same.dump();
  const auto& tmpl = j["template"]["methods"]["R+Cs+Co"];
  EXPECT_EQ(tmpl["successes"].get<int>(), 3) << tmpl.dump();
  EXPECT_LE(tmpl["bregma_mm"]["max"].get<double>(), kTemplateBregmaMm) << tmpl.dump();
  EXPECT_THAT(j["specimen"].get<std::string>(), ::testing::HasSubstr("C57BL6_J_.nii.gz"));
  EXPECT_EQ(j["template"]["source"].get<std::string>(), Template().string());
  EXPECT_FALSE(j["methods"].contains("R"));  // --methods ran R+Cs+Co alone
}

// The population template on C57BL/6J with the default segmenter's labels: its global fit is
// about 0.9 mm off at bregma, and with the ICP's previous colour gradients (over the whole normal
// neighbourhood) the region's short reaches alone stopped 0.7 mm off in frame 3 (reported as a
// success); the region's wide start finds the site there. With the local gradients (the
// default) the short reaches find it themselves; every frame is within the site's tolerance
// either way.
TEST_F(RealSkulls, TemplateRegionFindsTheSiteOnPredictedLabels) {
  TempDir out;
  auto run = [&](const std::string& name, const std::string& flags) {
    const Result r =
        RunCli(out, "experiment registration --scene '" TWIN_SOURCE_DIR
                    "/scenes/ct_skull_sequence.yaml' --frames 4 --methods R+Cs+Co --segment-model "
                    "'" TWIN_SOURCE_DIR "/assets/segmenter/model.pt' --template '" +
                        Template().string() + "' " + flags + " --out '" + (out / name).string() +
                        "' --json '" + (out / (name + ".json")).string() + "'");
    EXPECT_EQ(r.exit_code, 0) << r.err;
    const auto tmpl = ReadJson(out / (name + ".json"))["template"]["methods"]["R+Cs+Co"];
    EXPECT_EQ(tmpl["successes"].get<int>(), 4) << tmpl.dump();
    EXPECT_LE(tmpl["bregma_mm"]["max"].get<double>(), kTemplateSiteMm) << tmpl.dump();
    // Frame 3 is the one the wide start decides (registration.csv: roi_wide).
    std::string wide_start;
    for (auto& row : testing::ReadCsvRows(out / name / "registration.csv")) {
      if (row["frame"] != "3" || row["case"] != "template") continue;
      wide_start = row["roi_wide"];
      EXPECT_LE(std::stod(row["bregma_mm"]), kTemplateSiteMm);
    }
    return wide_start;
  };
  EXPECT_EQ(run("wide_gradients", "--icp-gradient-neighbours -1"), "1");
  EXPECT_EQ(run("local_gradients", ""), "0");
}

// C3H/HeJ, whose wet vault's highlights bias the disparity most: with the ICP target's colour
// gradients over the whole normal neighbourhood (the previous default) the same skull misses the
// rotation minimum (1.31 deg over 105 frames); with the local gradients it meets issue 14's
// tighter one (0.19 deg), and so it does with the sheen options and the left-right consistency
// check (the README's table has all 105 frames of the six strains).
TEST_F(RealSkulls, LocalGradientsBringTheShiniestStrainWithinTheRotationMinimum) {
  constexpr double kIssue14ETMm = 0.05, kIssue14ERDeg = 0.25;
  TempDir out;
  auto run = [&](const std::string& name, const std::string& flags) {
    const Result r = RunCli(
        out, "experiment registration --scene '" TWIN_SOURCE_DIR
             "/scenes/ct_skull_sequence.yaml' --frames 3 --methods R+Cs+Co --set "
             "objects.0.ct.volume='" +
                 Strain("C3H_HEJ_", ".nii.gz") + "' --set objects.0.ct.landmarks='" +
                 Strain("C3H_HEJ_", ".mrk.json") + "' " + flags + " --out '" +
                 (out / name).string() + "' --json '" + (out / (name + ".json")).string() + "'");
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return ReadJson(out / (name + ".json"))["methods"]["R+Cs+Co"];
  };
  const auto wide = run("wide", "--icp-gradient-neighbours -1");
  EXPECT_GT(wide["e_r_deg"]["mean"].get<double>(), kSameSkullERDeg) << wide.dump();  // worth it
  for (const char* flags : {"", "--highpass 5 --refine-offset --consistency 3"}) {
    SCOPED_TRACE(flags);
    const auto local = run(*flags ? "checked" : "local", flags);
    EXPECT_EQ(local["successes"].get<int>(), 3) << local.dump();
    EXPECT_LE(local["e_t_mm"]["mean"].get<double>(), kIssue14ETMm) << local.dump();
    EXPECT_LE(local["e_r_deg"]["mean"].get<double>(), kIssue14ERDeg) << local.dump();
  }
}

TEST(RealSkullInput, BadInputFailsWithOneLine) {
  TempDir dir;
  const std::string volume = Strain("C57BL6_J_", ".nii.gz"),
                    marks = Strain("C57BL6_J_", ".mrk.json");
  WriteText(dir / "fake.nii.gz", "not a volume\n");
  ExpectCleanFailure(dir,
                     "skull --ct '" + (dir / "fake.nii.gz").string() + "' --landmarks '" + marks +
                         "' --bregma 13 --lambda 16",
                     "fake.nii.gz");
  ExpectCleanFailure(
      dir, "skull --ct '" + volume + "' --landmarks '" + marks + "' --bregma 99 --lambda 16",
      "no landmark '99'");
  ExpectCleanFailure(dir,
                     "skull --ct '" + volume + "' --landmarks '" + marks +
                         "' --bregma 13 --lambda 16 --threshold 1e6",
                     "C57BL6_J_.nii.gz");
  // Bregma moved 2 mm off the bone.
  auto lm = ReadJson(marks);
  for (auto& p : lm["markups"][0]["controlPoints"]) {
    if (p["label"] == "13") p["position"][2] = p["position"][2].get<double>() + 2.0;
  }
  std::ofstream(dir / "off.mrk.json") << lm.dump();
  ExpectCleanFailure(dir,
                     "skull --ct '" + volume + "' --landmarks '" + (dir / "off.mrk.json").string() +
                         "' --bregma 13 --lambda 16",
                     "landmark bregma");
  ExpectCleanFailure(dir, "skull --ct '" + volume + "' --bregma 13 --lambda 16", "--landmarks");
  ExpectCleanFailure(dir, "skull --seed 2 --ct '" + volume + "'", "--seed excludes --ct");
  ExpectCleanFailure(
      dir, "skull --mesh '" + (dir / "none.ply").string() + "' --bregma 0 0 0 --lambda 0 -4 0",
      "none.ply");
  ExpectCleanFailure(
      dir, "skull --mesh '" + (dir / "none.ply").string() + "' --bregma 0 x 0 --lambda 0 -4 0",
      "--bregma needs three numbers");
}

}  // namespace
}  // namespace twin
