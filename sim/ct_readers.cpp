// The CT volume readers: NIfTI-1 and NRRD headers checked in this process, then the voxels read
// by VTK (in the reader child), into file order with the voxel-to-LPS transform (mm).
#include "sim/ct_readers.hpp"

#include <vtkDataArray.h>
#include <vtkImageData.h>
#include <vtkNIFTIImageHeader.h>
#include <vtkNIFTIImageReader.h>
#include <vtkNew.h>
#include <vtkNrrdReader.h>
#include <vtkPointData.h>
#include <zlib.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "fmt/format.h"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/text.hpp"

namespace twin::sim::ct_detail {

// Runs one filter and fails with the file's name if VTK reported an error.
void Run(vtkAlgorithm* algorithm, VtkMessages* messages, const std::filesystem::path& file,
         const char* stage) {
  messages->Watch(algorithm);
  algorithm->Update();
  if (!messages->error.empty()) {
    throw InputError(
        fmt::format("CT volume '{}': {} failed: {}", file.string(), stage, messages->error));
  }
}

namespace {

using text::Lower;
using text::Trim;

// Copies VTK's scalars into file order: `flip_k` undoes the NIfTI reader's slice reversal.
template <typename T>
void CopyScalars(const T* in, const Eigen::Vector3i& d, bool flip_k, double slope, double inter,
                 std::vector<float>* out) {
  const size_t plane = static_cast<size_t>(d.x()) * d.y();
  out->resize(plane * d.z());
  for (int k = 0; k < d.z(); ++k) {
    const T* src = in + plane * (flip_k ? d.z() - 1 - k : k);
    float* dst = out->data() + plane * k;
    if (slope == 1 && inter == 0) {
      for (size_t i = 0; i < plane; ++i) dst[i] = static_cast<float>(src[i]);
    } else {
      for (size_t i = 0; i < plane; ++i) dst[i] = static_cast<float>(src[i] * slope + inter);
    }
  }
}

void TakeScalars(vtkImageData* image, const std::filesystem::path& file, bool flip_k, double slope,
                 double inter, Volume* v) {
  int extent[6];
  image->GetExtent(extent);
  v->dims = {extent[1] - extent[0] + 1, extent[3] - extent[2] + 1, extent[5] - extent[4] + 1};
  vtkDataArray* scalars = image->GetPointData()->GetScalars();
  if (scalars == nullptr || v->dims.minCoeff() < 1) {
    throw InputError(fmt::format("CT volume '{}' holds no voxels", file.string()));
  }
  if (v->dims.minCoeff() < 2) {
    throw InputError(fmt::format("CT volume '{}' is {}x{}x{} voxels: not a 3-D volume",
                                 file.string(), v->dims.x(), v->dims.y(), v->dims.z()));
  }
  if (scalars->GetNumberOfComponents() != 1) {
    throw InputError(fmt::format("CT volume '{}' has {} components per voxel, not one (scalar)",
                                 file.string(), scalars->GetNumberOfComponents()));
  }
  switch (scalars->GetDataType()) {
    vtkTemplateMacro(CopyScalars(static_cast<const VTK_TT*>(scalars->GetVoidPointer(0)), v->dims,
                                 flip_k, slope, inter, &v->values));
    default:
      throw InputError(fmt::format("CT volume '{}' has an unsupported voxel type '{}'",
                                   file.string(), scalars->GetDataTypeAsString()));
  }
}

Eigen::Matrix4d LpsFromRas() {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m(0, 0) = m(1, 1) = -1;
  return m;
}

// Refuses a volume whose voxels would not fit the memory limit (80% of this machine's memory):
// VTK's copy (`reader_bytes` a voxel) and ours, 4 B each: the reader child's floats and its
// answer while the parent receives it (up to twice 4 B as the string grows), then the parent's
// floats and padded floats; at most 16 B a voxel of ours are alive at once.
void CheckVoxelMemory(const std::filesystem::path& file, const std::string& shape, double voxels,
                      double reader_bytes) {
  const double mb = voxels * (reader_bytes + 16) / 1e6, limit = io::MemoryLimitMb(0);
  if (mb > limit) {
    throw InputError(fmt::format(
        "CT volume '{}': {} voxels need about {:.0f} MB to read, above the limit of {:.0f} MB "
        "(80% of this machine's memory)",
        file.string(), shape, mb, limit));
  }
}

// Bits per voxel of a scalar NIfTI datatype code; 0 for the others (complex, RGB, unknown).
int NiftiScalarBits(int datatype) {
  switch (datatype) {
    case 2:    // uint8
    case 256:  // int8
      return 8;
    case 4:    // int16
    case 512:  // uint16
      return 16;
    case 8:    // int32
    case 16:   // float32
    case 768:  // uint32
      return 32;
    case 64:    // float64
    case 1024:  // int64
    case 1280:  // uint64
      return 64;
    default:
      return 0;
  }
}

// The data a NIfTI-1 header declares, checked against what the file holds before VTK allocates
// it (a garbled dim asked for 9.7 GB): the uncompressed size is the file's, or for gzip its
// trailer's (the size modulo 2^32, so only declarations under 4 GB can be checked against it).
// The voxels must also fit the memory limit (the reader, the float copy and the padded copy).
void CheckNiftiHeader(const std::filesystem::path& file) {
  unsigned char h[352] = {};
  int got = 0;
  if (gzFile gz = gzopen(file.c_str(), "rb")) {  // reads plain files as they are, too
    got = gzread(gz, h, sizeof h);
    gzclose(gz);
  }
  if (got < 348) return;  // VTK refuses it with its own message
  auto i16 = [&](int at, bool swap) {
    uint16_t v;
    std::memcpy(&v, h + at, 2);
    return static_cast<int16_t>(swap ? static_cast<uint16_t>((v >> 8) | (v << 8)) : v);
  };
  int32_t size;
  std::memcpy(&size, h, 4);
  const bool swap = size != 348;
  if (swap && __builtin_bswap32(static_cast<uint32_t>(size)) != 348) return;  // not NIfTI-1
  const int dims = i16(40, swap);
  if (dims < 1 || dims > 7) {
    throw InputError(
        fmt::format("CT volume '{}': NIfTI dim[0] is {}, not 1 to 7", file.string(), dims));
  }
  uint64_t voxels = 1;
  std::string shape;
  for (int d = 1; d <= dims; ++d) {
    const int n = i16(40 + 2 * d, swap);
    if (n < 1) {
      throw InputError(fmt::format("CT volume '{}': NIfTI dim[{}] is {}", file.string(), d, n));
    }
    voxels *= static_cast<uint64_t>(n);  // at most 32767^7 < 2^105: checked below, in steps
    if (voxels > (uint64_t{1} << 40))
      throw InputError(
          fmt::format("CT volume '{}': the NIfTI header declares over 2^40 voxels", file.string()));
    shape += fmt::format("{}{}", d > 1 ? "x" : "", n);
  }
  // The voxel type, before VTK sees it: VTK 9.1 sizes its buffer from an unknown datatype code
  // as garbage (fuzzing: 9.8 GB touched, then a crash). Complex and RGB types are not CT data.
  const int datatype = i16(70, swap);
  const int bitpix = NiftiScalarBits(datatype);
  if (bitpix == 0) {
    throw InputError(fmt::format(
        "CT volume '{}': NIfTI datatype {} is not a scalar voxel type (need uint8, int8, int16, "
        "uint16, int32, uint32, int64, uint64, float32 or float64)",
        file.string(), datatype));
  }
  uint32_t offset_bits;
  std::memcpy(&offset_bits, h + 108, 4);
  if (swap) offset_bits = __builtin_bswap32(offset_bits);
  float vox_offset;
  std::memcpy(&vox_offset, &offset_bits, 4);
  const double need = std::max(352.0, std::isfinite(vox_offset) ? vox_offset : 352.0) +
                      static_cast<double>(voxels) * (bitpix / 8);
  std::error_code ec;
  double have = static_cast<double>(std::filesystem::file_size(file, ec));
  if (ec) return;
  std::ifstream in(file, std::ios::binary);
  unsigned char magic[2] = {};
  in.read(reinterpret_cast<char*>(magic), 2);
  bool checkable = true;
  if (magic[0] == 0x1f && magic[1] == 0x8b) {  // gzip (h is what gzread decompressed)
    in.seekg(-4, std::ios::end);
    uint32_t isize = 0;
    in.read(reinterpret_cast<char*>(&isize), 4);
    have = isize;
    checkable = need < 4294967296.0;
  }
  if (checkable && need > have) {
    throw InputError(fmt::format(
        "CT volume '{}': the NIfTI header declares {} voxels of {} bits ({:.0f} bytes with the "
        "header), the file holds {:.0f}",
        file.string(), shape, bitpix, need, have));
  }
  CheckVoxelMemory(file, shape, static_cast<double>(voxels), bitpix / 8);
}

}  // namespace

// What can be checked before VTK reads the voxels (in this process: cheap, and our own code).
void CheckNifti(const std::filesystem::path& file) {
  vtkNew<vtkNIFTIImageReader> reader;
  if (reader->CanReadFile(file.c_str()) == 0) {
    throw InputError(fmt::format("CT volume '{}' is not a NIfTI file", file.string()));
  }
  CheckNiftiHeader(file);
}

// After CheckNifti: VTK reads the file (in the reader child).
Volume ReadNifti(const std::filesystem::path& file, VtkMessages* messages) {
  vtkNew<vtkNIFTIImageReader> reader;
  reader->SetFileName(file.c_str());
  Run(reader, messages, file, "reading");
  vtkNIFTIImageHeader* h = reader->GetNIFTIHeader();
  if (h->GetDim(0) >= 4 && h->GetDim(4) > 1) {  // VTK would quietly read the first volume
    throw InputError(fmt::format("CT volume '{}' is a series of {} volumes; need one",
                                 file.string(), h->GetDim(4)));
  }
  double slope = h->GetSclSlope(), inter = h->GetSclInter();
  if (slope == 0 || !std::isfinite(slope) || !std::isfinite(inter)) slope = 1, inter = 0;
  // VTK reverses the slice order when qfac = -1 so that its (I, J, K) is right-handed (and
  // adjusts its own qform/sform matrices to match); copying the slices back to file order lets the
  // header's transforms apply to the file's (i, j, k) as the NIfTI standard defines them.
  const bool flip_k = reader->GetQFac() < 0;
  Volume v;
  TakeScalars(reader->GetOutput(), file, flip_k, slope, inter, &v);

  Eigen::Matrix4d ras_from_voxel = Eigen::Matrix4d::Identity();
  if (h->GetSFormCode() > 0) {
    double rows[3][4];
    h->GetSRowX(rows[0]);
    h->GetSRowY(rows[1]);
    h->GetSRowZ(rows[2]);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) ras_from_voxel(r, c) = rows[r][c];
  } else if (h->GetQFormCode() > 0) {
    const double b = h->GetQuaternB(), c = h->GetQuaternC(), d = h->GetQuaternD();
    const double a = std::sqrt(std::max(0.0, 1 - (b * b + c * c + d * d)));
    const Eigen::Matrix3d rotation = Eigen::Quaterniond(a, b, c, d).normalized().toRotationMatrix();
    const double qfac = h->GetPixDim(0) < 0 ? -1 : 1;  // NIfTI: 0 means 1
    const Eigen::Vector3d pixdim(h->GetPixDim(1), h->GetPixDim(2), qfac * h->GetPixDim(3));
    ras_from_voxel.topLeftCorner<3, 3>() = rotation * pixdim.asDiagonal();
    ras_from_voxel.topRightCorner<3, 1>() =
        Eigen::Vector3d(h->GetQOffsetX(), h->GetQOffsetY(), h->GetQOffsetZ());
  } else {
    // NIfTI "method 1" (Analyze files): voxel sizes only.
    for (int i = 0; i < 3; ++i) ras_from_voxel(i, i) = h->GetPixDim(i + 1);
  }
  v.lps_from_voxel = LpsFromRas() * ras_from_voxel;
  return v;
}

// NRRD: vtkNrrdReader reads the voxels (raw, ascii, gzip) but takes only the spacing from
// `space directions`, so the geometry comes from the header text here, checked in this process
// before VTK sees the file.
NrrdHeader CheckNrrd(const std::filesystem::path& file) {
  vtkNew<vtkNrrdReader> reader;
  if (reader->CanReadFile(file.c_str()) == 0) {
    throw InputError(fmt::format("CT volume '{}' is not a NRRD file", file.string()));
  }
  std::ifstream in(file, std::ios::binary);
  std::string line, space, directions, origin = "(0,0,0)", type, encoding, data_file;
  std::vector<long long> sizes;
  int dimension = 0;
  bool skips = false;
  std::streamoff header_bytes = -1;
  std::getline(in, line);  // the NRRD000X magic (CanReadFile looks at its first 6 bytes only)
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line.size() != 8 || line.rfind("NRRD000", 0) != 0 || line[7] < '1' || line[7] > '5')
    throw InputError(
        fmt::format("CT volume '{}' is not a NRRD file (no NRRD0001-5 line first)", file.string()));
  for (int number = 2; std::getline(in, line); ++number) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    // The header is text: vtkNrrdReader loops for ever on a NUL byte in it.
    if (std::any_of(line.begin(), line.end(),
                    [](char c) { return static_cast<unsigned char>(c) < 0x20 && c != '\t'; })) {
      throw InputError(
          fmt::format("CT volume '{}': NRRD header line {} is not text", file.string(), number));
    }
    if (line.empty()) {  // end of an attached header
      header_bytes = in.tellg();
      break;
    }
    if (line[0] == '#') continue;
    const size_t colon = line.find(':');
    if (colon == std::string::npos) continue;
    const std::string key = Lower(Trim(line.substr(0, colon)));
    // Key-value pairs use ":=" and are not fields.
    if (colon + 1 < line.size() && line[colon + 1] == '=') continue;
    const std::string value = Trim(line.substr(colon + 1));
    if (key == "dimension") dimension = std::atoi(value.c_str());
    if (key == "space") space = Lower(value);
    if (key == "space directions") directions = value;
    if (key == "space origin") origin = value;
    if (key == "type") type = Lower(value);
    if (key == "encoding") encoding = Lower(value);
    if (key == "data file" || key == "datafile") data_file = value;
    if (key == "byte skip" || key == "byteskip" || key == "line skip" || key == "lineskip") {
      skips = true;
    }
    if (key == "sizes") {
      std::istringstream s(value);
      long long n = 0;
      while (s >> n) sizes.push_back(n);
    }
  }
  if (dimension != 3 || sizes.size() != 3) {
    throw InputError(fmt::format("CT volume '{}' has dimension {}: not a 3-D scalar volume",
                                 file.string(), dimension));
  }
  if (*std::min_element(sizes.begin(), sizes.end()) < 2) {
    throw InputError(fmt::format("CT volume '{}' is {}x{}x{} voxels: not a 3-D volume",
                                 file.string(), sizes[0], sizes[1], sizes[2]));
  }
  // Before VTK allocates what the header says (gzip data can claim any size).
  if (*std::max_element(sizes.begin(), sizes.end()) > (1 << 20) ||
      static_cast<double>(sizes[0]) * sizes[1] * sizes[2] > 1099511627776.0) {
    throw InputError(fmt::format("CT volume '{}': NRRD sizes {}x{}x{} are beyond any CT volume",
                                 file.string(), sizes[0], sizes[1], sizes[2]));
  }
  // vtkImageReader warns through the global logger, not its observers, when raw data runs short:
  // check the size first so that a truncated file fails here, quietly.
  const int bytes =
      type.find("char") != std::string::npos || type.find("int8") != std::string::npos     ? 1
      : type.find("short") != std::string::npos || type.find("int16") != std::string::npos ? 2
      : type.find("long") != std::string::npos || type.find("int64") != std::string::npos ||
              type == "double"
          ? 8
          : 4;
  CheckVoxelMemory(file, fmt::format("{}x{}x{}", sizes[0], sizes[1], sizes[2]),
                   static_cast<double>(sizes[0]) * sizes[1] * sizes[2], bytes);
  if (encoding == "raw" && !skips) {
    std::error_code ec;
    std::filesystem::path data = file;
    std::streamoff offset = header_bytes;
    if (!data_file.empty()) data = file.parent_path() / data_file, offset = 0;
    const auto have = static_cast<long long>(std::filesystem::file_size(data, ec));
    const long long need = sizes[0] * sizes[1] * sizes[2] * bytes;
    if (ec || offset < 0 || have - offset < need) {
      throw InputError(
          fmt::format("CT volume '{}': NRRD data is truncated or missing ({} bytes "
                      "of voxels needed)",
                      file.string(), need));
    }
  }
  Eigen::Matrix4d frame;
  if (space == "left-posterior-superior" || space == "lps") {
    frame = Eigen::Matrix4d::Identity();
  } else if (space == "right-anterior-superior" || space == "ras") {
    frame = LpsFromRas();
  } else {
    throw InputError(
        fmt::format("CT volume '{}': NRRD `space` is '{}'; need left-posterior-superior or "
                    "right-anterior-superior",
                    file.string(), space));
  }
  // "(a,b,c) (d,e,f) (g,h,i)": one vector per axis; the origin likewise.
  const auto vectors = [&](const std::string& text, int count, const char* field) {
    std::vector<Eigen::Vector3d> out;
    std::string t = text;
    for (char& ch : t) {
      if (ch == '(' || ch == ')' || ch == ',') ch = ' ';
    }
    std::istringstream s(t);
    Eigen::Vector3d p;
    while (s >> p.x() >> p.y() >> p.z()) out.push_back(p);
    if (static_cast<int>(out.size()) != count || !s.eof()) {
      throw InputError(
          fmt::format("CT volume '{}': malformed NRRD `{}`: '{}'", file.string(), field, text));
    }
    for (const Eigen::Vector3d& q : out) {
      if (!q.allFinite()) {
        throw InputError(fmt::format("CT volume '{}': non-finite NRRD `{}`", file.string(), field));
      }
    }
    return out;
  };
  const std::vector<Eigen::Vector3d> axes = vectors(directions, 3, "space directions");
  const Eigen::Vector3d o = vectors(origin, 1, "space origin")[0];
  Eigen::Matrix4d space_from_voxel = Eigen::Matrix4d::Identity();
  for (int i = 0; i < 3; ++i) space_from_voxel.block<3, 1>(0, i) = axes[i];
  space_from_voxel.block<3, 1>(0, 3) = o;
  if (std::abs(space_from_voxel.topLeftCorner<3, 3>().determinant()) < 1e-30) {
    throw InputError(
        fmt::format("CT volume '{}': NRRD `space directions` are degenerate", file.string()));
  }

  return {Eigen::Vector3i(static_cast<int>(sizes[0]), static_cast<int>(sizes[1]),
                          static_cast<int>(sizes[2])),
          frame * space_from_voxel};
}

// After CheckNrrd: VTK reads the voxels (in the reader child).
Volume ReadNrrd(const std::filesystem::path& file, const NrrdHeader& header,
                VtkMessages* messages) {
  vtkNew<vtkNrrdReader> reader;
  reader->SetFileName(file.c_str());
  Run(reader, messages, file, "reading");
  Volume v;
  TakeScalars(reader->GetOutput(), file, false, 1, 0, &v);
  if (v.dims != header.sizes) {
    throw InputError(fmt::format("CT volume '{}': read {}x{}x{} voxels, the header says {}x{}x{}",
                                 file.string(), v.dims.x(), v.dims.y(), v.dims.z(),
                                 header.sizes.x(), header.sizes.y(), header.sizes.z()));
  }
  v.lps_from_voxel = header.lps_from_voxel;
  return v;
}

// A Volume as bytes through the pipe of io::RunIsolated, and back.
std::string Serialise(const Volume& v) {
  std::string out;
  out.reserve(v.values.size() * sizeof(float) + 256);
  io::PutArray(&out, std::vector<int>{v.dims.x(), v.dims.y(), v.dims.z()});
  io::PutArray(&out, std::vector<double>(v.lps_from_voxel.data(), v.lps_from_voxel.data() + 16));
  io::PutArray(&out, v.values);
  return out;
}

Volume Deserialise(const std::string& in) {
  Volume v;
  size_t at = 0;
  std::vector<int> dims;
  std::vector<double> m;
  io::TakeArray(in, &at, &dims);
  io::TakeArray(in, &at, &m);
  io::TakeArray(in, &at, &v.values);
  if (dims.size() != 3 || m.size() != 16) throw std::runtime_error("short");
  v.dims = {dims[0], dims[1], dims[2]};
  v.lps_from_voxel = Eigen::Map<const Eigen::Matrix4d>(m.data());
  if (static_cast<double>(v.dims.x()) * v.dims.y() * v.dims.z() !=
      static_cast<double>(v.values.size())) {
    throw std::runtime_error("short");
  }
  return v;
}

}  // namespace twin::sim::ct_detail
