#include "sim/random.hpp"

#include <cmath>

namespace twin::sim {

NormalTable::NormalTable() {
  // Newton on the CDF, walking outwards from the median so that each start is close.
  constexpr int kN = 1 << 16;
  const double inv_sqrt2 = 1 / std::sqrt(2.0), inv_sqrt_2pi = 1 / std::sqrt(2 * std::numbers::pi);
  double x = 0;
  for (int i = kN / 2; i < kN; ++i) {
    const double p = (i + 0.5) / kN;
    for (int it = 0; it < 50; ++it) {
      const double cdf = 0.5 * std::erfc(-x * inv_sqrt2);
      const double step = (cdf - p) / (std::exp(-0.5 * x * x) * inv_sqrt_2pi);
      x -= step;
      if (std::abs(step) < 1e-13) break;
    }
    table_[i] = static_cast<float>(x);
    table_[kN - 1 - i] = static_cast<float>(-x);  // symmetric
  }
}

const NormalTable& NormalTable::Get() {
  static const NormalTable table;  // immutable data, built once
  return table;
}

}  // namespace twin::sim
