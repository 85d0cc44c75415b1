// Benchmarks that print and record figures: medians of interleaved repeats, and ratios against a
// baseline run in the same process (bare Embree rays, bare OpenCV SGBM, Open3D's colored ICP).
#pragma once

#include <filesystem>
#include <optional>

#include "pipeline/stereo/disparity.hpp"
#include "sim/scene.hpp"
#include "validation/assets.hpp"
#include "validation/log.hpp"

namespace twin::validation {

struct BenchOptions {
  std::filesystem::path json;  // the figures are written here (required)
  int repeats = 15;            // timed repetitions, >= 1
  std::optional<int> threads;  // render threads (bench render), 0 = all cores

  // Throws InputError naming the field.
  void Check() const;
};

// Stereo pairs per second with all ground truth, against the backend's bare primary visibility
// (Embree: streams of the same primary rays; gl: both views rasterised and read back), at 1
// sample per pixel; scene.render.backend chooses the renderer.
void RunBenchRender(const sim::Scene& scene, const BenchOptions& o, const Log& log);

// Row alignment + SGBM + linear model + compensation to a coloured cloud, against a bare
// cv::StereoSGBM::compute of the same options on the same rendered pair.
void RunBenchReconstruct(const sim::Scene& scene, const BenchOptions& o, const Log& log);

// RANSAC + colored ICP (R+Cs+Co) on frame 0 of a skull sequence, the model prepared once; and ICP
// alone, class-blind, against Open3D's colored ICP when it is built in.
void RunBenchRegister(const sim::Scene& sequence, const BenchOptions& o, const Log& log);

// The segmenter on frame 0's left image of a skull sequence (segment.ms), and the whole chain
// per frame with its labels (scheme.ms: stereo + segment + Cloud B + register).
void RunBenchSegment(const sim::Scene& sequence, const std::filesystem::path& model,
                     const BenchOptions& o, const Log& log);

// A sequence's bags (MCAP with zstd, ROS 1 with lz4) written frame by frame from memory, as
// `render --bag` writes them, against the PNGs a render writes of the same frames (left, right
// and their labels; the ratio of total times), and their sizes against the whole folder's.
struct BagBenchOptions {
  std::filesystem::path json;
  int frames = 0;  // 0: the scene's
};
void RunBenchBag(const sim::Scene& sequence, const BagBenchOptions& o, const Log& log);

// A real rectified pair with ground truth (Middlebury layout: 8-bit disparity of the left view,
// 0 = unknown, divided by truth_scale): ComputeDisparity (the pipeline's, with refinement) against
// bare cv::StereoSGBM of the same options on the same grey pair; the share of known pixels wrong by
// more than 2 px or invalid, the median error and the median time of each.
struct StereoPairOptions {
  std::filesystem::path left = DefaultAsset("assets/stereo_aloe/aloeL.jpg"),
                        right = DefaultAsset("assets/stereo_aloe/aloeR.jpg"),
                        truth = DefaultAsset("assets/stereo_aloe/aloeGT.png"), json;
  double truth_scale = 1;
  int repeats = 5;
  pipeline::SgbmOptions sgbm;  // the command sets 0..256, block 5 (the data's reference)
  void Check() const;
};
void RunBenchStereoPair(const StereoPairOptions& o, const Log& log);

// locate (bregma and lambda) on a photograph resized to size_px x size_px (its scale with it),
// against the segmenter's pass alone on the image locate segments.
struct LocateBenchOptions {
  std::filesystem::path image = DefaultAsset("assets/real_skull_photos/IMG_3014.png");
  double pixel_um = 25.55;  // the photograph's (truth.csv)
  int size_px = 1024;
  std::filesystem::path model = DefaultAsset("assets/locate/model.pt"), json;
  int repeats = 15, threads = 0;
  void Check() const;
};
void RunBenchLocate(const LocateBenchOptions& o, const Log& log);

// Start-up: the median wall time of this program printing a command's help (`startup.ms`),
// against starting /bin/true, and of `segment` on a 64 x 64 image, which also loads libtorch's
// module and the model; each a child process, interleaved.
struct StartupBenchOptions {
  std::filesystem::path model = DefaultAsset("assets/segmenter/model.pt"), json;
  int repeats = 21;
  void Check() const;
};
void RunBenchStartup(const StartupBenchOptions& o, const Log& log);

}  // namespace twin::validation
