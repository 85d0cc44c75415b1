// The sweep file reader (`sweep --config`): the input is the YAML file.
#include "tests/fuzz/fuzz_support.hpp"
#include "validation/sweep/sweep.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data, size), "sweep.yaml");
  twin::fuzz::OnlyInputError([&] { twin::validation::sweep::LoadSweepConfig(path); });
  return 0;
}
