// Small statistics and timing helpers of the benchmarks and experiments.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <vector>

namespace twin::validation::report {

// Nearest-rank percentile, p in [0, 1]; NaN for an empty sample.
inline double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(p * (v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

// The middle value, or the mean of the two middle values.
inline double Median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Mean, sample standard deviation, median and maximum; NaN for an empty sample.
struct Summary {
  double mean = 0, std = 0, median = 0, max = 0;
};
inline Summary Summarise(const std::vector<double>& v) {
  if (v.empty()) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    return {nan, nan, nan, nan};
  }
  Summary s;
  for (double x : v) s.mean += x / v.size();
  for (double x : v) s.std += (x - s.mean) * (x - s.mean) / std::max<size_t>(1, v.size() - 1);
  s.std = std::sqrt(s.std);
  s.median = Median(v);
  s.max = *std::max_element(v.begin(), v.end());
  return s;
}

// {mean, std, median, max}; NaN is written as null.
inline nlohmann::json ToJson(const Summary& s) {
  return {{"mean", s.mean}, {"std", s.std}, {"median", s.median}, {"max", s.max}};
}

// Wall-clock seconds of one call.
template <typename F>
double Seconds(F&& f) {
  const auto t0 = std::chrono::steady_clock::now();
  f();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace twin::validation::report
