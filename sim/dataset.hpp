// Synthetic segmentation datasets: every sample a scene drawn from the ranges of a dataset YAML
// (scenes/dataset.yaml) around a base scene (the surgical field), rendered with exact labels.
// Poses and lengths are in the base scene's frames and millimetres; angles in degrees.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "sim/scene.hpp"

namespace twin::sim {

struct Range {
  double lo = 0, hi = 0;
  double At(double u) const { return lo + (hi - lo) * u; }  // u in [0, 1)
};

// Where a split's specimens come from: procedural seeds in [seed_lo, seed_hi) and micro-CT
// strains (folders written by `mscs-twin skull`, by name).
struct DatasetSplit {
  int64_t seed_lo = 0, seed_hi = 0;
  std::vector<std::string> strains;
};

struct DatasetConfig {
  std::string source;  // the file, for messages
  uint64_t seed = 1;
  std::filesystem::path base_scene;  // the surgical field; its object "skull" is replaced
  std::string view = "left";         // left, right or both
  std::string image_format = "png";  // png (lossless, after the JPEG round trip) or jpeg
  double test_fraction = 0.15;
  double ct_fraction = 0.4;  // of the samples whose split has strains
  DatasetSplit train, test;
  // The strains' micro-CTs: <ct_dir>/<strain>.nii.gz and <strain>.mrk.json, bregma and lambda by
  // landmark id.
  std::filesystem::path ct_dir;
  std::string bregma_id = "13", lambda_id = "16";
  // The skull's pose about the base scene's: shift in the rig frame (mm), rotation about the
  // skull's own x (pitch), y (roll) and z (yaw) axes (deg); each uniform in [-v, v].
  double shift_mm[3] = {1.5, 1.5, 1.0};
  double rotation_deg[3] = {6, 6, 25};
  // The bone (SkullAppearance) and the skull material.
  Range pinkness{0.1, 1.0}, mottle{0.0, 0.35}, suture_contrast{0.2, 0.7},
      suture_half_width_mm{0.05, 0.12}, vessels{2, 10}, blood_spots{0, 8};
  Range specular{0.1, 0.8}, shininess{20, 150};  // wet bone and saline: sharper highlights
  // The field: each flap's distance from the midline, the drill's presence and place.
  Range flap_x_mm{6.3, 8.5};
  double drill_probability = 0.6;
  Range drill_x_mm{-4, 4}, drill_y_mm{-5, 5}, drill_height_mm{0.2, 3.0};
  // The head around the skull (an object named "head" in the base scene, posed with the skull):
  // its coat by weight (black, agouti, white, grey), the opening, the hair.
  double coat_weights[4] = {0.5, 0.3, 0.1, 0.1};
  Range opening_x_mm{3.8, 6.5}, opening_y_mm{5.5, 9.5}, opening_center_y_mm{-3.5, 0.0},
      hair_angle_deg{-25, 25}, hair_length_mm{1.5, 3.5}, skin_edge_mm{0.15, 0.8}, whiskers{0, 30};
  // Living bone (SkullAppearance).
  Range translucency{0, 0}, parietal_pallor{0, 0}, brain_vessels{0, 0}, suture_blood{0, 0},
      dry_patches{0, 0}, blood_pools{0, 0};
  // The whole field turned about the rig's z through the skull (the head points any way in the
  // image), and the head holder's presence.
  Range in_plane_deg{0, 0};
  double holder_probability = 1.0;
  // The background plate's albedo (a grey level with its speckle's dark end at 0.6 of it).
  Range background{0, 0};
  // Light and camera.
  Range light_intensity{0.5, 1.1}, ambient{0.03, 0.12}, exposure{0.75, 1.3},
      white_balance{0.88, 1.12}, f_number{8, 14}, read_noise_e{2, 12}, jpeg_quality{60, 98};
  double defocus_probability = 0.3;  // defocus needs 4 samples per pixel: slower
  // The pixel's size at the skull, µm, drawn log-uniformly (lens magnification and focal length
  // changed together, the working distance kept); {0, 0}: the base scene's.
  Range pixel_um{0, 0};
  // Gaussian blur of the image (sigma, px) after rendering and before the JPEG round trip (a
  // shaken or focused-off photograph); the labels stay exact.
  Range blur_px{0, 0};
};

// Reads a dataset YAML strictly (an unknown key is an InputError naming file and key); relative
// paths are relative to the file's folder.
DatasetConfig LoadDatasetConfig(const std::filesystem::path& path);
// A sample's image size in pixels (width, height): the base scene's sensor over its binning, read
// from its YAML without building the scene (for the up-front disk check).
std::pair<int, int> DatasetImageSize(const DatasetConfig& c);

// One sample's draw: a pure function of (config seed, index).
struct DatasetSample {
  int index = 0;
  bool test = false;
  std::string specimen;  // "procedural seed N" or the strain's name
  int procedural_seed = -1;
  std::string strain;  // empty: procedural
  uint64_t scene_seed = 0;
  int jpeg_quality = 95;
  double blur_px = 0;      // the image's Gaussian blur, sigma in px (0: none)
  std::string scene_yaml;  // the whole scene, as ParseScene reads it
};

// Whether sample `index` is in the test split (the draw's first number; no scene is built).
bool IsTestSample(const DatasetConfig& config, int index);

// Draws sample `index`. `strain_folder(name)` gives the folder of a strain's skull specimen.
DatasetSample DrawDatasetSample(
    const DatasetConfig& config, int index,
    const std::function<std::filesystem::path(const std::string&)>& strain_folder);

}  // namespace twin::sim
