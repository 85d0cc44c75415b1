// Interrupted runs (issue 15): render sequences, dataset and train-seg killed with SIGKILL at
// random moments (twice), then restarted with --resume, end with the files an uninterrupted run
// writes, byte for byte, and no temporary file left. (The sweep's kill test is in test_sweep.)
#include <fcntl.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "cli_runner.hpp"
#include "fmt/format.h"
#include "test_util.hpp"

namespace twin {
namespace {

namespace fs = std::filesystem;
using testing::Result;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
using testing::WriteText;

std::vector<std::string> Split(const std::string& args) {
  std::istringstream in(args);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

// Starts the program with `args` (no shell, no quoting: paths without spaces), stderr to a file.
pid_t Start(const TempDir& dir, const std::string& args) {
  const std::vector<std::string> words = Split(args);
  const pid_t pid = fork();
  if (pid == 0) {
    const int err = open((dir / "killed_stderr").c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(err, 2);
    dup2(err, 1);
    std::vector<char*> argv = {const_cast<char*>(TWIN_CLI_PATH)};
    for (const std::string& w : words) argv.push_back(const_cast<char*>(w.c_str()));
    argv.push_back(nullptr);
    execv(TWIN_CLI_PATH, argv.data());
    _exit(127);
  }
  return pid;
}

std::vector<std::string> Temporaries(const fs::path& root) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(root)) {
    const std::string name = e.path().filename().string();
    if (name.find(".partial") != std::string::npos || name.find(".tmp") != std::string::npos)
      out.push_back(e.path().string());
  }
  return out;
}

// Waits until `done()` (some work finished) or the process ended, then a random `extra` time,
// then kills it with SIGKILL (a no-op if it has ended). So the kill comes after finished work
// that a restart must keep, at a random moment of what follows, on a loaded machine too.
void KillAfterFirstWork(pid_t pid, const std::function<bool()>& done, double extra) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(3);
  int status = 0;
  while (!done() && std::chrono::steady_clock::now() < deadline) {
    if (waitpid(pid, &status, WNOHANG) == pid) return;  // finished before any kill
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::this_thread::sleep_for(std::chrono::duration<double>(extra));
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
}

// Runs `args` + " --out <whole>" to the end and times it; then `args` + " --out <killed>" killed
// with SIGKILL twice, each time after its first finished work (`done`) and a moment drawn in
// (0, 60%) of the whole run's time, restarted with `resume`, the last run left to finish.
// Returns {whole, killed}.
std::pair<fs::path, fs::path> WholeAndKilled(const TempDir& dir, const std::string& args,
                                             const std::string& resume, uint32_t seed,
                                             const std::string& resumed_says,
                                             const std::function<bool()>& done) {
  const fs::path whole = dir / "whole", killed = dir / "killed";
  const auto t0 = std::chrono::steady_clock::now();
  const Result r = RunCli(dir, args + " --out " + whole.string());
  EXPECT_EQ(r.exit_code, 0) << r.err;
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> when(0.0, 0.6 * seconds);
  std::string extra, restarted_logs;
  for (int k = 0; k < 2; ++k) {
    const pid_t pid = Start(dir, args + extra + " --out " + killed.string());
    KillAfterFirstWork(pid, done, when(rng));
    if (k > 0) restarted_logs += Slurp(dir / "killed_stderr");
    extra = " " + resume;
  }
  const Result rest = RunCli(dir, args + " " + resume + " --out " + killed.string());
  EXPECT_EQ(rest.exit_code, 0) << rest.err;
  // A restarted run found finished work to keep (the kills came after some was done).
  EXPECT_THAT(restarted_logs + rest.err, ::testing::HasSubstr(resumed_says));
  EXPECT_THAT(Temporaries(killed), ::testing::IsEmpty());
  return {whole, killed};
}

TEST(Interrupted, KilledRenderSequenceResumesToTheSameFrames) {
  TempDir dir;
  const auto [whole, killed] = WholeAndKilled(
      dir, "render " TWIN_SOURCE_DIR "/scenes/skull_sequence.yaml --frames 6 --threads 2",
      "--resume", 1, "kept from an earlier run",
      [&dir] { return fs::is_directory(dir / "killed" / "frame_0000"); });
  const auto expected = testing::FilesUnder(whole);
  EXPECT_EQ(expected.size(), 6 * testing::FilesUnder(whole / "frame_0000").size() + 1);
  EXPECT_EQ(testing::FilesUnder(killed), expected);
}

TEST(Interrupted, KilledDatasetResumesToTheSameSamples) {
  TempDir dir;
  std::string text = Slurp(fs::path(TWIN_SOURCE_DIR) / "scenes" / "dataset.yaml");
  text.replace(text.find("ct_fraction: 0.4"), 16, "ct_fraction: 0.0");
  text.insert(text.find("base_scene: ") + 12, TWIN_SOURCE_DIR "/scenes/");
  text.insert(text.find("ct_dir: ") + 8, TWIN_SOURCE_DIR "/scenes/");
  WriteText(dir / "dataset.yaml", text);
  const auto [whole, killed] = WholeAndKilled(
      dir, "dataset --config " + (dir / "dataset.yaml").string() + " --count 6 --threads 2",
      "--resume", 2, "kept from an earlier run", [&dir] {
        std::error_code ec;
        return fs::is_directory(dir / "killed" / "meta", ec) &&
               !fs::is_empty(dir / "killed" / "meta", ec);
      });
  const auto expected = testing::FilesUnder(whole);
  EXPECT_GE(expected.size(), 6u * 4);  // image, labels, depth, meta per sample
  EXPECT_EQ(testing::FilesUnder(killed), expected);
}

TEST(Interrupted, KilledTrainingResumesToTheSameWeights) {
  TempDir dir;
  // A toy dataset in the keras layout: a bright disc (class 1) on noise.
  cv::RNG rng(3);
  for (const auto& [split, n] : {std::pair<std::string, int>{"train", 8}, {"test", 2}}) {
    fs::create_directories(dir / "data" / ("images_prepped_" + split));
    fs::create_directories(dir / "data" / ("annotations_prepped_" + split));
    for (int i = 0; i < n; ++i) {
      cv::Mat img(64, 64, CV_8UC3), lab(64, 64, CV_8U, cv::Scalar(0));
      rng.fill(img, cv::RNG::UNIFORM, 80, 140);
      const cv::Point c(rng.uniform(16, 48), rng.uniform(16, 48));
      cv::circle(img, c, 9, cv::Scalar(230, 230, 230), -1);
      cv::circle(lab, c, 9, cv::Scalar(1), -1);
      const std::string stem = fmt::format("{:04d}", i);
      cv::imwrite((dir / "data" / ("images_prepped_" + split) / (stem + ".png")).string(), img);
      cv::imwrite((dir / "data" / ("annotations_prepped_" + split) / (stem + ".png")).string(),
                  lab);
    }
  }
  // --out is a model file here: the run's folder is its parent.
  const std::string args = "train-seg --data " + (dir / "data").string() +
                           " --epochs 6 --iterations 15 --batch 4 --crop 32 --levels 2 "
                           "--base-channels 4 --eval-images 2 --threads 1 --seed 5";
  const fs::path whole = dir / "whole.pt", killed = dir / "killed.pt";
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_EQ(RunCli(dir, args + " --out " + whole.string()).exit_code, 0);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::mt19937 gen(4);
  std::uniform_real_distribution<double> when(0.0, 0.6 * seconds);
  std::string restarted_logs;
  const fs::path state = killed.string() + ".checkpoint/state.json";
  for (int k = 0; k < 2; ++k) {
    const pid_t pid = Start(dir, args + (k ? " --resume" : "") + " --out " + killed.string());
    KillAfterFirstWork(
        pid, [&] { return fs::exists(state); }, when(gen));
    if (k > 0) restarted_logs += Slurp(dir / "killed_stderr");
  }
  const Result rest = RunCli(dir, args + " --resume --out " + killed.string());
  ASSERT_EQ(rest.exit_code, 0) << rest.err;
  EXPECT_THAT(restarted_logs + rest.err, ::testing::HasSubstr("resumed after epoch"));
  // The weights and the sidecar byte for byte; the record's losses and IoUs (its seconds differ).
  EXPECT_EQ(Slurp(killed), Slurp(whole));
  EXPECT_EQ(Slurp(fs::path(killed.string() + ".json")), Slurp(fs::path(whole.string() + ".json")));
  auto without_seconds = [](const std::string& csv) {
    std::string out;
    std::istringstream in(csv);
    for (std::string line; std::getline(in, line);) {
      std::vector<std::string> cells;
      std::istringstream l(line);
      for (std::string c; std::getline(l, c, ',');) cells.push_back(c);
      if (cells.size() > 3) cells.erase(cells.begin() + 3);  // epoch,loss,miou,seconds,...
      for (const std::string& c : cells) out += c + ",";
      out += "\n";
    }
    return out;
  };
  EXPECT_EQ(without_seconds(Slurp(fs::path(killed.string() + ".csv"))),
            without_seconds(Slurp(fs::path(whole.string() + ".csv"))));
  EXPECT_THAT(Temporaries(dir.path()), ::testing::IsEmpty());
}

}  // namespace
}  // namespace twin
