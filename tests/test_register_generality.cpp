// Registration of any pair of clouds (pipeline only): label-free coloured clouds of three
// procedural objects at 5 mm, 0.5 m and 5 m across, each moved by seeded random transforms, the
// target a partial, independently sampled, noisy view. Default options only: every length is
// derived from the model. Prints a table (object, scale, rates, errors, wrong successes); about a
// minute in Release on 2 cores.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <numbers>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "pipeline/geometry/geometry.hpp"
#include "pipeline/registration/register.hpp"
#include "pose_matchers.hpp"

namespace twin::pipeline {
namespace {

using twin::testing::PoseNear;

constexpr int kTransforms = 50;                // per object and scale, seeded
constexpr double kMaxTurnDeg = 30;             // rotation about a random axis, uniform up to this
constexpr double kMaxShiftFraction = 0.10;     // translation up to this fraction of the size
constexpr double kNoiseFraction = 0.001;       // Gaussian noise per axis, of the size
constexpr double kWindowFraction = 0.7;        // the target: a square window this wide, of the size
constexpr double kWindowJitterFraction = 0.1;  // its centre moves by up to this
constexpr int kCellsAcross = 140;              // jittered grid: about 20k points per unit square
// A good registration: e_t within this fraction of the size and e_r within this.
constexpr double kGoodTranslationFraction = 0.002;
constexpr double kGoodRotationDeg = 0.2;
// A wrong pose: e_r or e_t beyond these (10x the good ones). None may be reported as a success.
constexpr double kWrongRotationDeg = 2;
constexpr double kWrongTranslationFraction = 0.02;
constexpr double kMinGoodRate = 0.95;  // of the transforms, for each object and scale
const double kSizesMm[] = {5, 500, 5000};

using Rgb = Eigen::Matrix<uint8_t, 3, 1>;

// An object on the unit footprint [-0.5, 0.5]^2 seen from +z: its height, its outline (holes
// included) and its paint.
struct Object {
  const char* name;
  double (*height)(double x, double y);
  bool (*inside)(double x, double y);
  Rgb (*colour)(double x, double y);
};

double Gauss(double x, double y, double cx, double cy, double s) {
  return std::exp(-((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (2 * s * s));
}

Rgb Paint(double a, double b) {  // two patterns in [-1, 1] to a colour
  return Rgb(static_cast<uint8_t>(std::lround(128 + 90 * a)),
             static_cast<uint8_t>(std::lround(128 + 60 * b)),
             static_cast<uint8_t>(std::lround(128 - 50 * a + 30 * b)));
}

// A bumpy terrain patch: bumps and pits of different sizes, a tilt and a ripple.
double TerrainZ(double x, double y) {
  return 0.03 * x + 0.10 * Gauss(x, y, -0.3, -0.2, 0.12) + 0.07 * Gauss(x, y, 0.25, -0.3, 0.08) -
         0.06 * Gauss(x, y, 0.1, 0.2, 0.15) + 0.05 * Gauss(x, y, -0.15, 0.3, 0.06) +
         0.08 * Gauss(x, y, 0.35, 0.25, 0.1) - 0.04 * Gauss(x, y, -0.35, 0.1, 0.05) +
         0.05 * Gauss(x, y, 0.0, -0.05, 0.04) + 0.02 * std::sin(7 * x + 3 * y);
}
bool TerrainInside(double x, double y) { return std::abs(x) <= 0.5 && std::abs(y) <= 0.5; }
Rgb TerrainColour(double x, double y) {
  return Paint(std::sin(2 * std::numbers::pi * (2.3 * x + 0.7 * y)),
               std::cos(2 * std::numbers::pi * 1.7 * y + 1.0));
}

// A bent bracket: a plate folded up along y = 0.15 (35 deg) and along x = 0.3 (31 deg), with five
// holes of different sizes.
double BracketZ(double x, double y) {
  return 0.7 * std::max(0.0, y - 0.15) + 0.6 * std::max(0.0, x - 0.3);
}
bool BracketInside(double x, double y) {
  if (std::abs(x) > 0.5 || std::abs(y) > 0.5) return false;
  const double holes[][3] = {{-0.25, -0.2, 0.08},
                             {0.2, -0.3, 0.05},
                             {0.05, -0.05, 0.06},
                             {-0.15, 0.32, 0.07},
                             {0.42, -0.1, 0.04}};
  for (const auto& h : holes) {
    if ((x - h[0]) * (x - h[0]) + (y - h[1]) * (y - h[1]) < h[2] * h[2]) return false;
  }
  return true;
}
Rgb BracketColour(double x, double y) {
  return Paint(std::sin(2 * std::numbers::pi * (1.3 * x + 0.4 * y)),
               std::sin(2 * std::numbers::pi * (0.5 * x - 1.1 * y)));
}

// A partial dome (a spherical cap) with a curved ridge and a dimple.
double DomeZ(double x, double y) {
  const double cap = std::sqrt(0.36 - x * x - y * y) - 0.6;
  const double d = x - (0.12 + 0.8 * y * y);  // across the ridge
  const double along =
      std::clamp((0.35 - y) / 0.1, 0.0, 1.0) * std::clamp((y + 0.4) / 0.1, 0.0, 1.0);
  return cap + 0.035 * along * std::exp(-d * d / (2 * 0.02 * 0.02)) -
         0.03 * Gauss(x, y, -0.2, 0.15, 0.05);
}
bool DomeInside(double x, double y) { return x * x + y * y <= 0.25; }
Rgb DomeColour(double x, double y) {
  const double r = std::hypot(x, y), a = std::atan2(y, x);
  return Paint(std::sin(2 * std::numbers::pi * 3 * r), std::cos(3 * a + 0.5));
}

const Object kObjects[] = {{"terrain", TerrainZ, TerrainInside, TerrainColour},
                           {"bracket", BracketZ, BracketInside, BracketColour},
                           {"dome", DomeZ, DomeInside, DomeColour}};

// The object sampled on a jittered grid (seeded), scaled to `size_mm`, keeping the unit
// footprint points `keep` accepts.
template <class Keep>
io::ColoredCloud Sample(const Object& o, double size_mm, uint64_t seed, Keep keep) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  io::ColoredCloud c;
  for (int iy = 0; iy <= kCellsAcross; ++iy) {
    for (int ix = 0; ix <= kCellsAcross; ++ix) {
      const double x = -0.5 + (ix + u(rng)) / kCellsAcross, y = -0.5 + (iy + u(rng)) / kCellsAcross;
      if (!o.inside(x, y) || !keep(x, y)) continue;
      c.points_mm.push_back((size_mm * Eigen::Vector3d(x, y, o.height(x, y))).cast<float>());
      c.rgb.push_back(o.colour(x, y));
    }
  }
  return c;
}

struct Trial {
  bool success = false;
  std::string reason;
  double e_t_fraction = 0, e_r_deg = 0, ms = 0, fitness = 0;
  size_t target_points = 0;
  SecondOpinion second = SecondOpinion::kNotRun;
  Eigen::Isometry3d estimate, truth;
};

Trial RunTrial(const Object& object, double size_mm, const PreparedModel& model, int index) {
  std::mt19937_64 rng(1000003 * static_cast<uint64_t>(index) + 17);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> g(0, 1);
  // Each vector drawn z, y, x in statements of their own: the order GCC evaluated a
  // constructor's three arguments in (which the test was made with); clang's is the reverse.
  auto draw3 = [&](auto& d) {
    const double z = d(rng), y = d(rng), x = d(rng);
    return Eigen::Vector3d(x, y, z);
  };
  const Eigen::Vector3d axis = draw3(g).normalized();
  const Eigen::Vector3d dir = draw3(g).normalized();
  Eigen::Isometry3d truth = Eigen::Isometry3d::Identity();
  truth.linear() = Eigen::AngleAxisd(kMaxTurnDeg * u(rng) * geom::kDegToRad, axis).matrix();
  truth.translation() = dir * (kMaxShiftFraction * size_mm * u(rng));
  const double cx = kWindowJitterFraction * (2 * u(rng) - 1),
               cy = kWindowJitterFraction * (2 * u(rng) - 1);
  const double half = kWindowFraction / 2;
  io::ColoredCloud target = Sample(object, size_mm, 7919 + index, [&](double x, double y) {
    return std::abs(x - cx) <= half && std::abs(y - cy) <= half;
  });
  std::normal_distribution<double> noise(0, kNoiseFraction * size_mm);
  for (Eigen::Vector3f& p : target.points_mm) {
    p = (truth * p.cast<double>() + draw3(noise)).cast<float>();
  }
  const RegistrationResult r = Register(model, target, RegistrationOptions{});
  Trial t;
  t.success = r.success;
  t.reason = r.reason;
  t.ms = r.total_ms;
  t.fitness = r.fitness;
  t.target_points = target.points_mm.size();
  t.second = r.second_opinion;
  t.estimate = r.target_from_source;
  t.truth = truth;
  const geom::PoseError e = geom::PoseErrorOf(r.target_from_source, truth);
  t.e_t_fraction = e.t_mm / size_mm;
  t.e_r_deg = e.r_deg;
  return t;
}

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}
double Max(const std::vector<double>& v) {
  return v.empty() ? NAN : *std::max_element(v.begin(), v.end());
}
double Min(const std::vector<double>& v) {
  return v.empty() ? NAN : *std::min_element(v.begin(), v.end());
}
std::string CountText(const std::string& name, int n) {
  return name + " " + std::to_string(n) + "; ";
}

TEST(RegisterGenerality, LabelFreeObjectsFrom5mmTo5m) {
  const auto t0 = std::chrono::steady_clock::now();
  const unsigned workers = std::clamp(std::thread::hardware_concurrency(), 1u, 4u);
  std::printf("%-8s %7s %6s %6s %7s %7s %7s %7s %6s %6s %6s %5s %6s  %s\n", "object", "size mm",
              "points", "target", "success", "good", "e_t med", "e_t max", "e_r med", "e_r max",
              "wrong", "ms", "fit min", "second opinions");
  std::printf("%-8s %7s %6s %6s %7s %7s %7s %7s %6s %6s\n", "", "", "model", "median", "", "",
              "% size", "% size", "deg", "deg");
  for (const Object& object : kObjects) {
    for (const double size_mm : kSizesMm) {
      const io::ColoredCloud model_cloud =
          Sample(object, size_mm, 1, [](double, double) { return true; });
      const PreparedModel model(model_cloud, ModelOptions{});
      std::vector<Trial> trials(kTransforms);
      std::vector<std::thread> pool;
      for (unsigned w = 0; w < workers; ++w) {
        pool.emplace_back([&, w] {
          for (int i = static_cast<int>(w); i < kTransforms; i += static_cast<int>(workers)) {
            trials[i] = RunTrial(object, size_mm, model, i);
          }
        });
      }
      for (std::thread& t : pool) t.join();
      int successes = 0, good = 0, wrong = 0;
      std::vector<double> e_t, e_r, ms, points, fitness;
      std::map<std::string, int> seconds;
      for (int i = 0; i < kTransforms; ++i) {
        const Trial& t = trials[i];
        ms.push_back(t.ms);
        points.push_back(static_cast<double>(t.target_points));
        ++seconds[SecondOpinionName(t.second)];
        if (!t.success) {
          std::printf("  %s %g mm, transform %d: %s\n", object.name, size_mm, i, t.reason.c_str());
          continue;
        }
        ++successes;
        fitness.push_back(t.fitness);
        e_t.push_back(100 * t.e_t_fraction);
        e_r.push_back(t.e_r_deg);
        good += t.e_t_fraction <= kGoodTranslationFraction && t.e_r_deg <= kGoodRotationDeg;
        // A success far from the truth is the worst output this can give: never.
        const bool far =
            t.e_r_deg > kWrongRotationDeg || t.e_t_fraction > kWrongTranslationFraction;
        wrong += far;
        EXPECT_THAT(t.estimate,
                    PoseNear(t.truth, kWrongRotationDeg, kWrongTranslationFraction * size_mm))
            << object.name << " " << size_mm << " mm, transform " << i << " reported a success";
        if (!far && (t.e_t_fraction > kGoodTranslationFraction || t.e_r_deg > kGoodRotationDeg)) {
          std::printf("  %s %g mm, transform %d: success, e_t %.3f%% e_r %.3f deg\n", object.name,
                      size_mm, i, 100 * t.e_t_fraction, t.e_r_deg);
        }
      }
      std::string second;
      for (const auto& [name, n] : seconds) second += CountText(name, n);
      std::printf(
          "%-8s %7g %6zu %6.0f %6.0f%% %6.0f%% %7.4f %7.4f %6.4f %6.4f %6d %5.0f %6.3f  %s\n",
          object.name, size_mm, model_cloud.points_mm.size(), Median(points),
          100.0 * successes / kTransforms, 100.0 * good / kTransforms, Median(e_t), Max(e_t),
          Median(e_r), Max(e_r), wrong, Median(ms), Min(fitness), second.c_str());
      std::fflush(stdout);
      EXPECT_GE(good, kMinGoodRate * kTransforms) << object.name << " " << size_mm << " mm";
      EXPECT_EQ(wrong, 0) << object.name << " " << size_mm << " mm";
    }
  }
  std::printf("%zu objects x %zu sizes x %d transforms in %.1f s on %u threads\n",
              std::size(kObjects), std::size(kSizesMm), kTransforms,
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
              workers);
}

}  // namespace
}  // namespace twin::pipeline
