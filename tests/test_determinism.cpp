// Determinism across thread counts (issue 15): render, reconstruct and register with 1 and 2
// threads write the same bytes (registration: the same result apart from its timings). The
// dataset's and the sweep's are in test_dataset (2 threads against shards on 1) and test_sweep
// (--jobs 2 against --jobs 1, i.e. 1 and 2 threads a cell).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_runner.hpp"
#include "fmt/format.h"
#include "pipeline/io/files.hpp"
#include "test_util.hpp"

namespace twin {
namespace {

namespace fs = std::filesystem;
using testing::Q;
using testing::Result;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;

// The JSON without the keys that time the run.
nlohmann::json WithoutTimings(nlohmann::json j) {
  if (j.is_object()) {
    nlohmann::json out = nlohmann::json::object();
    for (auto& [k, v] : j.items()) {
      if (k.size() >= 3 && k.compare(k.size() - 3, 3, "_ms") == 0) continue;
      out[k] = WithoutTimings(v);
    }
    return out;
  }
  if (j.is_array()) {
    for (auto& v : j) v = WithoutTimings(v);
  }
  return j;
}

TEST(Determinism, RenderReconstructAndRegisterGiveTheSameBytesOnOneAndTwoThreads) {
  TempDir dir;
  for (const char* t : {"1", "2"}) {
    const Result r = RunCli(
        dir, fmt::format("render {}/scenes/skull_sequence.yaml --frames 1 --threads {} --out {}",
                         TWIN_SOURCE_DIR, t, Q(dir / fmt::format("render{}", t))));
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  EXPECT_EQ(testing::FilesUnder(dir / "render1"), testing::FilesUnder(dir / "render2"));

  // The calibration and Cloud A of a one-frame registration experiment.
  const fs::path exp = dir / "exp", frame = dir / "render1" / "frame_0000";
  const Result e = RunCli(dir, "experiment registration --frames 1 --methods R+Cs+Co --out " +
                                   Q(exp) + " --json " + Q(dir / "exp.json"));
  ASSERT_EQ(e.exit_code, 0) << e.err;
  for (const char* t : {"1", "2"}) {
    const fs::path rec = dir / fmt::format("rec{}", t);
    Result r = RunCli(dir, "reconstruct --left " + Q(frame / "left.png") + " --right " +
                               Q(frame / "right.png") + " --calib " + Q(exp / "calib_linear.yaml") +
                               " --labels " + Q(frame / "labels_left.png") + " --threads " + t +
                               " --out " + Q(rec));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    r = RunCli(dir, "register --method R+Cs+Co --cloud " + Q(rec / "cloud_b.ply") + " --model " +
                        Q(exp / "cloud_a_same_skull.ply") + " --threads " + t + " --json " +
                        Q(dir / fmt::format("register{}.json", t)));
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  EXPECT_EQ(testing::FilesUnder(dir / "rec1"), testing::FilesUnder(dir / "rec2"));
  nlohmann::json one = io::ReadJson(dir / "register1.json"),
                 two = io::ReadJson(dir / "register2.json");
  one.erase("cloud");  // the input's path: rec1/ and rec2/
  two.erase("cloud");
  EXPECT_TRUE(one.at("success").get<bool>()) << one.dump(2);
  EXPECT_EQ(WithoutTimings(one), WithoutTimings(two));
}

}  // namespace
}  // namespace twin
