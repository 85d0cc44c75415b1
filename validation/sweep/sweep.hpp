// Sweeps of the rig and scene over a grid (and seeded random samples): every cell runs the
// paper's experiments on the twin with its own rendered targets and writes one result record.
// Cells are keyed by a hash of their canonical parameters and written atomically as their own
// files, so a killed sweep resumes where it stopped, and shards made anywhere merge into one
// table. Units: the scene's (mm, degrees); figures name their unit in their key.
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/stereo/disparity.hpp"
#include "validation/log.hpp"

namespace twin::validation::sweep {

// One swept parameter: a scene key path (as `--set` takes it) and its values, normalised (numbers
// as "%.12g", so 135 and 135.0 are one value).
struct Axis {
  std::string key;
  std::vector<std::string> values;
};

// Uniform draws of a numeric key in [min, max], rounded to 6 significant digits.
struct RandomRange {
  std::string key;
  double min = 0, max = 0;
};

// A requirement a rig has to meet (report only: it changes no cell).
struct Requirement {
  std::string name, metric;
  std::optional<double> min, max;
  bool Met(double value) const;  // false for NaN
};

struct SweepConfig {
  std::string source;              // the file, for messages
  std::filesystem::path scene;     // depth-map and calibration scene (empty: built in)
  std::filesystem::path sequence;  // registration sequence (empty: built in)
  std::vector<std::string> set;    // overrides of both scenes in every cell
  std::vector<Axis> grid;          // the full factorial grid, in file order
  int random_count = 0;            // extra cells drawn at random
  uint64_t random_seed = 1;
  std::vector<RandomRange> random;
  // Keep the specimen at the rig's convergence point (every object moved along rig z by the
  // change of convergence distance), refocus the lens there (m = f / (d_w - f), d_w = d_c /
  // cos phi) and scale the exposure by the square of the distance (the ring light's falloff).
  bool follow_specimen = true, follow_focus = true, follow_exposure = true;
  // What a cell runs (all by default): step_height, resolution, depth_map, registration, speed;
  // the rig's geometry, its calibration and the corner parallax are always measured.
  std::vector<std::string> experiments;
  int captures = 3;             // per step (step-height, resolution)
  int registration_frames = 3;  // first frames of the sequence
  std::string registration_method = "R+Cs+Co";
  int speed_repeats = 5;
  pipeline::SgbmOptions sgbm;  // the search range widens per cell to cover the stage
  std::vector<Requirement> requirements;
  std::string best_metric = "registration.same_skull.e_t_mm";
  bool best_minimise = true;
  std::string text_hash;  // of the canonical cell settings (not the requirements)

  bool Runs(const std::string& experiment) const;
};

// Reads a sweep file strictly (unknown key, empty axis, bad value: InputError naming it).
SweepConfig LoadSweepConfig(const std::filesystem::path& file);

struct Cell {
  int index = 0;                                            // grid order, then random draws
  std::vector<std::pair<std::string, std::string>> params;  // key, normalised value
  std::string hash;                                         // 16 hex digits
};

// The cells of a config, in order. Throws InputError for two cells with the same parameters.
std::vector<Cell> ExpandCells(const SweepConfig& c);

// Checks every cell's scenes load (keys, ranges) before any cell starts: throws InputError naming
// the cell and the value.
void CheckCells(const SweepConfig& c, const std::vector<Cell>& cells);

// The overrides a cell applies to a scene: the config's, the cell's, then the derived ones
// (offset_mm, rig.lens.magnification, render.exposure) that follow the rig. `sequence` picks the
// registration scene's.
std::vector<std::string> CellOverrides(const SweepConfig& c, const Cell& cell, bool sequence);

// Runs one cell in this process with `threads` threads (0: all cores) and returns its record:
// {hash, index, params, status (ok, partial), figures, timings, errors, overrides, seconds}. An
// experiment that throws leaves its figures null and its error in `errors` (status partial);
// a cell whose scene or calibration fails throws.
nlohmann::json RunCell(const SweepConfig& c, const Cell& cell,
                       const std::filesystem::path& cell_dir, int threads, const Log& log);

struct SweepOptions {
  std::filesystem::path config, out_dir;
  int jobs = 1;
  int shard = 0, shards = 1;  // this process runs cells with index % shards == shard
  bool retry_failed = false;
  int threads = 0;             // per cell; 0: cores / jobs
  bool progress_bar = false;   // a terminal: one redrawn line
  std::filesystem::path self;  // this program, run as `sweep cell` per cell
};

// "i/n" (0 <= i < n): throws InputError naming the flag.
void ParseShard(const std::string& text, int* shard, int* shards);

// Runs the cells of the shard that have no record yet (and, with retry_failed, those that
// failed), `jobs` at a time, each in its own process; returns the number of cells that failed.
int RunSweep(const SweepOptions& o, const Log& log);
// Whether sweep folder out_dir holds the cell's record, and an ok one.
bool CellDoneIn(const std::filesystem::path& out_dir, const Cell& cell);
// Refuses, naming the estimate, cells whose outputs cannot fit on out_dir's disk (the folder or
// the nearest one above it that exists).
void CheckSweepDisk(const SweepConfig& c, const std::vector<Cell>& todo,
                    const std::filesystem::path& out_dir);

// The cells of a sweep (sweep.json) with their records from any of `dirs` (an ok record wins over
// a failed one, then the first folder): one row per cell, in cell order. Throws InputError for a
// folder that is not a sweep folder or belongs to another sweep.
struct Collected {
  nlohmann::json snapshot;                  // sweep.json of the first folder
  std::vector<nlohmann::json> rows;         // records; status "missing" where no folder has one
  std::vector<std::filesystem::path> from;  // the folder of each row's record (empty: missing)
  int missing = 0;
};
Collected CollectSweep(const std::vector<std::filesystem::path>& dirs, bool with_timings);

// `mscs-twin sweep cell`: runs one cell of `config` by hash into out_dir/cells (its plots in
// cells/HASH/, its record last, atomically). Returns 0, or 1 when the cell failed (recorded).
int RunCellCommand(const std::filesystem::path& config, const std::filesystem::path& out_dir,
                   const std::string& hash, int threads, const Log& log);

// Joins sweep folders (shards) into out_dir/results.csv and results.json, one row per cell of the
// config in cell order (status missing for a cell none of them has); the same inputs give the
// same bytes. Without timings, the columns measured by the clock are left out, so that the files
// depend only on the parameters. Returns the number of rows.
int MergeSweep(const std::vector<std::filesystem::path>& dirs, const std::filesystem::path& out_dir,
               bool with_timings, const Log& log);

// Canonical text of a number: "%.12g", with -0 as 0; other text unchanged.
std::string NormaliseValue(const std::string& text);

}  // namespace twin::validation::sweep
