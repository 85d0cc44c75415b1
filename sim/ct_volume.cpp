// The only file that includes VTK: reading CT volumes and extracting the bone isosurface.
#include "sim/ct_volume.hpp"

#include <vtkAlgorithm.h>
#include <vtkCellArray.h>
#include <vtkCommand.h>
#include <vtkDataArray.h>
#include <vtkExecutive.h>
#include <vtkFloatArray.h>
#include <vtkFlyingEdges3D.h>
#include <vtkImageData.h>
#include <vtkNIFTIImageHeader.h>
#include <vtkNIFTIImageReader.h>
#include <vtkNew.h>
#include <vtkNrrdReader.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataConnectivityFilter.h>
#include <vtkPolyDataNormals.h>
#include <vtkQuadricDecimation.h>
#include <vtkSmartPointer.h>
#include <vtkWindowedSincPolyDataFilter.h>
#include <zlib.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <sstream>

#include "fmt/format.h"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/text.hpp"

namespace twin::sim {
namespace {

using Clock = std::chrono::steady_clock;

// Collects VTK's error and warning messages instead of letting them print (library code does not
// print); the first error becomes the InputError's reason.
class VtkMessages : public vtkCommand {
 public:
  static VtkMessages* New() { return new VtkMessages; }
  void Execute(vtkObject*, unsigned long event, void* data) override {
    if (event == vtkCommand::ErrorEvent && error.empty() && data != nullptr) {
      error = static_cast<const char*>(data);
      while (!error.empty() && std::isspace(static_cast<unsigned char>(error.back()))) {
        error.pop_back();
      }
      // VTK prefixes "ERROR: In <source>, line N\n<class> (<address>): "; keep the reason.
      const size_t colon = error.rfind("): ");
      if (colon != std::string::npos) error = error.substr(colon + 3);
      std::replace(error.begin(), error.end(), '\n', ' ');
    }
  }
  void Watch(vtkAlgorithm* algorithm) {
    for (vtkObject* o :
         {static_cast<vtkObject*>(algorithm), static_cast<vtkObject*>(algorithm->GetExecutive())}) {
      o->AddObserver(vtkCommand::ErrorEvent, this);
      o->AddObserver(vtkCommand::WarningEvent, this);
    }
  }
  std::string error;
};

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

using text::Lower;
using text::Trim;

// A voxel volume in file order (x fastest), as floats after the header's rescaling.
struct Volume {
  Eigen::Vector3i dims{0, 0, 0};
  std::vector<float> values;
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();
};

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

// What a NRRD header gives and ReadNrrd checks the voxels against.
struct NrrdHeader {
  Eigen::Vector3i sizes{0, 0, 0};
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();
};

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

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

}  // namespace

void CtSurfaceOptions::Check() const {
  if (std::isinf(threshold)) throw InputError("CtSurfaceOptions.threshold must be finite or NaN");
  if (triangles < 4) throw InputError("CtSurfaceOptions.triangles must be at least 4");
  if (smoothing_iterations < 0) {
    throw InputError("CtSurfaceOptions.smoothing_iterations must be >= 0");
  }
  if (!(smoothing_passband > 0 && smoothing_passband < 2)) {
    throw InputError("CtSurfaceOptions.smoothing_passband must be in (0, 2)");
  }
}

double OtsuThreshold(const std::vector<float>& values) {
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  for (float v : values) {
    if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);
  }
  if (!(lo <= hi)) return std::numeric_limits<double>::quiet_NaN();
  if (lo == hi) return lo;
  constexpr int kBins = 256;
  const double width = (static_cast<double>(hi) - lo) / kBins;
  std::array<double, kBins> count{};
  for (float v : values) {
    if (std::isfinite(v)) ++count[std::min(kBins - 1, static_cast<int>((v - lo) / width))];
  }
  double total = 0, total_sum = 0;
  for (int b = 0; b < kBins; ++b) total += count[b], total_sum += count[b] * (b + 0.5);
  // Between-class variance of the split after bin k (bins 0..k below), in bin units.
  std::array<double, kBins - 1> between{};
  double n0 = 0, sum0 = 0;
  for (int k = 0; k < kBins - 1; ++k) {
    n0 += count[k], sum0 += count[k] * (k + 0.5);
    const double n1 = total - n0;
    if (n0 == 0 || n1 == 0) continue;
    const double d = sum0 / n0 - (total_sum - sum0) / n1;
    between[k] = n0 * n1 * d * d;
  }
  const int first =
      static_cast<int>(std::max_element(between.begin(), between.end()) - between.begin());
  int last = first;
  while (last + 1 < kBins - 1 && between[last + 1] == between[first]) ++last;
  // The split after bin k lies at the bin's upper edge; a tie's middle between its ends.
  return lo + width * (0.5 * (first + last) + 1);
}

CtSurface ExtractCtSurface(const std::filesystem::path& volume, const CtSurfaceOptions& o) {
  o.Check();
  const std::string name = volume.string();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(volume, ec)) {
    throw InputError(fmt::format("CT volume '{}' does not exist or is not a file", name));
  }
  const std::string ext = Lower(volume.filename().string());
  CtSurface out;
  const bool nifti = EndsWith(ext, ".nii") || EndsWith(ext, ".nii.gz");
  if (!nifti && !EndsWith(ext, ".nrrd") && !EndsWith(ext, ".nhdr")) {
    throw InputError(
        fmt::format("CT volume '{}': unknown format (need .nii, .nii.gz, .nrrd or .nhdr)", name));
  }
  auto t = Clock::now();
  // VTK 9.1's readers crash on some malformed files (fuzzing found NIfTI files that make
  // vtkNIFTIImageReader read through a null pointer), so after our header checks they run in a
  // child process, as assimp and PCL do. Time limit: 60 s and 10 s a MB of file (gzip holds up to
  // ~1000x).
  const double size_mb = static_cast<double>(std::filesystem::file_size(volume, ec)) / 1e6;
  const std::string what = fmt::format("cannot read CT volume '{}'", name);
  NrrdHeader nrrd;
  if (nifti) {
    CheckNifti(volume);
  } else {
    nrrd = CheckNrrd(volume);
  }
  Volume v;
  {  // the answer's bytes are freed once decoded, before the padded copy is made
    const std::string bytes = io::RunIsolated(
        [&] {
          vtkNew<VtkMessages> messages;
          return Serialise(nifti ? ReadNifti(volume, messages) : ReadNrrd(volume, nrrd, messages));
        },
        what, 60 + 10 * size_mb);
    try {
      v = Deserialise(bytes);
    } catch (const std::runtime_error&) {
      throw InputError(what + ": the reader's answer was cut short");
    }
  }
  vtkNew<VtkMessages> messages;  // for the filters below, which run here
  out.dims = v.dims;
  out.lps_from_voxel = v.lps_from_voxel;
  out.spacing_mm = v.lps_from_voxel.topLeftCorner<3, 3>().colwise().norm().transpose();
  out.stage_seconds.emplace_back("read", Seconds(t));

  // Threshold: VTK 9.1 has no Otsu filter (ITK has), so it is computed here over a histogram.
  t = Clock::now();
  float lo = std::numeric_limits<float>::infinity();
  for (float x : v.values) {
    if (!std::isfinite(x)) {
      throw InputError(fmt::format("CT volume '{}' has NaN or infinite voxels", name));
    }
    lo = std::min(lo, x);
  }
  out.otsu = std::isnan(o.threshold);
  out.threshold = out.otsu ? OtsuThreshold(v.values) : o.threshold;
  const auto above = static_cast<size_t>(
      std::count_if(v.values.begin(), v.values.end(), [&](float x) { return x > out.threshold; }));
  if (above == 0 || above == v.values.size()) {
    throw InputError(fmt::format("CT volume '{}': threshold {} leaves {} voxels above it", name,
                                 out.threshold, above == 0 ? "no" : "all"));
  }
  // Pad with a layer of background so that the surface closes where bone meets the volume's edge.
  const Eigen::Vector3i p = v.dims + Eigen::Vector3i::Constant(2);
  const float background = lo;  // below the threshold: some voxel is not above it
  vtkNew<vtkFloatArray> scalars;
  scalars->SetNumberOfTuples(static_cast<vtkIdType>(p.x()) * p.y() * p.z());
  float* dst = scalars->GetPointer(0);
  std::fill(dst, dst + scalars->GetNumberOfTuples(), background);
  for (int k = 0; k < v.dims.z(); ++k) {
    for (int j = 0; j < v.dims.y(); ++j) {
      std::copy_n(v.values.data() + (static_cast<size_t>(k) * v.dims.y() + j) * v.dims.x(),
                  v.dims.x(), dst + (static_cast<size_t>(k + 1) * p.y() + j + 1) * p.x() + 1);
    }
  }
  std::vector<float>().swap(v.values);
  vtkNew<vtkImageData> image;
  image->SetDimensions(p.x(), p.y(), p.z());
  image->SetOrigin(-1, -1, -1);  // points come out as file voxel indices
  image->SetSpacing(1, 1, 1);
  image->GetPointData()->SetScalars(scalars);
  out.stage_seconds.emplace_back("threshold", Seconds(t));

  t = Clock::now();
  vtkNew<vtkFlyingEdges3D> iso;
  iso->SetInputData(image);
  iso->SetValue(0, out.threshold);
  iso->ComputeNormalsOff();
  iso->ComputeGradientsOff();
  iso->ComputeScalarsOff();
  iso->InterpolateAttributesOff();
  Run(iso, messages, volume, "isosurface");
  vtkSmartPointer<vtkPolyData> mesh = iso->GetOutput();
  out.isosurface_triangles = static_cast<size_t>(mesh->GetNumberOfPolys());
  if (out.isosurface_triangles == 0) {
    throw InputError(
        fmt::format("CT volume '{}': no isosurface at threshold {}", name, out.threshold));
  }
  out.stage_seconds.emplace_back("isosurface", Seconds(t));

  t = Clock::now();
  vtkNew<vtkPolyDataConnectivityFilter> largest;
  largest->SetInputData(mesh);
  largest->SetExtractionModeToLargestRegion();
  Run(largest, messages, volume, "connectivity");
  out.components = static_cast<size_t>(largest->GetNumberOfExtractedRegions());
  mesh = largest->GetOutput();
  iso->GetOutput()->Initialize();  // free the full isosurface early
  out.stage_seconds.emplace_back("connectivity", Seconds(t));

  // Into LPS before decimation and smoothing, so both work on true (possibly anisotropic) mm;
  // compacted too: the connectivity filter keeps every input point, used or not.
  t = Clock::now();
  {
    vtkPoints* in = mesh->GetPoints();
    vtkCellArray* polys = mesh->GetPolys();
    std::vector<vtkIdType> remap(static_cast<size_t>(in->GetNumberOfPoints()), -1);
    vtkNew<vtkPoints> lps;
    lps->SetDataTypeToFloat();
    vtkNew<vtkCellArray> faces;
    faces->AllocateExact(polys->GetNumberOfCells(), 3 * polys->GetNumberOfCells());
    const Eigen::Matrix4d& m = v.lps_from_voxel;
    vtkIdType count = 0;
    const vtkIdType* ids = nullptr;
    for (polys->InitTraversal(); polys->GetNextCell(count, ids) != 0;) {
      vtkIdType f[3];
      for (vtkIdType k = 0; k < count && k < 3; ++k) {
        vtkIdType& r = remap[static_cast<size_t>(ids[k])];
        if (r < 0) {
          double q[3];
          in->GetPoint(ids[k], q);
          const Eigen::Vector3d p_lps =
              m.topLeftCorner<3, 3>() * Eigen::Vector3d(q[0], q[1], q[2]) +
              m.topRightCorner<3, 1>();
          r = lps->InsertNextPoint(p_lps.data());
        }
        f[k] = r;
      }
      if (count == 3) faces->InsertNextCell(3, f);  // flying edges makes triangles only
    }
    auto compact = vtkSmartPointer<vtkPolyData>::New();
    compact->SetPoints(lps);
    compact->SetPolys(faces);
    mesh = compact;
  }
  out.stage_seconds.emplace_back("transform", Seconds(t));

  // Smoothing before decimation: measured on three strains decimated to 100k triangles, it keeps
  // the landmarks closer (p90 0.104 vs 0.130 mm) and the decimated sphere truer (1000 triangles:
  // rms 0.007 vs 0.010 mm) for 0.06 s more; quadric decimation then places vertices on the smooth
  // surface instead of on the voxel staircase.
  t = Clock::now();
  if (o.smoothing_iterations > 0) {
    vtkNew<vtkWindowedSincPolyDataFilter> smooth;
    smooth->SetInputData(mesh);
    smooth->SetNumberOfIterations(o.smoothing_iterations);
    smooth->SetPassBand(o.smoothing_passband);
    smooth->NormalizeCoordinatesOn();  // numerically stable Chebyshev filtering
    smooth->BoundarySmoothingOff();
    smooth->FeatureEdgeSmoothingOff();
    smooth->NonManifoldSmoothingOn();
    Run(smooth, messages, volume, "smoothing");
    mesh = smooth->GetOutput();
  }
  out.stage_seconds.emplace_back("smooth", Seconds(t));

  // Quadric decimation reaches the budget but does not preserve topology: a decimated skull has
  // some boundary and non-manifold edges (reported in `topology`). vtkDecimatePro with
  // PreserveTopology stalls above the budget and still leaves non-manifold edges.
  t = Clock::now();
  if (mesh->GetNumberOfPolys() > o.triangles) {
    vtkNew<vtkQuadricDecimation> decimate;
    decimate->SetInputData(mesh);
    decimate->SetTargetReduction(1.0 - static_cast<double>(o.triangles) /
                                           static_cast<double>(mesh->GetNumberOfPolys()));
    decimate->VolumePreservationOn();
    Run(decimate, messages, volume, "decimation");
    mesh = decimate->GetOutput();
  }
  out.stage_seconds.emplace_back("decimate", Seconds(t));

  t = Clock::now();
  vtkNew<vtkPolyDataNormals> normals;
  normals->SetInputData(mesh);
  normals->ComputePointNormalsOn();
  normals->ComputeCellNormalsOff();
  normals->SplittingOff();  // splitting would duplicate vertices and open the surface
  normals->ConsistencyOn();
  normals->AutoOrientNormalsOff();  // oriented below by the enclosed volume's sign
  normals->NonManifoldTraversalOn();
  Run(normals, messages, volume, "normals");
  mesh = normals->GetOutput();
  out.stage_seconds.emplace_back("normals", Seconds(t));

  t = Clock::now();
  TriangleMesh& tm = out.mesh;
  vtkPoints* points = mesh->GetPoints();
  vtkDataArray* n = mesh->GetPointData()->GetNormals();
  tm.vertices_mm.resize(static_cast<size_t>(points->GetNumberOfPoints()));
  tm.normals.resize(tm.vertices_mm.size());
  for (vtkIdType i = 0; i < points->GetNumberOfPoints(); ++i) {
    double q[3];
    points->GetPoint(i, q);
    tm.vertices_mm[i] = Eigen::Vector3d(q[0], q[1], q[2]).cast<float>();
    n->GetTuple(i, q);
    tm.normals[i] = Eigen::Vector3d(q[0], q[1], q[2]).cast<float>();
  }
  vtkCellArray* polys = mesh->GetPolys();
  tm.faces.reserve(static_cast<size_t>(polys->GetNumberOfCells()));
  vtkIdType count = 0;
  const vtkIdType* ids = nullptr;
  double volume6 = 0;  // six times the signed enclosed volume
  for (polys->InitTraversal(); polys->GetNextCell(count, ids) != 0;) {
    if (count != 3) continue;  // every cell of these filters is a triangle
    const Eigen::Vector3i f(static_cast<int>(ids[0]), static_cast<int>(ids[1]),
                            static_cast<int>(ids[2]));
    tm.faces.push_back(f);
    volume6 += tm.vertices_mm[f[0]].cast<double>().dot(
        tm.vertices_mm[f[1]].cast<double>().cross(tm.vertices_mm[f[2]].cast<double>()));
  }
  // The faces are consistent; a negative volume means they all face inwards (the voxel-to-LPS
  // transform can be a reflection, and isosurface winding depends on it).
  if (volume6 < 0) {
    for (Eigen::Vector3i& f : tm.faces) std::swap(f[1], f[2]);
    for (Eigen::Vector3f& nv : tm.normals) nv = -nv;
  }
  ValidateMesh(&tm, name);
  out.topology = InspectTopology(tm);
  out.stage_seconds.emplace_back("convert", Seconds(t));
  return out;
}

}  // namespace twin::sim
