// The feature-class table of DESIGN.md (assets/labels.json, compiled in): ids, names, colours.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace twin::io {

struct LabelClass {
  uint8_t id = 0;
  std::string name;
  Eigen::Vector3f color;  // linear RGB in [0, 1]
};

// The seven classes, indexed by id.
const std::vector<LabelClass>& LabelTable();

// 8-bit RGB of a class's colour; throws InputError for an unknown id.
Eigen::Matrix<uint8_t, 3, 1> LabelColor8(uint8_t id);

}  // namespace twin::io
