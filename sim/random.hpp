// Counter-based randomness: every draw is a pure function of (seed, frame, stream, index,
// sample), never of the thread that asks, so images do not depend on the thread count.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>
#include <vector>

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
  kLightFlicker = 6,
  kDataset = 7,
};

constexpr uint64_t HashKey(uint64_t seed, uint64_t frame, Stream stream, uint64_t index,
                           uint64_t sample) {
  uint64_t h = Mix64(seed);
  h = Mix64(h ^ frame);
  h = Mix64(h ^ static_cast<uint64_t>(stream));
  h = Mix64(h ^ index);
  return Mix64(h ^ sample);
}

// Uniform in [0, 1) with 53 random bits.
constexpr double ToUnit(uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }

// Standard normals by inverse-transform sampling from a table of the inverse normal CDF at the
// 2^16 quantile midpoints (tails to +-4.3 sigma). Exact in distribution to 1/65536 in probability,
// and several times cheaper than Box-Muller in the per-pixel sensor model.
class NormalTable {
 public:
  static const NormalTable& Get();
  float operator()(uint16_t u) const { return table_[u]; }
  // Three independent standard normals from one 64-bit hash.
  void Three(uint64_t h, float out[3]) const {
    out[0] = table_[h & 0xFFFF];
    out[1] = table_[(h >> 16) & 0xFFFF];
    out[2] = table_[(h >> 32) & 0xFFFF];
  }

 private:
  NormalTable();
  float table_[1 << 16];
};

}  // namespace twin::sim
