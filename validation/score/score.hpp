// Scores of estimates that any program wrote, against the exact ground truth of rendered frames.
// The `score` commands and the experiments call the same functions, so a figure from `score` and
// from an experiment agree to the last digit on the same estimate.
// Frames: cam_left (x right, y down, z along the left optical axis), rig, lm and lm' (the linear
// model's, sheared and desheared), skull (bregma origin); mm, pixels, degrees.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/segmentation/segmenter.hpp"
#include "sim/renderer.hpp"
#include "sim/scene.hpp"
#include "validation/ground_truth/ground_truth.hpp"

namespace twin::validation {

// What a rendered frame's files say (`render`, DESIGN.md): the left view's exact disparity
// x_left - x_right (px, NaN where the right camera does not see the point), depth (z in
// cam_left, mm), labels, cameras.json and poses.json.
struct FrameTruth {
  cv::Mat disparity_left, depth_left;  // CV_32F
  cv::Mat labels_left;                 // CV_8U
  RigCameras cameras;
  std::map<std::string, Eigen::Isometry3d> cam_left_from;  // by object name
  std::map<std::string, std::string> unusable_poses;       // not rigid: why
  std::string source;                                      // the folder, for messages

  // Throws InputError naming the missing or malformed file.
  static FrameTruth Load(const std::filesystem::path& frame_dir);
  // The same from memory, through the same JSON as the files (identical numbers).
  static FrameTruth Of(const sim::Scene& scene, const sim::StereoRig& rig, const sim::Frame& frame);
  // Throws InputError naming the frame if there is no such object.
  const Eigen::Isometry3d& CamLeftFrom(const std::string& object) const;
};

// One estimate's errors over the truth pixels (or points).
struct BadFraction {
  double threshold = 0;
  double of_all = 0;    // |error| > threshold or no estimate, over every truth pixel
  double of_valid = 0;  // |error| > threshold, over the estimated ones
};
struct ErrorStats {
  size_t truth = 0, estimated = 0;  // truth pixels or points; of those, with a finite estimate
  double valid_fraction = 0;        // estimated / truth
  double offset = 0;                // the constant removed (median error), 0 without
  double rmse = 0, mean = 0, median_abs = 0, p95_abs = 0;  // after the offset; NaN when none
  std::vector<BadFraction> bad;
};
nlohmann::json ToJson(const ErrorStats& s);

// errors: estimate - truth of the estimated points; `truth` counts every truth point.
ErrorStats Statistics(std::vector<double> errors, size_t truth, bool remove_median,
                      const std::vector<double>& bad_thresholds);

enum class DisparitySign { kLeftMinusRight, kRightMinusLeft };
// Over the pixels both cameras see (finite exact disparity); estimate CV_32F, non-finite =
// invalid. Bad-0.5/1/2 px. Throws InputError when the sizes differ.
ErrorStats ScoreDisparity(const FrameTruth& t, const cv::Mat& estimate,
                          DisparitySign sign = DisparitySign::kLeftMinusRight);

// Where a depth estimate lives: z in cam_left, or the linear model's z (rig z - d_c).
enum class DepthFrame { kCamLeft, kLm };
DepthFrame ParseDepthFrame(const std::string& name);  // cam_left, lm
// Per-pixel depth error (mm) over the pixels both cameras see, bad-0.05/0.1/0.2 mm. The lm frame's
// origin d_e is unknown to a pipeline: `remove_offset` takes out the median error first.
ErrorStats ScoreDepthMap(const FrameTruth& t, const cv::Mat& estimate, DepthFrame frame,
                         bool remove_offset, cv::Mat* error_map = nullptr);
// Per-point depth error (mm) of a cloud in cam_left: each point's z against the exact depth
// interpolated at its projection into the left image; truth = the points that land on a surface
// pixel both cameras see.
ErrorStats ScoreDepthCloud(const FrameTruth& t, const io::ColoredCloud& cloud, bool remove_offset);

// Per-class and mean IoU of a label image (class ids) against the frame's left labels.
pipeline::SegmentationScores ScoreSegmentation(const FrameTruth& t, const cv::Mat& labels);
nlohmann::json ToJson(const pipeline::SegmentationScores& s);

// The exact pose of a model in the frame an estimate is given in, and where the specimen's
// landmarks and planned craniotomy rim really are there.
struct PoseTruth {
  Eigen::Isometry3d frame_from_model;
  Eigen::Vector3d bregma, lambda;
  std::vector<Eigen::Vector3d> rim;
};
// The model's own lambda and rim (skull frame; bregma is its origin).
struct ModelPoints {
  Eigen::Vector3d lambda;
  std::vector<Eigen::Vector3d> rim;
};
struct PoseScore {
  double e_t_mm = 0, e_r_deg = 0, bregma_mm = 0, lambda_mm = 0, rim_mm = 0;
  Eigen::Vector3d bregma_d_mm = Eigen::Vector3d::Zero();  // along the skull's axes
  // The rotation error as a rotation vector about the model's axes (deg): x pitch, y roll, z yaw
  // for a skull.
  Eigen::Vector3d r_axes_deg = Eigen::Vector3d::Zero();
};
PoseScore ScorePose(const Eigen::Isometry3d& frame_from_model, const PoseTruth& truth,
                    const ModelPoints& model);
// The truth in cam_left: the specimen's pose, landmarks and rim (skull frame) moved by it.
PoseTruth CamLeftTruth(const Eigen::Isometry3d& cam_left_from_skull, const Eigen::Vector3d& lambda,
                       const std::vector<Eigen::Vector3d>& rim);
// The truth in lm or lm': the pose is the rigid fit lm_from_skull (TruthInLm); the landmarks and
// rim go through the exact mapping (NaN where a point does not project into both cameras).
PoseTruth LmTruth(const LmMapper& map, const Eigen::Isometry3d& lm_from_skull,
                  const Eigen::Isometry3d& cam_left_from_skull, const Eigen::Vector3d& lambda,
                  const std::vector<Eigen::Vector3d>& rim);

// Registration estimates: frame index -> frame_from_model; a frame that is absent or null failed.
// JSON {"poses": [{"frame": i, "target_from_source": 4x4 rows | null}]} (also a bare array of
// those, or `register --json` objects with "success"), or CSV `frame,m00,...,m33` (row-major;
// empty cells: failed). Throws InputError naming the file and the entry.
std::map<int, std::optional<Eigen::Isometry3d>> ReadPoseEstimates(const std::filesystem::path& f);
void WritePoseEstimates(const std::filesystem::path& f,
                        const std::map<int, std::optional<Eigen::Isometry3d>>& poses,
                        const std::string& frame_name);

// A float image estimate: float TIFF or EXR (any channel count 1), 16-bit PNG divided by `scale`
// (0 = invalid), or .npy (float32/float64/int16/uint16, 2-D, C order). Non-finite = invalid.
// Throws InputError naming the file.
cv::Mat ReadFloatEstimate(const std::filesystem::path& f, double png_scale);

}  // namespace twin::validation
