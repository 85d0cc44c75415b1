// Counter-based randomness: every draw is a pure function of (seed, frame, stream, index,
// sample), never of the thread that asks, so images do not depend on the thread count.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>

namespace twin::sim {

// SplitMix64's finaliser: a bijective 64-bit mix with good avalanche.
constexpr uint64_t Mix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// Named streams so that different uses of randomness never share draws.
enum class Stream : uint64_t {
  kPixelJitter = 1,
  kLensSample = 2,
  kShotNoise = 3,
  kReadNoise = 4,
  kTexture = 5,
};

constexpr uint64_t HashKey(uint64_t seed, uint64_t frame, Stream stream, uint64_t index, uint64_t sample) {
  uint64_t h = Mix64(seed);
  h = Mix64(h ^ frame);
  h = Mix64(h ^ static_cast<uint64_t>(stream));
  h = Mix64(h ^ index);
  return Mix64(h ^ sample);
}

// Uniform in [0, 1) with 53 random bits.
constexpr double ToUnit(uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }

// Standard normal from one key (Box-Muller on two derived uniforms).
inline double Gaussian(uint64_t key) {
  const double u1 = 1.0 - ToUnit(Mix64(key ^ 0x5851f42d4c957f2dULL));  // (0, 1]
  const double u2 = ToUnit(Mix64(key ^ 0x14057b7ef767814fULL));
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
}

// Two independent standard normals from one key, in float (sensor noise needs no more).
inline void GaussianPair(uint64_t key, float* g0, float* g1) {
  const uint64_t h = Mix64(key ^ 0x5851f42d4c957f2dULL);
  const float u1 = 1.0f - static_cast<float>(h >> 40) * (1.0f / 16777216.0f);  // (0, 1]
  const float u2 = static_cast<float>(h & 0xFFFFFFu) * (1.0f / 16777216.0f);
  const float r = std::sqrt(-2.0f * std::log(u1));
  const float a = 2.0f * std::numbers::pi_v<float> * u2;
  *g0 = r * std::cos(a);
  *g1 = r * std::sin(a);
}

}  // namespace twin::sim
