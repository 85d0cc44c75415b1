// CT volumes and landmarks: synthetic volumes written by hand (NIfTI-1 and NRRD headers, so the
// tests need no VTK) against their exact geometry, and the micro-CT assets against their landmarks.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iostream>
#include <random>

#include "pipeline/io/errors.hpp"
#include "sim/ct_volume.hpp"
#include "sim/landmarks.hpp"
#include "test_util.hpp"

namespace twin::sim {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

const fs::path kCtAssets = fs::path(TWIN_SOURCE_DIR) / "assets" / "mouse_ct";

// Runs `f`, which must throw InputError whose one-line message contains `needle`.
template <typename F>
void ExpectInputError(F f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no InputError (expected one naming " << needle << ")";
  } catch (const InputError& e) {
    EXPECT_THAT(e.what(), HasSubstr(needle));
    EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << e.what();
  }
}

// ---------------------------------------------------------------------------------------------
// Otsu

TEST(Otsu, TwoValuesGiveTheirMidpoint) {
  // Every split between two point masses has the same between-class variance; the middle of that
  // tie is the midpoint, whatever the weights.
  std::vector<float> v(300, 10.f);
  v.insert(v.end(), 100, 30.f);
  const double bin = 20.0 / 256;
  EXPECT_NEAR(OtsuThreshold(v), 20.0, 0.5 * bin);
}

TEST(Otsu, SeparatedUniformModesSplitInTheGap) {
  // Uniform on [0, 10] and [20, 30], equal counts: the best splits are all of the gap (10, 20),
  // whose middle is 15; the histogram resolves it to a bin (30/256).
  std::vector<float> v;
  for (int i = 0; i <= 1000; ++i)
    v.push_back(10.f * i / 1000.f), v.push_back(20.f + 10.f * i / 1000.f);
  EXPECT_NEAR(OtsuThreshold(v), 15.0, 30.0 / 256);
}

TEST(Otsu, OverlappingGaussiansSplitNearTheCrossing) {
  // Equal weights and widths: symmetric about the mean of the modes (100 and 200, sigma 15).
  std::mt19937 rng(3);
  std::normal_distribution<float> a(100.f, 15.f), b(200.f, 15.f);
  std::vector<float> v;
  for (int i = 0; i < 50000; ++i) v.push_back(a(rng)), v.push_back(b(rng));
  constexpr double kSamplingTol = 3.0;  // a few bins of a ~200-wide histogram
  EXPECT_NEAR(OtsuThreshold(v), 150.0, kSamplingTol);
}

TEST(Otsu, DegenerateInputs) {
  EXPECT_TRUE(std::isnan(OtsuThreshold({})));
  EXPECT_EQ(OtsuThreshold({4.f, 4.f}), 4.0);
  EXPECT_NEAR(OtsuThreshold({0.f, NAN, 1.f, INFINITY}), 0.5, 1.0 / 256);
}

// ---------------------------------------------------------------------------------------------
// Synthetic spheres

constexpr double kVoxelMm = 0.2;
const Eigen::Vector3i kDims(40, 36, 44);
constexpr double kRadiusMm = 2.0;
constexpr double kHalfVoxelMm = 0.5 * kVoxelMm;
constexpr double kVolumeRelTol = 0.02;  // faceting and smoothing of a 10-voxel sphere

// A partial-volume sphere: 0 outside, `peak` inside, a linear ramp one voxel wide centred on the
// surface, so the isosurface at value t has radius r + h (0.5 - t / peak).
float SphereValue(const Eigen::Vector3d& p, const Eigen::Vector3d& centre, double radius,
                  double peak) {
  const double f = std::clamp((radius - (p - centre).norm()) / kVoxelMm + 0.5, 0.0, 1.0);
  return static_cast<float>(peak * f);
}

// Values in file order of a sphere (and optionally a small second blob) under world_from_voxel.
std::vector<float> SphereVolume(const Eigen::Matrix4d& world_from_voxel,
                                const Eigen::Vector3d& centre_world, double peak,
                                const Eigen::Vector3d* blob_world = nullptr) {
  std::vector<float> v;
  v.reserve(static_cast<size_t>(kDims.prod()));
  for (int k = 0; k < kDims.z(); ++k) {
    for (int j = 0; j < kDims.y(); ++j) {
      for (int i = 0; i < kDims.x(); ++i) {
        const Eigen::Vector3d p = (world_from_voxel * Eigen::Vector4d(i, j, k, 1)).head<3>();
        float x = SphereValue(p, centre_world, kRadiusMm, peak);
        if (blob_world != nullptr) x = std::max(x, SphereValue(p, *blob_world, 0.6, peak));
        v.push_back(x);
      }
    }
  }
  return v;
}

struct NiftiGeometry {
  int sform_code = 0, qform_code = 0;
  Eigen::Matrix<double, 3, 4> srow = Eigen::Matrix<double, 3, 4>::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
  Eigen::Vector3d qoffset = Eigen::Vector3d::Zero();
  double qfac = 1;
};

template <typename T>
void Put(std::vector<char>* b, size_t offset, T value) {
  std::memcpy(b->data() + offset, &value, sizeof(T));
}

// NIfTI-1 single file: the 348-byte header, 4 bytes of (absent) extension flags, the voxels.
// datatype 16 (float32), or 4 (int16) stored as round(value / slope).
void WriteNifti(const fs::path& path, const Eigen::Vector3i& dims, const std::vector<float>& values,
                const NiftiGeometry& g, int dims_used = 3, double slope = 0) {
  std::vector<char> h(352, 0);
  const bool int16 = slope != 0;
  Put<int32_t>(&h, 0, 348);
  Put<int16_t>(&h, 40, static_cast<int16_t>(dims_used));
  for (int i = 0; i < 3; ++i) Put<int16_t>(&h, 42 + 2 * i, static_cast<int16_t>(dims[i]));
  for (int i = 3; i < 7; ++i) Put<int16_t>(&h, 42 + 2 * i, 1);
  Put<int16_t>(&h, 70, int16 ? 4 : 16);
  Put<int16_t>(&h, 72, int16 ? 16 : 32);
  Put<float>(&h, 76, static_cast<float>(g.qfac));
  for (int i = 0; i < 3; ++i) Put<float>(&h, 80 + 4 * i, static_cast<float>(kVoxelMm));
  Put<float>(&h, 108, 352.f);
  Put<float>(&h, 112, static_cast<float>(int16 ? slope : 1.0));
  Put<int16_t>(&h, 252, static_cast<int16_t>(g.qform_code));
  Put<int16_t>(&h, 254, static_cast<int16_t>(g.sform_code));
  const Eigen::Quaterniond q = g.q.w() < 0 ? Eigen::Quaterniond(-g.q.coeffs()) : g.q;
  Put<float>(&h, 256, static_cast<float>(q.x()));
  Put<float>(&h, 260, static_cast<float>(q.y()));
  Put<float>(&h, 264, static_cast<float>(q.z()));
  for (int i = 0; i < 3; ++i) Put<float>(&h, 268 + 4 * i, static_cast<float>(g.qoffset[i]));
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c)
      Put<float>(&h, 280 + 16 * r + 4 * c, static_cast<float>(g.srow(r, c)));
  std::memcpy(h.data() + 344, "n+1", 4);
  std::ofstream out(path, std::ios::binary);
  out.write(h.data(), static_cast<std::streamsize>(h.size()));
  for (float v : values) {
    if (int16) {
      const auto s = static_cast<int16_t>(std::lround(v / slope));
      out.write(reinterpret_cast<const char*>(&s), sizeof s);
    } else {
      out.write(reinterpret_cast<const char*>(&v), sizeof v);
    }
  }
}

Eigen::Vector3d LpsFromRas(const Eigen::Vector3d& p) { return {-p.x(), -p.y(), p.z()}; }

Eigen::Matrix3d Rotation(const Eigen::Vector3d& axis, double deg) {
  return Eigen::AngleAxisd(deg * M_PI / 180, axis.normalized()).toRotationMatrix();
}

double SignedVolume(const TriangleMesh& m) {
  double v6 = 0;
  for (const Eigen::Vector3i& f : m.faces) {
    v6 += m.vertices_mm[f[0]].cast<double>().dot(
        m.vertices_mm[f[1]].cast<double>().cross(m.vertices_mm[f[2]].cast<double>()));
  }
  return v6 / 6;
}

// The surface against the sphere (centre, radius) in LPS: vertices on it, normals out, faces
// counter-clockwise from outside (positive volume), the enclosed volume.
void ExpectSphere(const CtSurface& s, const Eigen::Vector3d& centre_lps, double threshold_radius) {
  ASSERT_FALSE(s.mesh.faces.empty());
  ASSERT_EQ(s.mesh.normals.size(), s.mesh.vertices_mm.size());
  double worst = 0;
  size_t inward = 0;
  for (size_t i = 0; i < s.mesh.vertices_mm.size(); ++i) {
    const Eigen::Vector3d d = s.mesh.vertices_mm[i].cast<double>() - centre_lps;
    worst = std::max(worst, std::abs(d.norm() - kRadiusMm));
    inward += s.mesh.normals[i].cast<double>().dot(d.normalized()) < 0.9;
  }
  EXPECT_LT(worst, kHalfVoxelMm) << "a vertex off the true sphere";
  EXPECT_EQ(inward, 0u) << "normals not radial-outward";
  const double expected = 4.0 / 3.0 * M_PI * std::pow(threshold_radius, 3);
  EXPECT_NEAR(SignedVolume(s.mesh), expected, kVolumeRelTol * expected);
  EXPECT_EQ(s.topology.boundary_edges, 0u);
  EXPECT_EQ(s.topology.nonmanifold_edges, 0u);
  EXPECT_EQ(s.dims, kDims);
  EXPECT_NEAR(s.spacing_mm.x(), kVoxelMm, 1e-6);
  EXPECT_NEAR(s.spacing_mm.z(), kVoxelMm, 1e-6);
}

constexpr double kPeak = 1000;

TEST(CtSurface, NiftiSformSphereInLps) {
  testing::TempDir dir;
  NiftiGeometry g;
  g.sform_code = 2;
  g.srow.leftCols<3>() = Rotation({1, 2, 3}, 30) * kVoxelMm;
  g.srow.col(3) = Eigen::Vector3d(5, -3, 2);
  g.qform_code = 1;  // a different qform, which the sform must win over
  g.qoffset = Eigen::Vector3d(40, 40, 40);
  Eigen::Matrix4d ras_from_voxel = Eigen::Matrix4d::Identity();
  ras_from_voxel.topRows<3>() = g.srow;
  // Off the volume's centre, so a wrong axis order or slice flip moves it.
  const Eigen::Vector3d centre_ras = (ras_from_voxel * Eigen::Vector4d(17, 16, 23, 1)).head<3>();
  WriteNifti(dir / "sphere.nii", kDims, SphereVolume(ras_from_voxel, centre_ras, kPeak), g);
  const CtSurface s = ExtractCtSurface(dir / "sphere.nii", {});
  EXPECT_TRUE(s.otsu);
  EXPECT_GT(s.threshold, 0.1 * kPeak);
  EXPECT_LT(s.threshold, 0.9 * kPeak);
  EXPECT_EQ(s.components, 1u);
  ExpectSphere(s, LpsFromRas(centre_ras), kRadiusMm + kVoxelMm * (0.5 - s.threshold / kPeak));
}

TEST(CtSurface, NiftiQformWithFlippedSlicesAndRescale) {
  // qfac = -1: the voxel axes are left-handed, VTK reverses the slices, and the isosurface's
  // winding comes out reflected; int16 voxels with scl_slope 2 (the threshold is in scaled units).
  testing::TempDir dir;
  NiftiGeometry g;
  g.qform_code = 1;
  g.qfac = -1;
  g.q = Eigen::Quaterniond(Rotation({-1, 1, 2}, 40));
  g.qoffset = Eigen::Vector3d(-7, 4, 11);
  Eigen::Matrix4d ras_from_voxel = Eigen::Matrix4d::Identity();
  ras_from_voxel.topLeftCorner<3, 3>() =
      g.q.toRotationMatrix() * Eigen::Vector3d(kVoxelMm, kVoxelMm, -kVoxelMm).asDiagonal();
  ras_from_voxel.topRightCorner<3, 1>() = g.qoffset;
  const Eigen::Vector3d centre_ras = (ras_from_voxel * Eigen::Vector4d(15, 19, 14, 1)).head<3>();
  WriteNifti(dir / "sphere.nii", kDims, SphereVolume(ras_from_voxel, centre_ras, kPeak), g, 3,
             /*slope=*/2.0);
  CtSurfaceOptions o;
  o.threshold = 0.5 * kPeak;
  const CtSurface s = ExtractCtSurface(dir / "sphere.nii", o);
  EXPECT_FALSE(s.otsu);
  EXPECT_EQ(s.threshold, 0.5 * kPeak);
  ExpectSphere(s, LpsFromRas(centre_ras), kRadiusMm);
}

// NRRD with attached header, raw little-endian floats.
void WriteNrrd(const fs::path& path, const std::string& space,
               const Eigen::Matrix4d& space_from_voxel, const std::vector<float>& values) {
  std::ofstream out(path, std::ios::binary);
  out << "NRRD0004\n# written by test_ct\ntype: float\ndimension: 3\nspace: " << space
      << "\nsizes: " << kDims.x() << " " << kDims.y() << " " << kDims.z() << "\nspace directions:";
  out.precision(17);
  for (int c = 0; c < 3; ++c) {
    out << " (" << space_from_voxel(0, c) << "," << space_from_voxel(1, c) << ","
        << space_from_voxel(2, c) << ")";
  }
  out << "\nkinds: domain domain domain\nendian: little\nencoding: raw\nspace origin: ("
      << space_from_voxel(0, 3) << "," << space_from_voxel(1, 3) << "," << space_from_voxel(2, 3)
      << ")\n\n";
  out.write(reinterpret_cast<const char*>(values.data()),
            static_cast<std::streamsize>(values.size() * sizeof(float)));
}

TEST(CtSurface, NrrdLpsAndRasSpheresKeepTheLargestComponent) {
  testing::TempDir dir;
  for (const std::string space : {"left-posterior-superior", "right-anterior-superior"}) {
    SCOPED_TRACE(space);
    Eigen::Matrix4d space_from_voxel = Eigen::Matrix4d::Identity();
    // A reflection (det < 0) as well as a rotation: the winding must still come out right.
    space_from_voxel.topLeftCorner<3, 3>() =
        Rotation({2, -1, 1}, 55) * Eigen::Vector3d(kVoxelMm, -kVoxelMm, kVoxelMm).asDiagonal();
    space_from_voxel.topRightCorner<3, 1>() = Eigen::Vector3d(-3, 8, 1.5);
    const Eigen::Vector3d centre = (space_from_voxel * Eigen::Vector4d(18, 17, 25, 1)).head<3>();
    const Eigen::Vector3d blob = (space_from_voxel * Eigen::Vector4d(34, 31, 6, 1)).head<3>();
    const fs::path file = dir / "sphere.nrrd";
    WriteNrrd(file, space, space_from_voxel, SphereVolume(space_from_voxel, centre, kPeak, &blob));
    CtSurfaceOptions o;
    o.threshold = 0.5 * kPeak;
    const CtSurface s = ExtractCtSurface(file, o);
    EXPECT_EQ(s.components, 2u);  // the sphere and the blob; the blob must be gone
    ExpectSphere(s, space[0] == 'l' ? centre : LpsFromRas(centre), kRadiusMm);
  }
}

TEST(CtSurface, DecimationKeepsTheSphere) {
  testing::TempDir dir;
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();
  lps_from_voxel.topLeftCorner<3, 3>() *= kVoxelMm;
  const Eigen::Vector3d centre = (lps_from_voxel * Eigen::Vector4d(20, 18, 22, 1)).head<3>();
  WriteNrrd(dir / "s.nrrd", "LPS", lps_from_voxel, SphereVolume(lps_from_voxel, centre, kPeak));
  CtSurfaceOptions o;
  o.threshold = 0.5 * kPeak;
  o.triangles = 1000;
  const CtSurface s = ExtractCtSurface(dir / "s.nrrd", o);
  EXPECT_GT(s.isosurface_triangles, 3u * 1000);
  EXPECT_LE(s.mesh.faces.size(), 1000u);
  EXPECT_GE(s.mesh.faces.size(), 950u);
  ExpectSphere(s, centre, kRadiusMm);
}

// ---------------------------------------------------------------------------------------------
// Bad input

TEST(CtSurface, BadInputThrowsNamingTheFile) {
  testing::TempDir dir;
  ExpectInputError([&] { ExtractCtSurface(dir / "missing.nii.gz", {}); }, "missing.nii.gz");
  testing::WriteText(dir / "x.nii.gz", "this is not a volume\n");
  ExpectInputError([&] { ExtractCtSurface(dir / "x.nii.gz", {}); }, (dir / "x.nii.gz").string());
  testing::WriteText(dir / "x.nrrd", "NRRD0004\ntype: float\n");
  ExpectInputError([&] { ExtractCtSurface(dir / "x.nrrd", {}); }, (dir / "x.nrrd").string());
  testing::WriteText(dir / "x.vol", "");
  ExpectInputError([&] { ExtractCtSurface(dir / "x.vol", {}); }, "x.vol");

  NiftiGeometry g;
  g.sform_code = 1;
  g.srow.leftCols<3>() = Eigen::Matrix3d::Identity() * kVoxelMm;
  Eigen::Matrix4d ras_from_voxel = Eigen::Matrix4d::Identity();
  ras_from_voxel.topRows<3>() = g.srow;
  const std::vector<float> v = SphereVolume(ras_from_voxel, Eigen::Vector3d(4, 3.6, 4.4), kPeak);
  WriteNifti(dir / "s.nii", kDims, v, g);
  CtSurfaceOptions o;
  o.threshold = 2 * kPeak;  // above the maximum
  ExpectInputError([&] { ExtractCtSurface(dir / "s.nii", o); }, (dir / "s.nii").string());
  o.threshold = -1;  // below the minimum: every voxel is bone
  ExpectInputError([&] { ExtractCtSurface(dir / "s.nii", o); }, (dir / "s.nii").string());
  o.threshold = NAN;
  o.triangles = 0;
  ExpectInputError([&] { ExtractCtSurface(dir / "s.nii", o); }, "triangles");

  // A 2-D image: one slice.
  WriteNifti(dir / "flat.nii", {kDims.x(), kDims.y(), 1},
             std::vector<float>(v.begin(), v.begin() + kDims.x() * kDims.y()), g, 2);
  ExpectInputError([&] { ExtractCtSurface(dir / "flat.nii", {}); }, "flat.nii");
}

// ---------------------------------------------------------------------------------------------
// Landmarks

TEST(Landmarks, ReadsTheAssetsInLps) {
  const auto t = ReadLandmarks(kCtAssets / "template" / "low_res_skull_only_LM_LPS.csv");
  ASSERT_EQ(t.size(), 51u);
  EXPECT_TRUE(t.at("13").isApprox(Eigen::Vector3d(-9.04546, -10.3396, 11.7106)));
  EXPECT_TRUE(t.at("51").isApprox(Eigen::Vector3d(-9.17489, -16.759, 11.2566)));
  const auto s = ReadLandmarks(kCtAssets / "strains" / "C57BL6_J_.mrk.json");
  EXPECT_EQ(s.size(), 45u);
  EXPECT_TRUE(s.at("13").isApprox(Eigen::Vector3d(7.06532, 7.52715, 11.0404)));
  EXPECT_EQ(s.count("23"), 0u);
  // Bregma-lambda about 4 mm apart.
  EXPECT_NEAR((t.at("13") - t.at("16")).norm(), 4.2, 0.5);
  EXPECT_NEAR((s.at("13") - s.at("16")).norm(), 4.2, 0.5);
}

TEST(Landmarks, FormatsAndSpaces) {
  testing::TempDir dir;
  const Eigen::Vector3d lps(-1.5, -2, 3), ras(1.5, 2, 3);
  testing::WriteText(dir / "a.fcsv",
                     "# Markups fiducial file version = 4.11\n# CoordinateSystem = RAS\n"
                     "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
                     "vtkMRMLMarkupsFiducialNode_0,1.5,2,3,0,0,0,1,1,1,1,bregma,,\n"
                     "vtkMRMLMarkupsFiducialNode_1,0,0,0,0,0,0,1,1,1,1,,,\n");
  const auto a = ReadLandmarks(dir / "a.fcsv");
  EXPECT_TRUE(a.at("bregma").isApprox(lps));
  EXPECT_EQ(a.count("2"), 1u);  // no label: the row
  testing::WriteText(dir / "old.fcsv", "# CoordinateSystem = 0\n7,1.5,2,3,0,0,0,1,1,1,1,L,,\n");
  EXPECT_TRUE(ReadLandmarks(dir / "old.fcsv").at("L").isApprox(lps));  // 0 = RAS

  testing::WriteText(dir / "b.mrk.json",
                     R"({"markups":[{"coordinateSystem":"RAS","coordinateUnits":"mm",
                        "controlPoints":[{"label":"13","position":[1.5,2,3]},
                        {"label":"16","position":[0,0,0],"positionStatus":"missing"}]}]})");
  const auto b = ReadLandmarks(dir / "b.mrk.json");
  EXPECT_EQ(b.size(), 1u);
  EXPECT_TRUE(b.at("13").isApprox(lps));

  testing::WriteText(dir / "c.csv", "# RAS\n1.5,2,3\n4,5,6\n");
  const auto c = ReadLandmarks(dir / "c.csv");
  EXPECT_TRUE(c.at("1").isApprox(lps));
  EXPECT_TRUE(c.at("2").isApprox(Eigen::Vector3d(-4, -5, 6)));
  testing::WriteText(dir / "d.csv", "x,y,z\n-1.5,-2,3\n");
  EXPECT_TRUE(ReadLandmarks(dir / "d.csv", LandmarkSpace::kLps).at("1").isApprox(lps));
  EXPECT_TRUE(ReadLandmarks(dir / "d.csv", LandmarkSpace::kRas).at("1").isApprox(ras));
  ExpectInputError([&] { ReadLandmarks(dir / "c.csv", LandmarkSpace::kLps); }, "c.csv");
  ExpectInputError([&] { ReadLandmarks(dir / "b.mrk.json", LandmarkSpace::kLps); }, "b.mrk.json");
}

TEST(Landmarks, BadInputThrowsNamingTheFile) {
  testing::TempDir dir;
  ExpectInputError([&] { ReadLandmarks(dir / "none_LPS.csv"); }, "none_LPS.csv");
  testing::WriteText(dir / "bad_LPS.csv", "x,y,z\n1,2,3\n1,abc,3\n");
  ExpectInputError([&] { ReadLandmarks(dir / "bad_LPS.csv"); }, "bad_LPS.csv");
  testing::WriteText(dir / "short_LPS.csv", "1,2,3\n1,2\n");
  ExpectInputError([&] { ReadLandmarks(dir / "short_LPS.csv"); }, "short_LPS.csv");
  testing::WriteText(dir / "nan_LPS.csv", "1,2,nan\n");
  ExpectInputError([&] { ReadLandmarks(dir / "nan_LPS.csv"); }, "nan_LPS.csv");
  testing::WriteText(dir / "nospace.csv", "1,2,3\n");
  ExpectInputError([&] { ReadLandmarks(dir / "nospace.csv"); }, "nospace.csv");
  testing::WriteText(dir / "empty_LPS.csv", "x,y,z\n");
  ExpectInputError([&] { ReadLandmarks(dir / "empty_LPS.csv"); }, "empty_LPS.csv");
  testing::WriteText(dir / "dup.mrk.json",
                     R"({"markups":[{"coordinateSystem":"LPS","controlPoints":[
                        {"label":"1","position":[1,2,3]},{"label":"1","position":[1,2,4]}]}]})");
  ExpectInputError([&] { ReadLandmarks(dir / "dup.mrk.json"); }, "dup.mrk.json");
  testing::WriteText(dir / "broken.mrk.json", "{\"markups\": [");
  ExpectInputError([&] { ReadLandmarks(dir / "broken.mrk.json"); }, "broken.mrk.json");
  testing::WriteText(dir / "ijk.fcsv", "# CoordinateSystem = 2\n1,1,2,3,0,0,0,1,1,1,1,a,,\n");
  ExpectInputError([&] { ReadLandmarks(dir / "ijk.fcsv"); }, "ijk.fcsv");
}

// ---------------------------------------------------------------------------------------------
// The micro-CT assets

// Distance from p to triangle (a, b, c) (Ericson, Real-Time Collision Detection, 5.1.5).
double PointTriangleDistance(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                             const Eigen::Vector3d& b, const Eigen::Vector3d& c) {
  const Eigen::Vector3d ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return ap.norm();
  const Eigen::Vector3d bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return bp.norm();
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return (p - (a + d1 / (d1 - d3) * ab)).norm();
  const Eigen::Vector3d cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return cp.norm();
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return (p - (a + d2 / (d2 - d6) * ac)).norm();
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && d4 - d3 >= 0 && d5 - d6 >= 0) {
    return (p - (b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b))).norm();
  }
  const double denom = 1 / (va + vb + vc);
  return (p - (a + ab * (vb * denom) + ac * (vc * denom))).norm();
}

// Nearest point of the mesh, brute force with a cheap cull: a triangle can only beat the best so
// far if its first vertex is within best + the longest edge.
double DistanceToMesh(const TriangleMesh& m, const Eigen::Vector3d& p, double longest_edge) {
  double best = std::numeric_limits<double>::infinity();
  for (const Eigen::Vector3f& v : m.vertices_mm)
    best = std::min(best, (v.cast<double>() - p).norm());
  for (const Eigen::Vector3i& f : m.faces) {
    const Eigen::Vector3d a = m.vertices_mm[f[0]].cast<double>();
    if ((a - p).norm() > best + longest_edge) continue;
    best = std::min(best, PointTriangleDistance(p, a, m.vertices_mm[f[1]].cast<double>(),
                                                m.vertices_mm[f[2]].cast<double>()));
  }
  return best;
}

struct CtAsset {
  std::string name, volume, landmarks;
};

class CtAssets : public ::testing::TestWithParam<CtAsset> {};

constexpr double kLandmarkMedianTolMm = 0.1;  // the issue's bound for the dorsal midline

TEST_P(CtAssets, DorsalMidlineLandmarksLieOnTheSurface) {
  const CtAsset& a = GetParam();
  const auto start = std::chrono::steady_clock::now();
  const CtSurface s = ExtractCtSurface(kCtAssets / a.volume, {});
  const double total =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const auto lm = ReadLandmarks(kCtAssets / a.landmarks);

  std::cout << a.name << ": " << s.dims.transpose() << " voxels of " << s.spacing_mm.transpose()
            << " mm, threshold " << s.threshold << (s.otsu ? " (Otsu)" : "") << ", "
            << s.isosurface_triangles << " isosurface triangles in " << s.components
            << " components -> " << s.mesh.faces.size() << " triangles, "
            << s.mesh.vertices_mm.size() << " vertices; boundary edges "
            << s.topology.boundary_edges << ", non-manifold edges " << s.topology.nonmanifold_edges
            << "\n  stages (s):";
  for (const auto& [stage, sec] : s.stage_seconds) std::cout << " " << stage << " " << sec;
  std::cout << "; total " << total << "\n";

  double longest_edge = 0;
  for (const Eigen::Vector3i& f : s.mesh.faces) {
    for (int k = 0; k < 3; ++k) {
      longest_edge =
          std::max(longest_edge,
                   static_cast<double>(
                       (s.mesh.vertices_mm[f[k]] - s.mesh.vertices_mm[f[(k + 1) % 3]]).norm()));
    }
  }
  std::vector<double> midline;
  std::cout << "  dorsal midline landmark distances (mm):";
  for (const std::string id : {"13", "16", "51", "19"}) {
    if (lm.count(id) == 0) continue;
    const double d = DistanceToMesh(s.mesh, lm.at(id), longest_edge);
    midline.push_back(d);
    std::cout << " " << id << " " << d;
  }
  std::cout << "\n";
  ASSERT_GE(midline.size(), 2u);
  std::sort(midline.begin(), midline.end());
  const size_t n = midline.size();
  const double median = n % 2 ? midline[n / 2] : 0.5 * (midline[n / 2 - 1] + midline[n / 2]);
  EXPECT_LT(median, kLandmarkMedianTolMm) << a.name;
  std::cout << "  median " << median << "\n";

  // Outward normals: at bregma, on the dorsal surface, the normal points away from the bone's
  // centre.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3f& v : s.mesh.vertices_mm) centroid += v.cast<double>();
  centroid /= static_cast<double>(s.mesh.vertices_mm.size());
  size_t nearest = 0;
  for (size_t i = 0; i < s.mesh.vertices_mm.size(); ++i) {
    if ((s.mesh.vertices_mm[i].cast<double>() - lm.at("13")).squaredNorm() <
        (s.mesh.vertices_mm[nearest].cast<double>() - lm.at("13")).squaredNorm()) {
      nearest = i;
    }
  }
  EXPECT_GT(s.mesh.normals[nearest].cast<double>().dot((lm.at("13") - centroid).normalized()), 0.5);
  EXPECT_GT(SignedVolume(s.mesh), 0);
  EXPECT_LE(s.mesh.faces.size(), 400000u);
}

INSTANTIATE_TEST_SUITE_P(
    MouseCt, CtAssets,
    ::testing::Values(CtAsset{"template", "template/low_res_skull_only.nii.gz",
                              "template/low_res_skull_only_LM_LPS.csv"},
                      CtAsset{"A_J", "strains/A_J_.nii.gz", "strains/A_J_.mrk.json"},
                      CtAsset{"BALB_CJ", "strains/BALB_CJ_.nii.gz", "strains/BALB_CJ_.mrk.json"},
                      CtAsset{"C3H_HEJ", "strains/C3H_HEJ_.nii.gz", "strains/C3H_HEJ_.mrk.json"},
                      CtAsset{"C57BL6_J", "strains/C57BL6_J_.nii.gz", "strains/C57BL6_J_.mrk.json"},
                      CtAsset{"DBA_2J", "strains/DBA_2J_.nii.gz", "strains/DBA_2J_.mrk.json"},
                      CtAsset{"FVB_NJ", "strains/FVB_NJ_.nii.gz", "strains/FVB_NJ_.mrk.json"}),
    [](const ::testing::TestParamInfo<CtAsset>& info) { return info.param.name; });

}  // namespace
}  // namespace twin::sim
