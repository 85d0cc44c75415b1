// ROS 2's MCAP as `reconstruct --bag` reads it (tests/fuzz/fuzz_bag.hpp).
#include "tests/fuzz/fuzz_bag.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  twin::fuzz::FuzzBag(data, size, "input.mcap");
  return 0;
}
