// A bag as `reconstruct --bag` reads it: the input is a .bag file, read whole (every topic
// decoded), then its stereo pairs and their camera_info calibration taken as the pipeline takes
// them.
#include "pipeline/bag/bag.hpp"
#include "pipeline/bag/stereo_bag.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data, size), "input.bag");
  twin::fuzz::OnlyInputError([&] { twin::bag::ReadBag(path); });
  twin::fuzz::OnlyInputError([&] {
    const twin::bag::StereoBag s = twin::bag::ReadStereoBag(path, "/stereo/left/image_raw",
                                                            "/stereo/right/image_raw", 1000000);
    if (!s.left_info.empty() && !s.right_info.empty())
      twin::bag::PinholeFromCameraInfo(s.left_info[0], s.right_info[0], "fuzz");
  });
  return 0;
}
