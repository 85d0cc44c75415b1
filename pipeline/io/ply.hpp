// Point clouds as binary little-endian PLY (MeshLab, CloudCompare, Open3D, PCL read it).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace twin::io {

struct ColoredCloud {
  std::vector<Eigen::Vector3f> points_mm;         // frame given by the producer
  std::vector<Eigen::Matrix<uint8_t, 3, 1>> rgb;  // same size as points_mm
  std::vector<uint8_t> labels;                    // empty, or one class id per point
};

// Writes x y z (float), red green blue (uchar) and, when present, label (uchar). Atomic.
void WritePly(const std::filesystem::path& path, const ColoredCloud& cloud);

// Why a PLY file (cloud or mesh) cannot be what its header declares, before a PLY library reads
// it ("" when it can): the header must be PLY header lines up to an `end_header` line in the
// first 64 KiB (PCL and assimp misread others, and assimp loops for ever on some), with known
// property types and sane counts, and the body must be long enough for the elements declared
// (binary: their size, a lower bound with lists; ASCII: a line a row). The reason does not name
// the file.
std::string PlyProblem(const std::filesystem::path& path);

}  // namespace twin::io
