// Extracting the bone isosurface of a CT volume that ct_readers.cpp reads (voxel indices to LPS,
// mm); with the readers (ct_readers.cpp, ct_readers.hpp), the only code that includes VTK.
#include "sim/ct_volume.hpp"

#include <vtkCellArray.h>
#include <vtkDataArray.h>
#include <vtkFloatArray.h>
#include <vtkFlyingEdges3D.h>
#include <vtkImageData.h>
#include <vtkNew.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkPolyDataConnectivityFilter.h>
#include <vtkPolyDataNormals.h>
#include <vtkQuadricDecimation.h>
#include <vtkSmartPointer.h>
#include <vtkWindowedSincPolyDataFilter.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "sim/ct_readers.hpp"
#include "sim/text.hpp"

namespace twin::sim {
namespace {

using Clock = std::chrono::steady_clock;
using ct_detail::CheckNifti;
using ct_detail::CheckNrrd;
using ct_detail::Deserialise;
using ct_detail::NrrdHeader;
using ct_detail::ReadNifti;
using ct_detail::ReadNrrd;
using ct_detail::Run;
using ct_detail::Serialise;
using ct_detail::Volume;
using ct_detail::VtkMessages;
using text::Lower;

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

// VTK 9.1's readers crash on some malformed files (fuzzing found NIfTI files that make
// vtkNIFTIImageReader read through a null pointer), so after our header checks they run in a
// child process, as assimp and PCL do. Time limit: 60 s and 10 s a MB of file (gzip holds up to
// ~1000x).
Volume ReadIsolated(const std::filesystem::path& volume, bool nifti) {
  std::error_code ec;
  const double size_mb = static_cast<double>(std::filesystem::file_size(volume, ec)) / 1e6;
  const std::string what = fmt::format("cannot read CT volume '{}'", volume.string());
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
  return v;
}

// Threshold: VTK 9.1 has no Otsu filter (ITK has), so it is computed here over a histogram.
// Sets out->otsu and out->threshold; returns the lowest voxel.
float ChooseThreshold(const Volume& v, const CtSurfaceOptions& o, const std::string& name,
                      CtSurface* out) {
  float lo = std::numeric_limits<float>::infinity();
  for (float x : v.values) {
    if (!std::isfinite(x)) {
      throw InputError(fmt::format("CT volume '{}' has NaN or infinite voxels", name));
    }
    lo = std::min(lo, x);
  }
  out->otsu = std::isnan(o.threshold);
  out->threshold = out->otsu ? OtsuThreshold(v.values) : o.threshold;
  const auto above = static_cast<size_t>(
      std::count_if(v.values.begin(), v.values.end(), [&](float x) { return x > out->threshold; }));
  if (above == 0 || above == v.values.size()) {
    throw InputError(fmt::format("CT volume '{}': threshold {} leaves {} voxels above it", name,
                                 out->threshold, above == 0 ? "no" : "all"));
  }
  return lo;
}

// Pad with a layer of background so that the surface closes where bone meets the volume's edge.
// The volume's values move into the image (v->values is left empty).
vtkSmartPointer<vtkImageData> PaddedImage(Volume* v, float background) {
  const Eigen::Vector3i p = v->dims + Eigen::Vector3i::Constant(2);
  vtkNew<vtkFloatArray> scalars;
  scalars->SetNumberOfTuples(static_cast<vtkIdType>(p.x()) * p.y() * p.z());
  float* dst = scalars->GetPointer(0);
  std::fill(dst, dst + scalars->GetNumberOfTuples(), background);
  for (int k = 0; k < v->dims.z(); ++k) {
    for (int j = 0; j < v->dims.y(); ++j) {
      std::copy_n(v->values.data() + (static_cast<size_t>(k) * v->dims.y() + j) * v->dims.x(),
                  v->dims.x(), dst + (static_cast<size_t>(k + 1) * p.y() + j + 1) * p.x() + 1);
    }
  }
  std::vector<float>().swap(v->values);
  vtkNew<vtkImageData> image;
  image->SetDimensions(p.x(), p.y(), p.z());
  image->SetOrigin(-1, -1, -1);  // points come out as file voxel indices
  image->SetSpacing(1, 1, 1);
  image->GetPointData()->SetScalars(scalars);
  return image;
}

vtkSmartPointer<vtkPolyData> Isosurface(vtkImageData* image, const std::filesystem::path& volume,
                                        VtkMessages* messages, CtSurface* out) {
  vtkNew<vtkFlyingEdges3D> iso;
  iso->SetInputData(image);
  iso->SetValue(0, out->threshold);
  iso->ComputeNormalsOff();
  iso->ComputeGradientsOff();
  iso->ComputeScalarsOff();
  iso->InterpolateAttributesOff();
  Run(iso, messages, volume, "isosurface");
  vtkSmartPointer<vtkPolyData> mesh = iso->GetOutput();
  out->isosurface_triangles = static_cast<size_t>(mesh->GetNumberOfPolys());
  if (out->isosurface_triangles == 0) {
    throw InputError(fmt::format("CT volume '{}': no isosurface at threshold {}", volume.string(),
                                 out->threshold));
  }
  return mesh;
}

// The largest connected component of `full`, which is emptied afterwards.
vtkSmartPointer<vtkPolyData> LargestComponent(vtkPolyData* full,
                                              const std::filesystem::path& volume,
                                              VtkMessages* messages, CtSurface* out) {
  vtkNew<vtkPolyDataConnectivityFilter> largest;
  largest->SetInputData(full);
  largest->SetExtractionModeToLargestRegion();
  Run(largest, messages, volume, "connectivity");
  out->components = static_cast<size_t>(largest->GetNumberOfExtractedRegions());
  vtkSmartPointer<vtkPolyData> mesh = largest->GetOutput();
  full->Initialize();  // free the full isosurface early
  return mesh;
}

// The mesh's points through `m` (voxel index to LPS), keeping only the points its triangles use.
vtkSmartPointer<vtkPolyData> ToLps(vtkPolyData* mesh, const Eigen::Matrix4d& m) {
  vtkPoints* in = mesh->GetPoints();
  vtkCellArray* polys = mesh->GetPolys();
  std::vector<vtkIdType> remap(static_cast<size_t>(in->GetNumberOfPoints()), -1);
  vtkNew<vtkPoints> lps;
  lps->SetDataTypeToFloat();
  vtkNew<vtkCellArray> faces;
  faces->AllocateExact(polys->GetNumberOfCells(), 3 * polys->GetNumberOfCells());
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
            m.topLeftCorner<3, 3>() * Eigen::Vector3d(q[0], q[1], q[2]) + m.topRightCorner<3, 1>();
        r = lps->InsertNextPoint(p_lps.data());
      }
      f[k] = r;
    }
    if (count == 3) faces->InsertNextCell(3, f);  // flying edges makes triangles only
  }
  auto compact = vtkSmartPointer<vtkPolyData>::New();
  compact->SetPoints(lps);
  compact->SetPolys(faces);
  return compact;
}

void Smooth(const CtSurfaceOptions& o, const std::filesystem::path& volume, VtkMessages* messages,
            vtkSmartPointer<vtkPolyData>* mesh) {
  if (o.smoothing_iterations > 0) {
    vtkNew<vtkWindowedSincPolyDataFilter> smooth;
    smooth->SetInputData(*mesh);
    smooth->SetNumberOfIterations(o.smoothing_iterations);
    smooth->SetPassBand(o.smoothing_passband);
    smooth->NormalizeCoordinatesOn();  // numerically stable Chebyshev filtering
    smooth->BoundarySmoothingOff();
    smooth->FeatureEdgeSmoothingOff();
    smooth->NonManifoldSmoothingOn();
    Run(smooth, messages, volume, "smoothing");
    *mesh = smooth->GetOutput();
  }
}

// Quadric decimation reaches the budget but does not preserve topology: a decimated skull has
// some boundary and non-manifold edges (reported in `topology`). vtkDecimatePro with
// PreserveTopology stalls above the budget and still leaves non-manifold edges.
void Decimate(const CtSurfaceOptions& o, const std::filesystem::path& volume, VtkMessages* messages,
              vtkSmartPointer<vtkPolyData>* mesh) {
  if ((*mesh)->GetNumberOfPolys() > o.triangles) {
    vtkNew<vtkQuadricDecimation> decimate;
    decimate->SetInputData(*mesh);
    decimate->SetTargetReduction(1.0 - static_cast<double>(o.triangles) /
                                           static_cast<double>((*mesh)->GetNumberOfPolys()));
    decimate->VolumePreservationOn();
    Run(decimate, messages, volume, "decimation");
    *mesh = decimate->GetOutput();
  }
}

vtkSmartPointer<vtkPolyData> PointNormals(vtkPolyData* mesh, const std::filesystem::path& volume,
                                          VtkMessages* messages) {
  vtkNew<vtkPolyDataNormals> normals;
  normals->SetInputData(mesh);
  normals->ComputePointNormalsOn();
  normals->ComputeCellNormalsOff();
  normals->SplittingOff();  // splitting would duplicate vertices and open the surface
  normals->ConsistencyOn();
  normals->AutoOrientNormalsOff();  // oriented below by the enclosed volume's sign
  normals->NonManifoldTraversalOn();
  Run(normals, messages, volume, "normals");
  return normals->GetOutput();
}

// The VTK mesh as out->mesh, faces turned outwards, validated; and its topology.
void Convert(vtkPolyData* mesh, const std::string& name, CtSurface* out) {
  TriangleMesh& tm = out->mesh;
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
  out->topology = InspectTopology(tm);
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
  Volume v = ReadIsolated(volume, nifti);
  vtkNew<VtkMessages> messages;  // for the filters below, which run here
  out.dims = v.dims;
  out.lps_from_voxel = v.lps_from_voxel;
  out.spacing_mm = v.lps_from_voxel.topLeftCorner<3, 3>().colwise().norm().transpose();
  out.stage_seconds.emplace_back("read", Seconds(t));

  t = Clock::now();
  // The background is below the threshold: some voxel is not above it.
  const float background = ChooseThreshold(v, o, name, &out);
  const vtkSmartPointer<vtkImageData> image = PaddedImage(&v, background);
  out.stage_seconds.emplace_back("threshold", Seconds(t));

  t = Clock::now();
  vtkSmartPointer<vtkPolyData> mesh = Isosurface(image, volume, messages, &out);
  out.stage_seconds.emplace_back("isosurface", Seconds(t));

  t = Clock::now();
  mesh = LargestComponent(mesh, volume, messages, &out);
  out.stage_seconds.emplace_back("connectivity", Seconds(t));

  // Into LPS before decimation and smoothing, so both work on true (possibly anisotropic) mm;
  // compacted too: the connectivity filter keeps every input point, used or not.
  t = Clock::now();
  mesh = ToLps(mesh, v.lps_from_voxel);
  out.stage_seconds.emplace_back("transform", Seconds(t));

  // Smoothing before decimation: measured on three strains decimated to 100k triangles, it keeps
  // the landmarks closer (p90 0.104 vs 0.130 mm) and the decimated sphere truer (1000 triangles:
  // rms 0.007 vs 0.010 mm) for 0.06 s more; quadric decimation then places vertices on the smooth
  // surface instead of on the voxel staircase.
  t = Clock::now();
  Smooth(o, volume, messages, &mesh);
  out.stage_seconds.emplace_back("smooth", Seconds(t));

  t = Clock::now();
  Decimate(o, volume, messages, &mesh);
  out.stage_seconds.emplace_back("decimate", Seconds(t));

  t = Clock::now();
  mesh = PointNormals(mesh, volume, messages);
  out.stage_seconds.emplace_back("normals", Seconds(t));

  t = Clock::now();
  Convert(mesh, name, &out);
  out.stage_seconds.emplace_back("convert", Seconds(t));
  return out;
}

}  // namespace twin::sim
