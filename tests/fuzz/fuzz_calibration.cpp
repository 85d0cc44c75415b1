// The calibration file reader: the input is a calibration file (OpenCV FileStorage YAML), read as
// `reconstruct --calib` reads it.
#include "pipeline/calibration/calibration_io.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data, size), "calib.yaml");
  twin::fuzz::OnlyInputError([&] {
    if (twin::pipeline::CalibrationKind(path) == "linear")
      twin::pipeline::ReadLinearModel(path);
    else
      twin::pipeline::ReadPinholeStereo(path);
  });
  return 0;
}
