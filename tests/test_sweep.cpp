// Sweeps: strict configs checked before any cell starts, canonical cell keys, resume after
// SIGKILL, reruns of changed cells only, shards that merge to the unsharded result, a cell that
// equals the single experiments, thread-count independence, and the report.
#include <fcntl.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "cli_runner.hpp"
#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/scene.hpp"
#include "validation/experiments/experiments.hpp"
#include "validation/experiments/registration.hpp"
#include "validation/report/report.hpp"
#include "validation/sweep/sweep.hpp"
#include "validation/sweep/sweep_report.hpp"

namespace twin {
namespace {

using ::testing::HasSubstr;
using testing::RunCli;
using testing::Slurp;
using testing::TempDir;
namespace fs = std::filesystem;
using nlohmann::json;

const fs::path kSmall = fs::path(TWIN_SOURCE_DIR) / "tests" / "data" / "sweep_small.yaml";
const validation::Log kQuiet = [](const std::string&) {};

fs::path Write(const TempDir& dir, const std::string& name, const std::string& text) {
  const fs::path p = dir / name;
  std::ofstream(p) << text;
  return p;
}

std::string Replaced(std::string text, const std::string& from, const std::string& to) {
  const size_t at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

std::string Quoted(const fs::path& p) { return fmt::format("'{}'", p.string()); }

int Records(const fs::path& out) {
  int n = 0;
  if (!fs::is_directory(out / "cells")) return 0;
  for (const auto& e : fs::directory_iterator(out / "cells")) n += e.path().extension() == ".json";
  return n;
}

// `sweep` then `sweep merge --without-timings`: the merged bytes (CSV and JSON).
std::pair<std::string, std::string> Merged(const TempDir& dir, const std::string& dirs,
                                           const std::string& name) {
  const testing::Result m =
      RunCli(dir, "sweep merge " + dirs + " --without-timings --out " + Quoted(dir / name));
  EXPECT_EQ(m.exit_code, 0) << m.err;
  return {Slurp(dir / name / "results.csv"), Slurp(dir / name / "results.json")};
}

TEST(Sweep, MalformedConfigIsOneClearErrorBeforeAnyCell) {
  TempDir dir;
  const std::string text = Slurp(kSmall);
  auto fails = [&](const std::string& edited, const std::string& says) {
    const fs::path cfg = Write(dir, "bad.yaml", edited);
    testing::ExpectCleanFailure(dir, "sweep --config " + Quoted(cfg), says);
  };
  fails(Replaced(text, "grid:", "gird:"), "gird");                         // unknown key
  fails(Replaced(text, "values: [6, 8]", "values: []"), "has no values");  // empty axis
  fails(Replaced(text, "values: [6, 8]", "values: [6, 80]"),               // out of range
        "convergence_half_angle_deg=80");
  fails(Replaced(text, "values: [110, 135]", "values: [110, -5]"), "baseline_mm");
  fails(Replaced(text, "metric: depth_map.rmse_mm, max", "metric: depth.rmse, max"),
        "is not a cell figure");
  fails(Replaced(text, "experiments: [depth_map]", "experiments: [depth_maps]"), "depth_maps");
  fails(Replaced(text, "values: [6, 8]", "values: [6, 6.0]"), "given twice");
  fails(Replaced(text, "grid:\n", "grid:\n  - {key: rig.lens.magnification, values: [0.2]}\n"),
        "follow");
  // Cells whose frames cannot fit on the disk (640 GB a frame at 100000 x 100000): refused with the
  // estimate before anything is written (the memory limit raised so that this is what refuses).
  fails(Replaced(text, "set: [rig.sensor.binning=8]",
                 "set: [rig.sensor.binning=1, rig.sensor.width_px=100000, "
                 "rig.sensor.height_px=100000, render.max_memory_mb=1e9]"),
        "sweep: 4 cells need about");
  // The same at --slurm, before anything is written or submitted (every task writes there).
  const fs::path huge = Write(dir, "huge.yaml",
                              Replaced(text, "set: [rig.sensor.binning=8]",
                                       "set: [rig.sensor.binning=1, rig.sensor.width_px=100000, "
                                       "rig.sensor.height_px=100000, render.max_memory_mb=1e9]"));
  testing::ExpectCleanFailure(dir, "sweep --config " + Quoted(huge) + " --slurm --dry-run",
                              "sweep: 4 cells need about");
  testing::ExpectCleanFailure(dir, "sweep --config " + Quoted(kSmall) + " --shard 2/2", "--shard");
  // Slurm's options without --slurm would be read by nothing: refused before any cell runs.
  testing::ExpectCleanFailure(dir, "sweep --config " + Quoted(kSmall) + " --time 1:00:00",
                              "--time requires --slurm");
  testing::ExpectCleanFailure(dir, "sweep --config " + Quoted(kSmall) + " --jobs 0", "--jobs");
}

TEST(Sweep, CellKeysAreCanonical) {
  TempDir dir;
  const std::string text = Slurp(kSmall);
  auto hashes = [&](const std::string& t) {
    std::vector<std::string> h;
    for (const validation::sweep::Cell& c : validation::sweep::ExpandCells(
             validation::sweep::LoadSweepConfig(Write(dir, "c.yaml", t))))
      h.push_back(c.hash);
    return h;
  };
  const std::vector<std::string> base = hashes(text);
  ASSERT_EQ(base.size(), 4u);
  EXPECT_EQ(hashes(Replaced(text, "[110, 135]", "[110.0, 1.35e2]")), base);  // same numbers
  // The requirements and the criterion only read figures: no cell changes.
  EXPECT_EQ(hashes(Replaced(text, "max: 0.5}", "max: 0.4}")), base);
  // One value changed: its two cells only.
  const std::vector<std::string> moved = hashes(Replaced(text, "[110, 135]", "[110, 140]"));
  EXPECT_EQ(moved[0], base[0]);
  EXPECT_EQ(moved[1], base[1]);
  EXPECT_NE(moved[2], base[2]);
  EXPECT_NE(moved[3], base[3]);
  // Seeded random cells after the grid: within their ranges, the same for the same seed.
  const std::string with_random =
      text +
      "random: {count: 3, seed: 7, ranges: [{key: rig.noise.read_noise_e, min: 2, max: 20}]}\n";
  const auto drawn = validation::sweep::ExpandCells(
      validation::sweep::LoadSweepConfig(Write(dir, "r.yaml", with_random)));
  ASSERT_EQ(drawn.size(), 7u);
  for (size_t i = 4; i < 7; ++i) {
    ASSERT_EQ(drawn[i].params.size(), 1u);
    const double v = std::stod(drawn[i].params[0].second);
    EXPECT_GE(v, 2);
    EXPECT_LE(v, 20);
  }
  EXPECT_EQ(hashes(with_random), hashes(with_random));
  EXPECT_NE(hashes(with_random), hashes(Replaced(with_random, "seed: 7", "seed: 8")));
  // What every cell runs changes every key.
  const std::vector<std::string> all = hashes(Replaced(
      text, "  experiments: [depth_map]\n", "  experiments: [depth_map]\n  captures: 4\n"));
  for (size_t i = 0; i < 4; ++i) EXPECT_NE(all[i], base[i]);
}

// The uninterrupted run, the resumed one, the shards and the changed config, on one config.
TEST(Sweep, ResumeShardsAndChangedConfigGiveTheUninterruptedResult) {
  TempDir dir;
  const std::string cfg = Quoted(kSmall);
  const testing::Result whole =
      RunCli(dir, "sweep --config " + cfg + " --jobs 2 --out " + Quoted(dir / "whole"));
  ASSERT_EQ(whole.exit_code, 0) << whole.err;
  const auto expected = Merged(dir, Quoted(dir / "whole"), "whole_merged");
  EXPECT_EQ(std::count(expected.first.begin(), expected.first.end(), '\n'), 5);  // header + 4
  EXPECT_THAT(expected.first, ::testing::Not(HasSubstr("cell_s")));
  EXPECT_EQ(Merged(dir, Quoted(dir / "whole"), "again"), expected);  // merging twice: same bytes

  // Killed with SIGKILL after its first cell, then started again.
  const fs::path resumed = dir / "resumed";
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const int null = open("/dev/null", O_WRONLY);
    dup2(null, 2);
    execl(TWIN_CLI_PATH, TWIN_CLI_PATH, "sweep", "--config", kSmall.c_str(), "--jobs", "1", "--out",
          resumed.c_str(), nullptr);
    _exit(127);
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(3);
  while (Records(resumed) < 1 && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  const int before = Records(resumed);
  ASSERT_GE(before, 1);
  ASSERT_LT(before, 4) << "the sweep finished before it was killed: nothing was resumed";
  const testing::Result rest =
      RunCli(dir, "sweep --config " + cfg + " --jobs 2 --out " + Quoted(resumed));
  ASSERT_EQ(rest.exit_code, 0) << rest.err;
  EXPECT_THAT(rest.err, HasSubstr(fmt::format("{} of them done", before)));
  EXPECT_THAT(rest.err, HasSubstr(fmt::format("{} to run", 4 - before)));
  for (const auto& e : fs::directory_iterator(resumed / "cells"))
    EXPECT_EQ(e.path().filename().string().find(".partial"), std::string::npos) << e.path();
  EXPECT_EQ(Merged(dir, Quoted(resumed), "resumed_merged"), expected);

  // Shards made apart merge to the unsharded result; one shard alone leaves rows missing.
  for (const char* s : {"0", "1"}) {
    const fs::path shard = dir / fmt::format("shard{}", s);
    const testing::Result r =
        RunCli(dir, fmt::format("sweep --config {} --shard {}/2 --out {}", cfg, s, Quoted(shard)));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(Records(shard), 2);
  }
  EXPECT_EQ(Merged(dir, Quoted(dir / "shard1") + " " + Quoted(dir / "shard0"), "sharded"),
            expected);
  EXPECT_THAT(Merged(dir, Quoted(dir / "shard0"), "half").first, HasSubstr(",missing,"));

  // A changed value reruns its two cells only: the others' records keep their bytes.
  const std::string changed = Replaced(Slurp(kSmall), "[110, 135]", "[110, 140]");
  const fs::path cfg2 = Write(dir, "changed.yaml", changed);
  std::map<std::string, std::string> old;
  for (const auto& e : fs::directory_iterator(dir / "whole" / "cells"))
    if (e.path().extension() == ".json") old[e.path().filename()] = Slurp(e.path());
  const testing::Result re =
      RunCli(dir, "sweep --config " + Quoted(cfg2) + " --jobs 2 --out " + Quoted(dir / "whole"));
  ASSERT_EQ(re.exit_code, 0) << re.err;
  EXPECT_THAT(re.err, HasSubstr("2 of them done"));
  EXPECT_THAT(re.err, HasSubstr("2 to run"));
  int kept = 0;
  for (const auto& [name, bytes] : old) kept += Slurp(dir / "whole" / "cells" / name) == bytes;
  EXPECT_EQ(kept, 4);  // two still in the grid, two left over from the old grid; none rewritten
  const std::string csv = Merged(dir, Quoted(dir / "whole"), "changed_merged").first;
  EXPECT_THAT(csv, HasSubstr(",140,"));
  EXPECT_THAT(csv, ::testing::Not(HasSubstr(",135,")));

  // The report names the cells that meet every requirement and draws the heatmaps.
  const testing::Result rep =
      RunCli(dir, "report " + Quoted(dir / "whole_merged") + " --out " + Quoted(dir / "report"));
  ASSERT_EQ(rep.exit_code, 0) << rep.err;
  const std::string md = Slurp(dir / "report" / "report.md");
  EXPECT_THAT(md, HasSubstr("cells meet every requirement"));
  EXPECT_THAT(md, HasSubstr("heatmap_depth_map_rmse_mm_0_1.png"));
  EXPECT_TRUE(
      fs::is_regular_file(dir / "report" / "figures" / "heatmap_depth_map_rmse_mm_0_1.png"));
  EXPECT_TRUE(fs::is_regular_file(dir / "report" / "figures" / "heatmap_depth_map_rmse_mm_0_1.gp"));
}

// The requirement count in the report agrees with the figures in results.json.
TEST(Sweep, ReportCountsTheCellsThatMeetTheRequirements) {
  TempDir dir;
  ASSERT_EQ(
      RunCli(dir, "sweep --config " + Quoted(kSmall) + " --out " + Quoted(dir / "s")).exit_code, 0);
  ASSERT_EQ(
      RunCli(dir, "sweep merge " + Quoted(dir / "s") + " --out " + Quoted(dir / "s")).exit_code, 0);
  const json r = json::parse(Slurp(dir / "s" / "results.json"));
  int meeting = 0;
  for (const json& c : r["cells"]) {
    ASSERT_EQ(c["status"], "ok") << c.dump();
    const double wd = c["figures"].at("geometry.working_distance_mm").get<double>();
    const double rmse = c["figures"].at("depth_map.rmse_mm").get<double>();
    meeting += wd >= 300 && wd <= 600 && rmse <= 0.5;
  }
  validation::sweep::WriteSweepReport(dir / "s", dir / "rep", kQuiet);
  EXPECT_THAT(Slurp(dir / "rep" / "report.md"),
              HasSubstr(fmt::format("**{} of 4 cells meet every requirement.**", meeting)));
}

std::string PaperRigConfig() {
  return "set: [rig.sensor.binning=4]\n"
         "grid:\n"
         "  - {key: rig.baseline_mm, values: [135]}\n"
         "  - {key: rig.convergence_half_angle_deg, values: [7]}\n"
         "cell: {experiments: [step_height, resolution, depth_map, registration], captures: 2,\n"
         "       registration_frames: 1}\n";
}

// The paper's rig cell gives the figures of the single experiments run with its overrides.
TEST(Sweep, PaperRigCellEqualsTheSingleExperiments) {
  TempDir dir;
  const validation::sweep::SweepConfig c =
      validation::sweep::LoadSweepConfig(Write(dir, "paper.yaml", PaperRigConfig()));
  const std::vector<validation::sweep::Cell> cells = validation::sweep::ExpandCells(c);
  ASSERT_EQ(cells.size(), 1u);
  const json rec = validation::sweep::RunCell(c, cells[0], dir / "cell", 2, kQuiet);
  ASSERT_EQ(rec["status"], "ok") << rec["errors"].dump();
  const json& f = rec["figures"];
  // Geometry in closed form: d_c = B / (2 tan phi), refocused m = f / (d_c / cos phi - f).
  const double phi = 7 * M_PI / 180, dc = 135 / (2 * std::tan(phi));
  const double kGeomTol = 1e-9;  // mm, relative rounding only
  EXPECT_NEAR(f["geometry.convergence_distance_mm"].get<double>(), dc, kGeomTol * dc);
  EXPECT_NEAR(f["geometry.magnification"].get<double>(), 75 / (dc / std::cos(phi) - 75), kGeomTol);

  std::vector<std::string> ov;
  for (const json& s : rec["overrides"]["scene"]) ov.push_back(s);
  const sim::Scene scene = sim::LoadDefaultScene(ov);
  validation::ExperimentOptions o;
  o.captures = 2;
  o.sgbm.min_disparity = rec["sgbm"]["min_disparity"];
  o.sgbm.num_disparities = rec["sgbm"]["num_disparities"];
  o.out_dir = dir / "single_step";
  const validation::StepHeightResult sh = validation::RunStepHeight(scene, o, kQuiet);
  EXPECT_EQ(f["step_height.linear.rmse_mm"].get<double>(), sh.linear.rmse_mm);
  EXPECT_EQ(f["step_height.linear.r2"].get<double>(), sh.linear.r2);
  EXPECT_EQ(f["step_height.pinhole.rmse_mm"].get<double>(), sh.pinhole.rmse_mm);
  o.out_dir = dir / "single_resolution";
  const validation::ResolutionResult res = validation::RunResolution(scene, o, kQuiet);
  EXPECT_EQ(f["resolution.rmse_mm"].get<double>(), res.fit.rmse_mm);
  o.out_dir = dir / "single_depth";
  const validation::DepthMapResult dm = validation::RunDepthMap(scene, o, kQuiet);
  EXPECT_EQ(f["depth_map.rmse_mm"].get<double>(), dm.rmse_mm);
  EXPECT_EQ(f["depth_map.valid_fraction"].get<double>(), dm.valid_fraction);

  std::vector<std::string> sov;
  for (const json& s : rec["overrides"]["sequence"]) sov.push_back(s);
  validation::RegistrationExperimentOptions ro;
  ro.out_dir = dir / "single_registration";
  ro.sgbm = o.sgbm;
  ro.frames = 1;
  ro.methods = {"R+Cs+Co"};
  const validation::RegistrationExperimentResult reg =
      validation::RunRegistrationExperiment(sim::LoadSequenceScene(sov), ro, kQuiet);
  const validation::RegistrationTrack& t = reg.Track("same_skull", "R+Cs+Co");
  ASSERT_EQ(t.successes(), 1u);
  EXPECT_EQ(f["registration.same_skull.e_t_mm"].get<double>(), t.e_t_mm[0]);
  EXPECT_EQ(f["registration.same_skull.e_r_deg"].get<double>(), t.e_r_deg[0]);

  // Its experiment folders make a report with their figures.
  validation::report::WriteExperimentReport(dir / "cell", dir / "rep", kQuiet);
  const std::string md = Slurp(dir / "rep" / "report.md");
  EXPECT_THAT(md, HasSubstr("## step_height"));
  EXPECT_THAT(md, HasSubstr("step_height.png"));
  EXPECT_THAT(md, HasSubstr("registration_box_e_t_same_skull.png"));
}

// A cell's figures do not depend on its thread count (the sweep picks it from --jobs).
TEST(Sweep, CellFiguresDoNotDependOnThreads) {
  TempDir dir;
  const validation::sweep::SweepConfig c = validation::sweep::LoadSweepConfig(kSmall);
  const validation::sweep::Cell cell = validation::sweep::ExpandCells(c)[3];
  const json one = validation::sweep::RunCell(c, cell, dir / "one", 1, kQuiet);
  const json two = validation::sweep::RunCell(c, cell, dir / "two", 2, kQuiet);
  EXPECT_EQ(one["figures"], two["figures"]);
  EXPECT_EQ(one["threads"], 1);
  EXPECT_EQ(two["threads"], 2);
}

}  // namespace
}  // namespace twin

namespace twin {
namespace {

// --slurm --dry-run: the array (one shard per task) and the merge job, for sweeps and datasets.
TEST(Slurm, DryRunWritesTheArrayAndTheMergeJob) {
  TempDir dir;
  const testing::Result r =
      RunCli(dir, "sweep --config " + Quoted(kSmall) + " --out " + Quoted(dir / "sw") +
                      " --slurm --dry-run --array-size 3 --partition debug --cpus-per-task 2");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string array = Slurp(dir / "sw" / "slurm" / "array.sbatch");
  EXPECT_THAT(array, HasSubstr("#SBATCH --array=0-2"));
  EXPECT_THAT(array, HasSubstr("#SBATCH --partition=debug"));
  EXPECT_THAT(array, HasSubstr("#SBATCH --cpus-per-task=2"));
  EXPECT_THAT(array, HasSubstr("--shard \"${SLURM_ARRAY_TASK_ID}\"/3"));  // the array's size, fixed
  EXPECT_THAT(array, HasSubstr("--threads 2"));
  const std::string merge = Slurp(dir / "sw" / "slurm" / "merge.sbatch");
  EXPECT_THAT(merge, HasSubstr("sweep merge"));
  EXPECT_THAT(merge, HasSubstr((dir / "sw" / "shards" / "2").string()));
  EXPECT_THAT(r.err, HasSubstr("--dependency=afterok"));
  EXPECT_FALSE(fs::exists(dir / "sw" / "cells")) << "a dry run runs no cell";

  const fs::path ds = fs::path(TWIN_SOURCE_DIR) / "scenes" / "dataset.yaml";
  std::string text = Replaced(Slurp(ds), "ct_fraction: 0.4", "ct_fraction: 0.0");
  for (const std::string key : {"base_scene: ", "ct_dir: "})  // paths relative to scenes/
    text = Replaced(text, key, key + ds.parent_path().string() + "/");
  const fs::path cfg = Write(dir, "dataset.yaml", text);
  const testing::Result d = RunCli(dir, "dataset --config " + Quoted(cfg) + " --count 8 --out " +
                                            Quoted(dir / "ds") + " --slurm --dry-run");
  ASSERT_EQ(d.exit_code, 0) << d.err;
  EXPECT_THAT(Slurp(dir / "ds" / "slurm" / "array.sbatch"),
              HasSubstr("--shard \"${SLURM_ARRAY_TASK_ID}\"/4 --resume"));
  const std::string dmerge = Slurp(dir / "ds" / "slurm" / "merge.sbatch");
  EXPECT_THAT(dmerge, HasSubstr("--count 8"));
  EXPECT_THAT(dmerge, HasSubstr("--resume"));
  EXPECT_THAT(dmerge, ::testing::Not(HasSubstr("--shard")));

  // Without sbatch on PATH, submitting is one clear error.
  const std::string cmd =
      fmt::format("env PATH=/nonexistent '{}' sweep --config {} --out {} --slurm 2>{}",
                  TWIN_CLI_PATH, Quoted(kSmall), Quoted(dir / "sw2"), Quoted(dir / "err"));
  const int status = std::system(cmd.c_str());
  EXPECT_EQ(WEXITSTATUS(status), 2);
  EXPECT_THAT(Slurp(dir / "err"), HasSubstr("sbatch not found"));
  EXPECT_FALSE(fs::exists(dir / "sw2" / "slurm")) << "nothing written when nothing is submitted";
}

}  // namespace
}  // namespace twin
