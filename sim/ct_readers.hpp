// Internal to the CT volume code, not a public header (not installed): what the readers
// (ct_readers.cpp: NIfTI-1 and NRRD headers checked, then read by VTK) share with the isosurface
// (ct_volume.cpp). A Volume is in file order; lps_from_voxel maps voxel indices to LPS, mm.
#pragma once

#include <vtkAlgorithm.h>
#include <vtkCommand.h>
#include <vtkExecutive.h>

#include <Eigen/Core>
#include <algorithm>
#include <cctype>
#include <filesystem>
#include <string>
#include <vector>

namespace twin::sim::ct_detail {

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
         const char* stage);

// A voxel volume in file order (x fastest), as floats after the header's rescaling.
struct Volume {
  Eigen::Vector3i dims{0, 0, 0};
  std::vector<float> values;
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();
};

// What a NRRD header gives and ReadNrrd checks the voxels against.
struct NrrdHeader {
  Eigen::Vector3i sizes{0, 0, 0};
  Eigen::Matrix4d lps_from_voxel = Eigen::Matrix4d::Identity();
};

// Checks a NIfTI file's header in this process, before VTK reads it; InputError when it fails.
void CheckNifti(const std::filesystem::path& file);
// After CheckNifti: VTK reads the file (in the reader child).
Volume ReadNifti(const std::filesystem::path& file, VtkMessages* messages);
// Checks a NRRD file's header in this process, before VTK reads it, and returns its geometry.
NrrdHeader CheckNrrd(const std::filesystem::path& file);
// After CheckNrrd: VTK reads the voxels (in the reader child).
Volume ReadNrrd(const std::filesystem::path& file, const NrrdHeader& header, VtkMessages* messages);

// A Volume as bytes through the pipe of io::RunIsolated, and back (std::runtime_error when short).
std::string Serialise(const Volume& v);
Volume Deserialise(const std::string& in);

}  // namespace twin::sim::ct_detail
