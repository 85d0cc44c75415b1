// The registration table (`mscs-twin bench register-table`): `register` with its defaults on
// label-free clouds of six shapes (the procedural and the micro-CT skull's Cloud A, the default
// scene's dome on its plate, a hemisphere, a painted plane, a box), at 5, 500 and 5000 mm across,
// with their own colours, uniform random colours or none, moved by a known random pose, noisy and
// partly overlapping. Each case is right, ambiguous, refused or wrong; a wrong pose with success
// true, or any success on a shape whose geometry and colour have an exact symmetry, is a defect.
// Frames: each shape's own (its cloud centred on the origin, seen from +z); mm.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "pipeline/io/ply.hpp"
#include "pipeline/registration/register.hpp"
#include "validation/log.hpp"

namespace twin::validation {

enum class TableShape { kSkull, kCtSkull, kDomePlate, kSphere, kPlane, kBox };
enum class TableColour {
  kReal,    // the shape's own: class colours, the render, paint (the hemisphere has none)
  kRandom,  // each point uniform in [60, 200] per channel: geometry alone decides
  kNone,    // one grey for every point
};
const char* TableShapeName(TableShape s);    // "skull", "ct-skull", "dome-plate", ...
const char* TableColourName(TableColour c);  // "real", "random", "none"
// Throws InputError for an unknown name.
TableShape ParseTableShape(const std::string& name);

// Whether the case's geometry with its colour has an exact symmetry that no registration can
// settle: the hemisphere always; the plane and the box (a 180 deg turn about z) without paint.
// Such a case must end ambiguous or refused, never with success.
bool Symmetric(TableShape s, TableColour c);

struct TableCase {
  TableShape shape = TableShape::kSkull;
  double size_mm = 5;  // the largest extent of the shape's cloud
  TableColour colour = TableColour::kRandom;
  double noise_fraction = 0.001;  // Gaussian noise per axis, of the size
  double overlap = 1;             // the target's window along the shape's longest axis, (0, 1]
  uint64_t seed = 1;              // the pose, the sampling, the noise and the window
};

// What a case gives `register`: the model (source) and the target, and the truth.
struct TableClouds {
  io::ColoredCloud model, target;
  Eigen::Isometry3d target_from_source = Eigen::Isometry3d::Identity();
};

enum class TableOutcome {
  kRight,      // success, within kRightRotationDeg and kRightTranslationFraction
  kAmbiguous,  // reported ambiguous
  kRefused,    // success false for another reason
  kWrong,      // success with a rotation or translation error beyond the right bounds
  kUnsettled,  // success on a symmetric case (the pose may be right by chance: still a defect)
};
const char* TableOutcomeName(TableOutcome o);

// A right pose: within 2 deg and 1 % of the size (the bounds of a wrong success). The
// translation error is measured at the model's centroid (the origin of its frame).
inline constexpr double kRightRotationDeg = 2;
inline constexpr double kRightTranslationFraction = 0.01;

struct TableRow {
  TableCase c;
  TableOutcome outcome = TableOutcome::kRefused;
  pipeline::RegistrationResult result;
  double rotation_error_deg = 0, translation_error_fraction = 0;
  size_t model_points = 0, target_points = 0;
};

struct TableOptions {
  int points = 20000;  // model and target points, each drawn apart from a dense sampling
  // Shapes drawn from (empty: all six).
  std::vector<TableShape> shapes;
  // Random cases: shape, size, colour uniform; noise uniform in [0, 0.002]; overlap uniform in
  // [0.6, 1]; a pose up to 30 deg about a random axis and up to 10 % of the size away.
  int cases = 200;
  int only_case = 0;     // > 0: run only this case (1-based) of the draws, as its JSON row names it
  uint64_t seed = 1000;  // the tests use seeds below 1000
  std::filesystem::path json;             // the table and its counts (required by the command)
  std::filesystem::path ct_dir;           // the micro-CT template (default: the project's asset)
  pipeline::RegistrationOptions options;  // register's defaults

  void Check() const;  // throws InputError naming the field
};

// The model and the target of a case: independent random draws of `points` from the shape's
// dense sampling (cached per shape within the process: the CT skull and the render take
// seconds), scaled to size_mm, the target cropped to the overlap window, moved by the case's
// pose and noisy.
TableClouds MakeTableClouds(const TableCase& c, int points, const std::filesystem::path& ct_dir);

// Registers one case (the model prepared for it) and classifies the result.
TableRow RunTableCase(const TableCase& c, int points, const pipeline::RegistrationOptions& o,
                      const std::filesystem::path& ct_dir);

// The random cases of `o` (seeded; the same for any thread count).
std::vector<TableCase> DrawTableCases(const TableOptions& o);

// Counts over rows: per outcome, and the minimums' figures.
struct TableCounts {
  int cases = 0, right = 0, ambiguous = 0, refused = 0, wrong = 0, unsettled = 0;
  int determinable = 0, determinable_not_ambiguous = 0, determinable_right = 0;
  double VerifiedRate() const {  // right among the determinable cases not reported ambiguous
    return determinable_not_ambiguous == 0
               ? 1.0
               : static_cast<double>(determinable_right) / determinable_not_ambiguous;
  }
};
TableCounts CountTable(const std::vector<TableRow>& rows);

// A Markdown table: one line per shape and colour, its cases by outcome.
std::string TableMarkdown(const std::vector<TableRow>& rows);

// Runs the random cases with progress on `log`, prints the table and the counts on `print`, and
// writes o.json (atomically). Returns the counts; the command exits 1 when a case is wrong or
// unsettled.
TableCounts RunRegisterTable(const TableOptions& o, const Log& log, const Log& print);
// `bench register-table`: RunRegisterTable with the given shapes' names (ParseTableShape) and
// threads (validation/threads.hpp); returns false, having logged the count, when a case is wrong
// or unsettled (a success on a symmetric case).
bool RunRegisterTableCommand(TableOptions o, const std::vector<std::string>& shapes, int threads,
                             const Log& log, const Log& print);

}  // namespace twin::validation
