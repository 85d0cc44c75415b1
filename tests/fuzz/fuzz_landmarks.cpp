// The landmark files (Slicer .mrk.json and .fcsv, plain .csv): the first byte picks the format
// (and, for CSV, whether the name states the space), the rest is the file.
#include "sim/landmarks.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const char* const kNames[] = {"points.mrk.json", "points.fcsv", "points.csv",
                                       "points_LPS.csv"};
  if (size < 1) return 0;
  const std::string name = kNames[data[0] % 4];
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data + 1, size - 1), name);
  twin::fuzz::OnlyInputError([&] { twin::sim::ReadLandmarks(path); });
  return 0;
}
