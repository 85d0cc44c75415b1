// A procedural mouse cranial vault with individual variation (issue: the specimen).
// Frame skull: origin at bregma, +x to the animal's right, +y rostral, +z dorsal; millimetres.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "sim/mesh.hpp"

namespace twin::sim {

// Individual variation, drawn from a seed; seed 0 is the template (all at their centre values).
// The template's shape is fitted to the six strains of the Maga et al. 2017 micro-CT atlas
// (`mscs-twin experiment fidelity`, README): their mean vault, and their spread for the seeds.
struct SkullParams {
  double scale = 1.0;                         // overall size
  double lambda_y_mm = -4.07;                 // bregma-lambda distance, along -y
  double rostral_drop_mm = 2.79;              // below bregma at 8 mm rostral
  double caudal_drop_mm = 0.62;               // below lambda-level at 7 mm caudal
  double lateral_drop_mm = 1.18;              // below bregma at 4 mm lateral
  double lateral_quartic = 0.42;              // share of the lateral drop in x^4 (the rest: x^2)
  double bulge_mm = 0.36;                     // above bregma level midway to lambda
  double half_width_mm = 4.59;                // widest, caudal of lambda
  double widest_y_mm = -4.5;                  // where the vault is widest
  double rostral_taper = 0.64;                // the width lost from there to the rostral end
  double caudal_taper = 0.2;                  // and to the caudal end
  double y_min_mm = -7.66, y_max_mm = 11.93;  // caudal and rostral ends of the vault patch
  double suture_half_width_mm = 0.09;
  double groove_depth_mm = 0.04;
  double coronal_curvature = 0.07;   // coronal suture: y = k x^2 (bends rostrally)
  double lambdoid_curvature = 0.04;  // lambdoid suture: y = lambda + k x^2 (bends rostrally)
  double suture_wiggle_mm = 0.04;    // amplitude of the midline sutures' meander
  double suture_phase = 0.0;
  double thickness_base_mm = 0.33;    // bone away from sutures, varies +-0.06
  double thickness_suture_mm = 0.66;  // along the sutures
  Eigen::Vector3f bone_color{0.92f, 0.85f, 0.72f};
  int vessels = 5;
  int blood_spots = 3;  // dried blood on the bone, 0.1-0.35 mm across
  uint64_t texture_seed = 0;
  // Appearance only (the shape ignores them); the defaults are the dry, ivory bone of the
  // registration experiments, the dataset draws them.
  double pinkness = 0.0;         // 0: dry ivory bone; 1: fresh bone, the blood showing through
  double mottle = 0.0;           // relative redness varying across the bone over about 1.5 mm
  double suture_contrast = 0.5;  // how much a suture's centre darkens the bone, 0..1
  // Living bone (all 0: the dry bone above). translucency: how much of the brain's red-purple
  // and its surface vessels (brain_vessels veins either side, and the sinuses under the sagittal
  // and lambdoid sutures) shows through the thin bone, 0..1; suture_blood: the sutures' blood,
  // 0..1; dry_patches: the share of the vault in white, dried patches, 0..1; blood_pools: pools
  // and smears of blood on the bone.
  double translucency = 0.0;
  // How pale the parietal plates are against the translucent frontal and interparietal bone,
  // 0..1: fresh parietals look whitish between the sinuses, their rims (along the sutures)
  // darker.
  double parietal_pallor = 0.0;
  int brain_vessels = 0;
  double suture_blood = 0.0;
  double dry_patches = 0.0;
  int blood_pools = 0;

  static SkullParams FromSeed(uint64_t seed);
};

// The bone's mean colour (linear RGB): bone_color moved towards fresh bone by pinkness.
Eigen::Vector3f BoneColor(const SkullParams& p);

// What a scene or a dataset sets of a specimen's look (`appearance:` of a skull object); unset
// fields keep the specimen's own.
struct SkullAppearance {
  std::optional<double> pinkness, mottle, suture_contrast, suture_half_width_mm;
  std::optional<int> vessels, blood_spots;
  std::optional<double> translucency, suture_blood, dry_patches, parietal_pallor;
  std::optional<int> brain_vessels, blood_pools;
  std::optional<uint64_t> texture_seed;
  void ApplyTo(SkullParams* p) const;
};

// A skull's dorsal vault as the microscope sees it, over (x, y) of the skull frame (mm): the
// procedural model, or a map measured on a real skull's mesh (sim/dorsal_map.hpp). Cloud A, the
// craniotomy plan and the registration experiment's ground truth read skulls through it.
class SkullSurface {
 public:
  virtual ~SkullSurface() = default;
  // Whether (x, y) is on the dorsal vault (the part Cloud A samples and the sutures texture).
  virtual bool Contains(double x, double y) const = 0;
  virtual double OuterHeight(double x, double y) const = 0;  // dorsal surface z, mm
  // Bone thickness from the outer to the inner table along the outer normal, mm; NaN: unknown.
  virtual double Thickness(double x, double y) const = 0;
  virtual uint8_t Label(double x, double y) const = 0;  // class of DESIGN.md; 0 off the vault
  // The (x, y) rectangle that holds the vault.
  virtual Eigen::Vector2d ExtentMin() const = 0;
  virtual Eigen::Vector2d ExtentMax() const = 0;
};

// The analytic surface the mesh samples; every query is in the skull frame.
class SkullModel final : public SkullSurface {
 public:
  explicit SkullModel(const SkullParams& p);
  const SkullParams& params() const { return p_; }
  double HalfWidth(double y) const;                       // footprint half-width at y
  bool Contains(double x, double y) const override;       // inside the footprint
  double OuterHeight(double x, double y) const override;  // grooves included
  double Thickness(double x, double y) const override;    // along the outer normal
  double SutureDistance(double x, double y) const;        // to the nearest suture line
  uint8_t Label(double x, double y) const override;       // class of DESIGN.md
  Eigen::Vector2d ExtentMin() const override { return {-p_.half_width_mm, p_.y_min_mm}; }
  Eigen::Vector2d ExtentMax() const override { return {p_.half_width_mm, p_.y_max_mm}; }
  Eigen::Vector3f Albedo(double x, double y) const;      // bone, sutures, vessels
  Eigen::Vector3f BoneAlbedo(double x, double y) const;  // bone grain alone
  Eigen::Vector3d OuterNormal(double x, double y) const;
  Eigen::Vector3d Bregma() const;
  Eigen::Vector3d Lambda() const;
  double SagittalX(double y) const;  // the midline sutures' x at y

 private:
  double Midline(double y) const;  // height profile along x = 0 without grooves
  SkullParams p_;
  std::vector<Eigen::Vector2d> knots_;                 // midline (y, z)
  std::vector<std::vector<Eigen::Vector2d>> vessels_;  // polylines (x, y)
  std::vector<Eigen::Vector3d> spots_;                 // (x, y, radius)
};

struct Skull {
  SkullParams params;
  TriangleMesh mesh;  // closed, watertight: outer and inner surfaces and the rim; textured
  std::map<std::string, Eigen::Vector3d> landmarks;  // bregma, lambda (on the outer surface)
  cv::Mat thickness_mm;  // CV_32F over the texture's (u, v) grid, row 0 = rostral end
  Eigen::Vector2d uv_min_mm, uv_max_mm;  // (x, y) extent the UVs span
  int grid_cols = 0, grid_rows = 0;      // of each surface
};

// grid: vertices across each surface (u and v); texture_rows: texture height in pixels.
Skull GenerateSkull(uint64_t seed, int grid = 160, int texture_rows = 1024);
// The same from given parameters (a seed's with a scene's appearance, say).
Skull GenerateSkull(const SkullParams& params, int grid = 160, int texture_rows = 1024);

// Colour and label images (and, when given, the thickness) of `model` over [lo, hi] in (x, y),
// `rows` high, row 0 at hi.y (v = 1). With `vault`, only its part gets the sutures, vessels and
// labels (its own); the rest is bone with label 0.
void BakeTextures(const SkullModel& model, const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                  int rows, cv::Mat* color, cv::Mat* labels, cv::Mat* thickness,
                  const SkullSurface* vault = nullptr);

// Textures an external skull mesh already in the skull frame: the template's sutures, bone,
// vessels and labels laid out from its bregma-lambda distance and baked onto planar images over
// the mesh's (x, y) extent. `texture_rows` over the mesh's length.
void TextureFromLandmarks(TriangleMesh* mesh, double bregma_lambda_mm, int texture_rows);

// The paper's pre-operative model, "Cloud A": points on the vault's outer surface on a grid of
// `spacing_mm` in x and y (skull frame, mm; the grid through ExtentMin), each with its class
// label; validation::CloudA adds the label colours of assets/labels.json.
struct LabeledCloud {
  std::vector<Eigen::Vector3f> points_mm;
  std::vector<uint8_t> labels;
};
LabeledCloud SampleCloudA(const SkullSurface& surface, double spacing_mm);

}  // namespace twin::sim
