// PLY point clouds read with PCL (any layout PCL reads: ascii, binary, with rgb or red/green/blue,
// labels), in a child process (PCL's parser aborts on some headers).
#include <pcl/PCLPointCloud2.h>
#include <pcl/io/ply_io.h>

#include <cstring>
#include <fstream>
#include <string>

#include "fmt/format.h"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/registration/register.hpp"

namespace twin::pipeline {

namespace {
std::string CloudBytes(const io::ColoredCloud& c);
io::ColoredCloud ReadPlyHere(const std::filesystem::path& path);
}  // namespace

io::ColoredCloud ReadPly(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    throw InputError(fmt::format("'{}': no such file", path.string()));
  // PCL prints its own complaints about files it cannot parse (library code must not change its
  // global verbosity to hide them): the header is checked here first, so that a file that is no
  // PLY at all is refused without a word from PCL.
  {
    std::ifstream in(path, std::ios::binary);
    std::string header(65536, '\0');
    in.read(header.data(), static_cast<std::streamsize>(header.size()));
    header.resize(static_cast<size_t>(in.gcount()));
    if (header.rfind("ply\n", 0) != 0 && header.rfind("ply\r\n", 0) != 0)
      throw InputError(fmt::format("'{}': not a PLY file (no 'ply' line first)", path.string()));
    if (header.find("element vertex") == std::string::npos ||
        header.find("end_header") == std::string::npos) {
      throw InputError(
          fmt::format("'{}': not a readable PLY point cloud (no vertex element or "
                      "end_header in the first 64 KiB)",
                      path.string()));
    }
    if (const std::string why = io::PlyProblem(path); !why.empty())
      throw InputError(fmt::format("'{}': {}", path.string(), why));
  }
  // PCL's PLY parser asserts (aborts the program) on some headers it does not expect (green
  // without red; found by fuzzing): it runs in a child process. Time limit: 60 s and 2 s a MB.
  const double size_mb = static_cast<double>(std::filesystem::file_size(path, ec)) / 1e6;
  const std::string bytes = io::RunIsolated(
      [&] { return CloudBytes(ReadPlyHere(path)); },
      fmt::format("'{}': not a readable PLY point cloud", path.string()), 60 + 2 * size_mb);
  io::ColoredCloud c;
  try {
    size_t at = 0;
    io::TakeArray(bytes, &at, &c.points_mm);
    io::TakeArray(bytes, &at, &c.rgb);
    io::TakeArray(bytes, &at, &c.labels);
  } catch (const std::runtime_error&) {
    throw InputError(fmt::format("'{}': the reader's answer was cut short", path.string()));
  }
  return c;
}

namespace {

// A cloud as bytes for the pipe of io::RunIsolated.
std::string CloudBytes(const io::ColoredCloud& c) {
  std::string out;
  io::PutArray(&out, c.points_mm);
  io::PutArray(&out, c.rgb);
  io::PutArray(&out, c.labels);
  return out;
}

io::ColoredCloud ReadPlyHere(const std::filesystem::path& path) {
  pcl::PCLPointCloud2 blob;
  pcl::PLYReader reader;
  if (reader.read(path.string(), blob) < 0 || (blob.data.empty() && blob.width * blob.height > 0))
    throw InputError(fmt::format("'{}': not a readable PLY point cloud", path.string()));
  const pcl::PCLPointField* f[7] = {};  // x y z rgb label red green blue
  const pcl::PCLPointField *red = nullptr, *green = nullptr, *blue = nullptr;
  for (const pcl::PCLPointField& field : blob.fields) {
    if (field.name == "x") f[0] = &field;
    if (field.name == "y") f[1] = &field;
    if (field.name == "z") f[2] = &field;
    if (field.name == "rgb" || field.name == "rgba") f[3] = &field;
    if (field.name == "label") f[4] = &field;
    if (field.name == "red") red = &field;
    if (field.name == "green") green = &field;
    if (field.name == "blue") blue = &field;
  }
  if (!f[0] || !f[1] || !f[2])
    throw InputError(fmt::format("'{}': the PLY has no x, y, z vertex properties", path.string()));
  auto value = [&](const pcl::PCLPointField& field, const uint8_t* p) -> double {
    p += field.offset;
    switch (field.datatype) {
      case pcl::PCLPointField::INT8:
        return *reinterpret_cast<const int8_t*>(p);
      case pcl::PCLPointField::UINT8:
        return *p;
      case pcl::PCLPointField::INT16: {
        int16_t v;
        std::memcpy(&v, p, 2);
        return v;
      }
      case pcl::PCLPointField::UINT16: {
        uint16_t v;
        std::memcpy(&v, p, 2);
        return v;
      }
      case pcl::PCLPointField::INT32: {
        int32_t v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::UINT32: {
        uint32_t v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::FLOAT32: {
        float v;
        std::memcpy(&v, p, 4);
        return v;
      }
      case pcl::PCLPointField::FLOAT64: {
        double v;
        std::memcpy(&v, p, 8);
        return v;
      }
      default:
        return std::numeric_limits<double>::quiet_NaN();
    }
  };
  const size_t n = static_cast<size_t>(blob.width) * blob.height;
  io::ColoredCloud c;
  c.points_mm.reserve(n);
  c.rgb.reserve(n);
  for (size_t i = 0; i < n; ++i) {
    const uint8_t* p = blob.data.data() + i * blob.point_step;
    const Eigen::Vector3f x(static_cast<float>(value(*f[0], p)),
                            static_cast<float>(value(*f[1], p)),
                            static_cast<float>(value(*f[2], p)));
    if (!x.allFinite()) {  // PCL's NaN points are no points; an unreadable type is an error
      if (f[0]->datatype > pcl::PCLPointField::FLOAT64 || f[0]->datatype < 1)
        throw InputError(fmt::format("'{}': x has an unsupported type", path.string()));
      continue;
    }
    c.points_mm.push_back(x);
    Eigen::Matrix<uint8_t, 3, 1> rgb(128, 128, 128);
    if (f[3] != nullptr) {
      uint32_t v;
      std::memcpy(&v, p + f[3]->offset, 4);
      rgb = {static_cast<uint8_t>(v >> 16), static_cast<uint8_t>(v >> 8), static_cast<uint8_t>(v)};
    } else if (red && green && blue) {
      // Integer colours are 0..255; float colours 0..1 (as Open3D and MeshLab write them).
      for (int k = 0; k < 3; ++k) {
        const pcl::PCLPointField& field = *(k == 0 ? red : k == 1 ? green : blue);
        double v = value(field, p);
        if (field.datatype == pcl::PCLPointField::FLOAT32 ||
            field.datatype == pcl::PCLPointField::FLOAT64)
          v *= 255;
        if (!(v >= -0.5 && v <= 255.5)) {
          throw InputError(fmt::format("'{}': colour property '{}' is {} at vertex {}",
                                       path.string(), field.name, value(field, p), i));
        }
        rgb[k] = static_cast<uint8_t>(std::lround(v));
      }
    }
    c.rgb.push_back(rgb);
    if (f[4] != nullptr) {
      const double l = value(*f[4], p);
      if (!(l >= 0 && l <= 255 && l == std::floor(l))) {
        throw InputError(fmt::format("'{}': label {} at vertex {} is not a class id 0..255",
                                     path.string(), l, i));
      }
      c.labels.push_back(static_cast<uint8_t>(l));
    }
  }
  return c;
}

}  // namespace

}  // namespace twin::pipeline
