// The registration table: shapes, colours, scales, noise and overlap against `register`'s
// defaults (register_table.hpp).
#include "validation/bench/register_table.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numbers>
#include <random>

#include "fmt/format.h"
#include "pipeline/geometry/geometry.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/camera.hpp"
#include "sim/renderer.hpp"
#include "sim/specimen.hpp"
#include "validation/assets.hpp"
#include "validation/ground_truth/ground_truth.hpp"
#include "validation/threads.hpp"

namespace twin::validation {
namespace {

namespace fs = std::filesystem;
using Rgb = Eigen::Matrix<uint8_t, 3, 1>;

constexpr double kSizesMm[] = {5, 500, 5000};
constexpr double kMaxTurnDeg = 30;          // the pose: about a random axis, uniform up to this
constexpr double kMaxShiftFraction = 0.10;  // away by up to this fraction of the size
constexpr double kMaxNoiseFraction = 0.002;
constexpr double kMinOverlap = 0.6;
constexpr int kBasePoints = 120000;       // the analytic shapes' dense sampling
constexpr double kCloudSpacingMm = 0.05;  // the skulls' Cloud A, as `mscs-twin skull` writes it

// A shape's dense cloud, centred, its largest extent 1.
struct Base {
  std::vector<Eigen::Vector3d> p;
  std::vector<Rgb> rgb;
  int long_axis = 0;  // the axis of the largest extent (the overlap window's)
};

Rgb Paint(double a, double b) {  // two patterns in [-1, 1] to a colour
  return Rgb(static_cast<uint8_t>(std::lround(128 + 90 * a)),
             static_cast<uint8_t>(std::lround(128 + 60 * b)),
             static_cast<uint8_t>(std::lround(128 - 50 * a + 30 * b)));
}

// Paint with no symmetry: waves in three unrelated directions and two off-centre blobs.
Rgb Pattern(double x, double y) {
  const double a =
      std::sin(2 * std::numbers::pi * (2.3 * x + 0.7 * y) + 0.4) *
      (0.6 + 0.4 * std::exp(-((x - 0.2) * (x - 0.2) + (y + 0.15) * (y + 0.15)) / 0.02));
  const double b = std::cos(2 * std::numbers::pi * (1.7 * y - 0.9 * x) + 1.0) -
                   0.8 * std::exp(-((x + 0.3) * (x + 0.3) + (y - 0.2) * (y - 0.2)) / 0.01);
  return Paint(std::clamp(a, -1.0, 1.0), std::clamp(b, -1.0, 1.0));
}

void Normalise(Base* b) {
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (const auto& p : b->p) c += p;
  c /= static_cast<double>(b->p.size());
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e300), hi = -lo;
  for (auto& p : b->p) {
    p -= c;
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const Eigen::Vector3d e = hi - lo;
  e.maxCoeff(&b->long_axis);
  const double s = 1 / e.maxCoeff();
  for (auto& p : b->p) p *= s;
}

Base FromCloud(const io::ColoredCloud& c) {
  Base b;
  for (size_t i = 0; i < c.points_mm.size(); ++i) {
    b.p.push_back(c.points_mm[i].cast<double>());
    b.rgb.push_back(c.rgb[i]);
  }
  Normalise(&b);
  return b;
}

Base SkullBase(const sim::SkullSpecimen& s) {
  return FromCloud(CloudA(*s.surface, kCloudSpacingMm));
}

// The default scene's frame 0 as its gt_cloud_left.ply holds it: every left pixel's surface point
// (the dome and the plate around it) in the render's colours.
Base DomePlateBase() {
  const sim::Scene scene = sim::LoadDefaultScene();
  const std::unique_ptr<sim::Renderer> renderer = sim::MakeEmbreeRenderer(scene);
  const sim::Frame f = renderer->Render(0);
  const sim::Intrinsics& in = renderer->rig().intrinsics(sim::Side::kLeft);
  io::ColoredCloud c;
  for (int y = 0; y < in.height_px; ++y) {
    for (int x = 0; x < in.width_px; ++x) {
      const float z = f.left().depth_mm.at<float>(y, x);
      Eigen::Vector3d ray;
      if (!std::isfinite(z) || !sim::PixelToRay(in, {x, y}, &ray)) continue;
      c.points_mm.push_back((ray * z).cast<float>());
      const cv::Vec3b bgr = f.left().rgb.at<cv::Vec3b>(y, x);
      c.rgb.emplace_back(bgr[2], bgr[1], bgr[0]);
    }
  }
  return FromCloud(c);
}

Base SphereBase() {  // the upper half of a sphere, no paint
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n;
  Base b;
  while (b.p.size() < kBasePoints) {
    Eigen::Vector3d v(n(rng), n(rng), n(rng));
    if (v.z() < 0) v.z() = -v.z();
    b.p.push_back(0.5 * v.normalized());
    b.rgb.emplace_back(128, 128, 128);
  }
  Normalise(&b);
  return b;
}

Base PlaneBase() {  // a painted rectangle, 1 x 0.8
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> u(-0.5, 0.5);
  Base b;
  while (b.p.size() < kBasePoints) {
    const double x = u(rng), y = 0.8 * u(rng);
    b.p.emplace_back(x, y, 0);
    b.rgb.push_back(Pattern(x, y));
  }
  Normalise(&b);
  return b;
}

// A box 1 x 0.6 x 0.35 seen from above: its top and four sides, each painted.
Base BoxBase() {
  const Eigen::Vector3d h(0.5, 0.3, 0.175);
  const double top = 4 * h.x() * h.y(), side_x = 4 * h.y() * h.z(), side_y = 4 * h.x() * h.z();
  const double total = top + 2 * side_x + 2 * side_y;
  std::mt19937_64 rng(13);
  std::uniform_real_distribution<double> u(-1, 1), pick(0, total);
  Base b;
  while (b.p.size() < kBasePoints) {
    const double f = pick(rng), s = u(rng), t = u(rng);
    Eigen::Vector3d p;
    double px = 0, py = 0;  // the paint's coordinates, apart per face
    if (f < top) {
      p = {s * h.x(), t * h.y(), h.z()};
      px = p.x(), py = p.y();
    } else if (f < top + 2 * side_x) {
      const double sx = f < top + side_x ? 1 : -1;
      p = {sx * h.x(), s * h.y(), t * h.z()};
      px = p.y() + 2 * sx, py = p.z();
    } else {
      const double sy = f < top + 2 * side_x + side_y ? 1 : -1;
      p = {s * h.x(), sy * h.y(), t * h.z()};
      px = p.x() - 3 * sy, py = p.z() + 1;
    }
    b.p.push_back(p);
    b.rgb.push_back(Pattern(px, py));
  }
  Normalise(&b);
  return b;
}

const Base& BaseOf(TableShape s, const fs::path& ct_dir) {
  static std::mutex mutex;
  static std::map<TableShape, std::unique_ptr<Base>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  std::unique_ptr<Base>& b = cache[s];
  if (!b) {
    switch (s) {
      case TableShape::kSkull:
        b = std::make_unique<Base>(SkullBase(sim::ProceduralSpecimen(5)));
        break;
      case TableShape::kCtSkull: {
        const fs::path dir = ct_dir.empty() ? DefaultAsset("assets/mouse_ct/template") : ct_dir;
        b = std::make_unique<Base>(
            SkullBase(sim::CtSpecimen({dir / "low_res_skull_only.nii.gz",
                                       dir / "low_res_skull_only_LM_LPS.csv", "13", "16"})));
        break;
      }
      case TableShape::kDomePlate:
        b = std::make_unique<Base>(DomePlateBase());
        break;
      case TableShape::kSphere:
        b = std::make_unique<Base>(SphereBase());
        break;
      case TableShape::kPlane:
        b = std::make_unique<Base>(PlaneBase());
        break;
      case TableShape::kBox:
        b = std::make_unique<Base>(BoxBase());
        break;
    }
  }
  return *b;
}

// `n` distinct indices of [0, size) (all when n >= size), in increasing order.
std::vector<size_t> Draw(size_t size, size_t n, std::mt19937_64* rng) {
  std::vector<size_t> all(size);
  for (size_t i = 0; i < size; ++i) all[i] = i;
  if (n >= size) return all;
  for (size_t i = 0; i < n; ++i) {
    std::uniform_int_distribution<size_t> u(i, size - 1);
    std::swap(all[i], all[u(*rng)]);
  }
  all.resize(n);
  std::sort(all.begin(), all.end());
  return all;
}

Rgb ColourOf(TableColour c, const Rgb& own, std::mt19937_64* rng) {
  switch (c) {
    case TableColour::kReal:
      return own;
    case TableColour::kRandom: {
      std::uniform_int_distribution<int> u(60, 200);
      const int r = u(*rng), g = u(*rng), b = u(*rng);
      return Rgb(static_cast<uint8_t>(r), static_cast<uint8_t>(g), static_cast<uint8_t>(b));
    }
    case TableColour::kNone:
      break;
  }
  return Rgb(128, 128, 128);
}

}  // namespace

const char* TableShapeName(TableShape s) {
  switch (s) {
    case TableShape::kSkull:
      return "skull";
    case TableShape::kCtSkull:
      return "ct-skull";
    case TableShape::kDomePlate:
      return "dome-plate";
    case TableShape::kSphere:
      return "sphere";
    case TableShape::kPlane:
      return "plane";
    case TableShape::kBox:
      return "box";
  }
  return "?";
}

const char* TableColourName(TableColour c) {
  switch (c) {
    case TableColour::kReal:
      return "real";
    case TableColour::kRandom:
      return "random";
    case TableColour::kNone:
      return "none";
  }
  return "?";
}

const char* TableOutcomeName(TableOutcome o) {
  switch (o) {
    case TableOutcome::kRight:
      return "right";
    case TableOutcome::kAmbiguous:
      return "ambiguous";
    case TableOutcome::kRefused:
      return "refused";
    case TableOutcome::kWrong:
      return "wrong";
    case TableOutcome::kUnsettled:
      return "unsettled";
  }
  return "?";
}

TableShape ParseTableShape(const std::string& name) {
  for (TableShape s : {TableShape::kSkull, TableShape::kCtSkull, TableShape::kDomePlate,
                       TableShape::kSphere, TableShape::kPlane, TableShape::kBox}) {
    if (name == TableShapeName(s)) return s;
  }
  throw InputError(fmt::format(
      "unknown shape '{}' (one of skull, ct-skull, dome-plate, sphere, plane, box)", name));
}

bool Symmetric(TableShape s, TableColour c) {
  switch (s) {
    case TableShape::kSphere:
      return true;
    case TableShape::kPlane:
    case TableShape::kBox:
      return c != TableColour::kReal;
    default:
      return false;
  }
}

void TableOptions::Check() const {
  if (points < 100 || points > 1000000)
    throw InputError(fmt::format("TableOptions.points must be in [100, 1e6], got {}", points));
  if (cases < 1 || cases > 100000)
    throw InputError(fmt::format("TableOptions.cases must be in [1, 1e5], got {}", cases));
  if (only_case < 0 || only_case > cases)
    throw InputError(
        fmt::format("--case {} is not one of the {} cases (--cases)", only_case, cases));
  options.Check();
}

TableClouds MakeTableClouds(const TableCase& c, int points, const fs::path& ct_dir) {
  if (!(c.size_mm > 0) || !std::isfinite(c.size_mm))
    throw InputError(fmt::format("TableCase.size_mm must be > 0, got {}", c.size_mm));
  if (!(c.overlap > 0 && c.overlap <= 1))
    throw InputError(fmt::format("TableCase.overlap must be in (0, 1], got {}", c.overlap));
  if (!(c.noise_fraction >= 0 && c.noise_fraction < 0.1))
    throw InputError(
        fmt::format("TableCase.noise_fraction must be in [0, 0.1), got {}", c.noise_fraction));
  const Base& b = BaseOf(c.shape, ct_dir);
  std::mt19937_64 rng(c.seed);
  std::uniform_real_distribution<double> u01(0, 1);
  std::normal_distribution<double> n01;
  // The pose: a random axis, an angle and a shift of random direction.
  const Eigen::Vector3d axis = Eigen::Vector3d(n01(rng), n01(rng), n01(rng)).normalized();
  const double angle = kMaxTurnDeg * u01(rng) * geom::kDegToRad;
  const Eigen::Vector3d shift = Eigen::Vector3d(n01(rng), n01(rng), n01(rng)).normalized() *
                                (kMaxShiftFraction * u01(rng) * c.size_mm);
  TableClouds out;
  out.target_from_source.linear() = Eigen::AngleAxisd(angle, axis).toRotationMatrix();
  out.target_from_source.translation() = shift;
  // The window along the long axis: the target sees only that part.
  double lo = 1e300, hi = -1e300;
  for (const auto& p : b.p) {
    lo = std::min(lo, p[b.long_axis]);
    hi = std::max(hi, p[b.long_axis]);
  }
  const double from = lo + (1 - c.overlap) * (hi - lo) * u01(rng);
  const double to = from + c.overlap * (hi - lo);
  std::vector<size_t> in_window;
  for (size_t i = 0; i < b.p.size(); ++i) {
    if (b.p[i][b.long_axis] >= from && b.p[i][b.long_axis] <= to) in_window.push_back(i);
  }
  const size_t n = static_cast<size_t>(points);
  const double sigma = c.noise_fraction * c.size_mm;
  for (size_t i : Draw(b.p.size(), n, &rng)) {
    out.model.points_mm.push_back((b.p[i] * c.size_mm).cast<float>());
    out.model.rgb.push_back(ColourOf(c.colour, b.rgb[i], &rng));
  }
  for (size_t k : Draw(in_window.size(), n, &rng)) {
    const size_t i = in_window[k];
    const Eigen::Vector3d noise(n01(rng), n01(rng), n01(rng));
    out.target.points_mm.push_back(
        (out.target_from_source * (b.p[i] * c.size_mm) + sigma * noise).cast<float>());
    out.target.rgb.push_back(ColourOf(c.colour, b.rgb[i], &rng));
  }
  return out;
}

TableRow RunTableCase(const TableCase& c, int points, const pipeline::RegistrationOptions& o,
                      const fs::path& ct_dir) {
  const TableClouds clouds = MakeTableClouds(c, points, ct_dir);
  TableRow row;
  row.c = c;
  row.model_points = clouds.model.points_mm.size();
  row.target_points = clouds.target.points_mm.size();
  const pipeline::PreparedModel model(clouds.model, o.model);
  row.result = pipeline::Register(model, clouds.target, o);
  const geom::PoseError e =
      geom::PoseErrorOf(row.result.target_from_source, clouds.target_from_source);
  row.rotation_error_deg = e.r_deg;
  row.translation_error_fraction = e.t_mm / c.size_mm;
  const pipeline::RegistrationResult& r = row.result;
  if (!r.success) {
    row.outcome = r.ambiguous ? TableOutcome::kAmbiguous : TableOutcome::kRefused;
  } else if (Symmetric(c.shape, c.colour)) {
    row.outcome = TableOutcome::kUnsettled;
  } else if (e.r_deg <= kRightRotationDeg &&
             row.translation_error_fraction <= kRightTranslationFraction) {
    row.outcome = TableOutcome::kRight;
  } else {
    row.outcome = TableOutcome::kWrong;
  }
  return row;
}

std::vector<TableCase> DrawTableCases(const TableOptions& o) {
  std::vector<TableShape> shapes = o.shapes;
  if (shapes.empty()) {
    shapes = {TableShape::kSkull,  TableShape::kCtSkull, TableShape::kDomePlate,
              TableShape::kSphere, TableShape::kPlane,   TableShape::kBox};
  }
  std::mt19937_64 rng(o.seed);
  std::uniform_int_distribution<size_t> shape(0, shapes.size() - 1), size(0, 2), colour(0, 2);
  std::uniform_real_distribution<double> noise(0, kMaxNoiseFraction), overlap(kMinOverlap, 1);
  std::vector<TableCase> cases;
  for (int i = 0; i < o.cases; ++i) {
    TableCase c;
    c.shape = shapes[shape(rng)];
    c.size_mm = kSizesMm[size(rng)];
    c.colour = static_cast<TableColour>(colour(rng));
    c.noise_fraction = noise(rng);
    c.overlap = overlap(rng);
    c.seed = rng();
    cases.push_back(c);
  }
  return cases;
}

TableCounts CountTable(const std::vector<TableRow>& rows) {
  TableCounts t;
  for (const TableRow& r : rows) {
    ++t.cases;
    switch (r.outcome) {
      case TableOutcome::kRight:
        ++t.right;
        break;
      case TableOutcome::kAmbiguous:
        ++t.ambiguous;
        break;
      case TableOutcome::kRefused:
        ++t.refused;
        break;
      case TableOutcome::kWrong:
        ++t.wrong;
        break;
      case TableOutcome::kUnsettled:
        ++t.unsettled;
        break;
    }
    if (Symmetric(r.c.shape, r.c.colour)) continue;
    ++t.determinable;
    if (r.outcome == TableOutcome::kAmbiguous) continue;
    ++t.determinable_not_ambiguous;
    t.determinable_right += r.outcome == TableOutcome::kRight;
  }
  return t;
}

std::string TableMarkdown(const std::vector<TableRow>& rows) {
  std::map<std::pair<int, int>, std::vector<const TableRow*>> groups;
  for (const TableRow& r : rows) {
    groups[{static_cast<int>(r.c.shape), static_cast<int>(r.c.colour)}].push_back(&r);
  }
  std::string s =
      "| shape | colour | symmetric | cases | right | ambiguous | refused | wrong | unsettled |\n"
      "|---|---|---|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& [key, g] : groups) {
    // A copy, not a lambda: clang 14 cannot capture a structured binding.
    std::vector<TableRow> v;
    for (const TableRow* r : g) v.push_back(*r);
    const TableCounts t = CountTable(v);
    const auto shape = static_cast<TableShape>(key.first);
    const auto colour = static_cast<TableColour>(key.second);
    s += fmt::format("| {} | {} | {} | {} | {} | {} | {} | {} | {} |\n", TableShapeName(shape),
                     TableColourName(colour), Symmetric(shape, colour) ? "yes" : "no", t.cases,
                     t.right, t.ambiguous, t.refused, t.wrong, t.unsettled);
  }
  return s;
}

TableCounts RunRegisterTable(const TableOptions& o, const Log& log, const Log& print) {
  o.Check();
  if (o.json.empty()) throw InputError("bench register-table needs --json FILE");
  // Before minutes of work: the folder the figures go to.
  if (const fs::path dir = fs::absolute(o.json).parent_path(); !fs::is_directory(dir))
    throw InputError(
        fmt::format("--json '{}': folder '{}' does not exist", o.json.string(), dir.string()));
  std::vector<TableCase> cases = DrawTableCases(o);
  if (o.only_case > 0) cases = {cases[static_cast<size_t>(o.only_case - 1)]};
  std::vector<TableRow> rows;
  nlohmann::json jrows = nlohmann::json::array();
  const auto t0 = std::chrono::steady_clock::now();
  for (size_t i = 0; i < cases.size(); ++i) {
    const TableCase& c = cases[i];
    rows.push_back(RunTableCase(c, o.points, o.options, o.ct_dir));
    const TableRow& r = rows.back();
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    log(fmt::format(
        "case {}/{} {} {} mm {} noise {:.4f} overlap {:.2f}: {} ({:.2f} deg, "
        "{:.4f} of the size{}{}), {} left",
        i + 1, cases.size(), TableShapeName(c.shape), c.size_mm, TableColourName(c.colour),
        c.noise_fraction, c.overlap, TableOutcomeName(r.outcome), r.rotation_error_deg,
        r.translation_error_fraction, r.result.success ? "" : "; ", r.result.reason,
        Duration(elapsed / static_cast<double>(i + 1) *
                 static_cast<double>(cases.size() - i - 1))));
    jrows.push_back({{"case", o.only_case > 0 ? o.only_case : static_cast<int>(i + 1)},
                     {"shape", TableShapeName(c.shape)},
                     {"size_mm", c.size_mm},
                     {"colour", TableColourName(c.colour)},
                     {"symmetric", Symmetric(c.shape, c.colour)},
                     {"noise_fraction", c.noise_fraction},
                     {"overlap", c.overlap},
                     {"seed", c.seed},
                     {"outcome", TableOutcomeName(r.outcome)},
                     {"success", r.result.success},
                     {"ambiguous", r.result.ambiguous},
                     {"reason", r.result.reason},
                     {"rotation_error_deg", r.rotation_error_deg},
                     {"translation_error_fraction", r.translation_error_fraction},
                     {"fitness", r.result.fitness},
                     {"inlier_rmse_mm", r.result.inlier_rmse_mm},
                     {"last_reach_mm", r.result.used.icp_max_correspondence_mm.empty()
                                           ? 0.0
                                           : r.result.used.icp_max_correspondence_mm.back()},
                     {"conditioning", r.result.conditioning},
                     {"colour_agreement", r.result.colour_agreement},
                     {"second_opinion", pipeline::SecondOpinionName(r.result.second_opinion)},
                     {"second_origin", r.result.second_origin},
                     {"second_fitness", r.result.second_fitness},
                     {"second_colour_agreement", r.result.second_colour_agreement},
                     {"total_ms", r.result.total_ms}});
  }
  const TableCounts t = CountTable(rows);
  print(TableMarkdown(rows));
  print(fmt::format(
      "{} cases: {} right, {} ambiguous, {} refused, {} wrong successes, {} successes on "
      "symmetric cases; verified {:.1f} % of the {} determinable cases not reported ambiguous",
      t.cases, t.right, t.ambiguous, t.refused, t.wrong, t.unsettled, 100 * t.VerifiedRate(),
      t.determinable_not_ambiguous));
  nlohmann::json j = {{"cases", jrows},
                      {"seed", o.seed},
                      {"points", o.points},
                      {"bounds",
                       {{"right_rotation_deg", kRightRotationDeg},
                        {"right_translation_fraction", kRightTranslationFraction}}},
                      {"counts",
                       {{"cases", t.cases},
                        {"right", t.right},
                        {"ambiguous", t.ambiguous},
                        {"refused", t.refused},
                        {"wrong", t.wrong},
                        {"unsettled", t.unsettled},
                        {"determinable", t.determinable},
                        {"determinable_not_ambiguous", t.determinable_not_ambiguous},
                        {"verified_rate", t.VerifiedRate()}}}};
  io::WriteJsonAtomic(o.json, j);
  return t;
}

bool RunRegisterTableCommand(TableOptions o, const std::vector<std::string>& shapes, int threads,
                             const Log& log, const Log& print) {
  LimitThreads(threads);
  for (const std::string& s : shapes) o.shapes.push_back(ParseTableShape(s));
  const TableCounts t = RunRegisterTable(o, log, print);
  if (t.wrong + t.unsettled == 0) return true;
  log(fmt::format(
      "mscs-twin: bench register-table: {} wrong successes and {} successes on symmetric cases",
      t.wrong, t.unsettled));
  return false;
}

}  // namespace twin::validation
