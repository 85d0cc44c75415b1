// The CT volume loaders (VTK's NIfTI and NRRD readers, and the header checks around them) and the
// bone isosurface, as `skull --ct` reads a volume: the first byte picks the extension.
#include "sim/ct_volume.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const char* const kExtensions[] = {"nii", "nrrd"};
  if (size < 1) return 0;
  const std::string name = std::string("volume.") + kExtensions[data[0] % 2];
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data + 1, size - 1), name);
  twin::fuzz::OnlyInputError([&] {
    twin::sim::CtSurfaceOptions o;
    o.smoothing_iterations = 0;  // the readers are under test, not the smoothing
    twin::sim::ExtractCtSurface(path, o);
  });
  return 0;
}
