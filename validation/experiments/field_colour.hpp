// CIELAB statistics of the surgical field's regions (exposed parietal bone, the sagittal suture,
// fur) in real photographs or in the twin's dataset images. Every image's regions are laid out
// from its bregma and lambda pixels and its scale at the skull, by the same rule for photographs
// and twin images, so that the two are measured alike (`mscs-twin experiment colour`).
// Pixels: x right, y down, (0, 0) the centre of the top-left pixel. CIELAB: D65, from sRGB 8-bit
// (OpenCV's BGR2Lab on [0, 1] floats): L* in [0, 100].
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "validation/log.hpp"

namespace twin::validation {

// An image with its bregma and lambda and its scale at the skull.
struct LandmarkedImage {
  std::filesystem::path image;
  std::string name;  // for tables
  Eigen::Vector2d bregma_px{0, 0}, lambda_px{0, 0};
  double pixel_um = 0;  // µm at the skull per pixel
  // A point on the coat (hand-marked on photographs; on the twin a point of the head's fur that
  // the camera sees); NaN: none.
  Eigen::Vector2d fur_px{std::nan(""), std::nan("")};
  // Dataset images: both points in view and unhidden, and the exact labels' file.
  bool visible = true;
  std::filesystem::path labels;
};

// Reads a truth table in the layout of assets/real_skull_photos/truth.csv (header
// image,bregma_x,bregma_y,lambda_x,lambda_y,pixel_um; images relative to the file's folder).
// Throws InputError naming the file and line for a missing column, a bad number, a missing image.
std::vector<LandmarkedImage> ReadLandmarkTruth(const std::filesystem::path& csv);

// Adds the fur points of a CSV (image,fur_x,fur_y) to the images it names; an image it names
// that is not in `images` is an InputError.
void ReadFurPoints(const std::filesystem::path& csv, std::vector<LandmarkedImage>* images);

// The images of a folder written by `mscs-twin dataset` (split `split`, at most `limit`, -1 all),
// with the bregma and lambda pixels and scale its meta gives for every view.
std::vector<LandmarkedImage> ReadDatasetLandmarks(const std::filesystem::path& dir,
                                                  const std::string& split, int limit);

// The regions of one image (CV_8U masks, 255 inside), from the skull axis u (lambda to bregma)
// and its normal v, in mm from bregma with s along u and t along v, L the bregma-lambda distance:
//   bone:   -0.85 L <= s <= -0.15 L, 0.5 mm <= |t| <= 2 mm (both parietals, off the sutures);
//   suture: over the same s, within |t| <= 0.25 mm, the darkest pixel (L*) of every 1-pixel step
//           in s (the sagittal suture, which meanders about the bregma-lambda line);
//   fur:    within 1 mm in s and t of the image's fur point (none without one).
struct FieldRegions {
  cv::Mat bone, suture, fur;
};
FieldRegions MeasureRegions(const cv::Mat& lab, const LandmarkedImage& im);

struct LabStats {
  int64_t pixels = 0;
  Eigen::Vector3d mean{0, 0, 0}, stddev{0, 0, 0};  // L*, a*, b*
};

// Over a set of images, each weighted alike: the mean of the images' means, and the spread of
// all their pixels (the pooled standard deviation about that mean).
struct RegionSummary {
  int images = 0;  // with at least 20 pixels in the region
  Eigen::Vector3d mean{0, 0, 0}, spread{0, 0, 0};
};

struct ColourOptions {
  std::filesystem::path truth;       // a truth CSV of photographs, or
  std::filesystem::path fur_points;  // with `truth`: a point on the coat per photograph
  std::filesystem::path data_dir;    // a dataset folder
  std::string split = "test";
  int limit = -1;
  std::filesystem::path out_dir;    // per-image CSV and region overlays
  std::filesystem::path reference;  // optional: another run's JSON, to compare with
  void Check() const;
};

inline constexpr std::array<const char*, 3> kFieldRegionNames = {"bone", "suture", "fur"};

struct ColourResult {
  std::string source;
  std::vector<std::string> images;
  std::vector<std::array<LabStats, 3>> per_image;  // bone, suture, fur
  std::array<RegionSummary, 3> summary;
  // Against the reference, when one was given: ΔE (CIE76) of the regions' means, and the ratio
  // of the bone's a* spread to the reference's.
  bool compared = false;
  std::array<double, 3> delta_e{0, 0, 0};
  double bone_a_spread_ratio = 0;
};

ColourResult RunColourExperiment(const ColourOptions& o, const Log& log);

// colour.<region>.{L,a,b,spread_L,spread_a,spread_b,images}; with a reference
// colour.<region>.delta_e and colour.bone.a_spread_ratio.
nlohmann::json ToJson(const ColourResult& r);

}  // namespace twin::validation
