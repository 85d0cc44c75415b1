// `mscs-twin ci`: a lab's own programs run on rendered scenarios and scored against exact ground
// truth, with thresholds; JUnit XML and Markdown reports for CI systems (GitLab, Jenkins, GitHub).
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "validation/log.hpp"

namespace twin::validation {

struct CiThreshold {
  std::string metric;  // a path into the score's JSON: disparity.rmse, registration.e_t_mm.mean
  std::optional<double> min, max;
};

// One scenario: a scene (with --set variants), the command a lab runs on its frames, the score.
struct CiScenario {
  std::string name;
  std::filesystem::path scene;  // empty: the built-in default scene
  std::vector<std::string> overrides;
  int frames = 1;
  std::optional<int> skull_seed;       // writes the specimen's model folder, {model}
  std::filesystem::path skull_folder;  // or the scene's skull is this `mscs-twin skull` folder
  // Placeholders: {left} {right} {labels} {frame} (a frame folder), {calib} (the bench's linear
  // calibration of the rig), {calib_pinhole}, {model} (the skull folder), {out}, {index},
  // {sequence} (the rendered frames), {suite_dir} (the suite file's folder), {mscs_twin} (this
  // program).
  std::string command;
  bool per_frame = false;  // run the command once per frame ({out} is out/frame_NNNN)
  double timeout_s = 600;
  std::string score;     // disparity, depth, registration, segmentation
  std::string estimate;  // the file the command writes (placeholders allowed); per frame too
  int frame = 0;         // the frame scored (image scores)
  std::string sign = "left-minus-right", frame_of, offset;
  double scale = 0;
  std::vector<CiThreshold> thresholds;
};

struct CiSuite {
  std::string source;
  std::filesystem::path cache_dir;  // rendered scenarios by scene hash
  std::vector<CiScenario> scenarios;
};

// Reads the suite strictly: an unknown key or a bad value is an InputError naming the file and
// the key path; paths are relative to the suite's folder.
CiSuite LoadCiSuite(const std::filesystem::path& file);

struct CiCheck {
  std::string scenario, metric;
  double value = 0;  // NaN when the command or the score failed
  std::optional<double> min, max;
  bool passed = false;
  std::string message;  // names the scenario, the metric, the value and the threshold
  double seconds = 0;
};

struct CiOptions {
  std::filesystem::path out_dir;  // per-scenario outputs (kept for inspection)
  std::filesystem::path junit, markdown;
  std::filesystem::path cache_dir;  // empty: the suite's
  std::vector<std::string> only;    // scenario names (empty: all)
};

// Runs every scenario; returns the checks (one per scenario and metric). Never throws for a
// failing command or score: those fail the scenario's checks with the reason.
std::vector<CiCheck> RunCiSuite(const CiSuite& suite, const CiOptions& o, const Log& log);

// `mscs-twin ci`: the suite file's scenarios run (out_dir empty: out/ci), each failed check
// printed as "FAIL ..." and a count line; returns whether every check passed.
bool RunCiCommand(const std::filesystem::path& suite_file, CiOptions o, const Log& log,
                  const Log& print);

// JUnit XML: one testsuite per scenario, one testcase per metric.
std::string JunitXml(const std::vector<CiCheck>& checks, const std::string& suite_name);
std::string MarkdownSummary(const std::vector<CiCheck>& checks, const std::string& suite_name);

}  // namespace twin::validation
