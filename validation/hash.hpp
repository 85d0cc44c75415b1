// A stable 64-bit key of text (caches, sweep cells): std::hash is not stable across builds.
#pragma once

#include <cstdint>
#include <string_view>

namespace twin::validation {

// FNV-1a, 64 bits.
inline uint64_t Fnv1a(std::string_view s) {
  uint64_t h = 1469598103934665603ull;
  for (unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

}  // namespace twin::validation
