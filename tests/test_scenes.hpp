// Overrides that place the objects of tests/data/scenes/ where a test computes them.
#pragma once

#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include "fmt/format.h"

namespace twin::testing {

// fronto_parallel_plate.yaml's overrides: the plate facing the left camera squarely at
// `distance_mm` along its axis, with the rig's `distortion` (a YAML map). rig_from_plate =
// rig_from_left * T(0, 0, d) * Rx(180); rig_from_left is Ry(phi), so the rotation is Ry(7) Rx(180)
// and the centre is (-B/2 + d sin(phi), 0, d cos(phi)).
inline std::vector<std::string> FrontoParallelPlate(double distance_mm,
                                                    const std::string& distortion) {
  const double phi = 7.0 * std::numbers::pi / 180;
  const double b = 2 * 499.82 * std::tan(phi);
  return {"rig.distortion=" + distortion,
          fmt::format("objects.0.pose.translation_mm=[{:.17g}, 0, {:.17g}]",
                      -b / 2 + distance_mm * std::sin(phi), distance_mm * std::cos(phi))};
}

}  // namespace twin::testing
