// Point clouds as binary little-endian PLY (MeshLab, CloudCompare, Open3D, PCL read it).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <vector>

namespace twin::io {

struct ColoredCloud {
  std::vector<Eigen::Vector3f> points_mm;         // frame given by the producer
  std::vector<Eigen::Matrix<uint8_t, 3, 1>> rgb;  // same size as points_mm
  std::vector<uint8_t> labels;                    // empty, or one class id per point
};

// Writes x y z (float), red green blue (uchar) and, when present, label (uchar). Atomic.
void WritePly(const std::filesystem::path& path, const ColoredCloud& cloud);

}  // namespace twin::io
