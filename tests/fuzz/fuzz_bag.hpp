// A bag as `reconstruct --bag` reads it, for fuzz_bag_mcap and fuzz_bag_ros1: the input is a
// file of that format, read whole (every topic decoded), then its stereo pairs and their
// camera_info calibration taken as the pipeline takes them.
#pragma once

#include "pipeline/bag/bag.hpp"
#include "pipeline/bag/stereo_bag.hpp"
#include "tests/fuzz/fuzz_support.hpp"

namespace twin::fuzz {

inline void FuzzBag(const uint8_t* data, size_t size, const char* name) {
  const auto path = WriteInput(Bytes(data, size), name);
  OnlyInputError([&] { bag::ReadBag(path); });
  OnlyInputError([&] {
    const bag::StereoBag s =
        bag::ReadStereoBag(path, "/stereo/left/image_raw", "/stereo/right/image_raw", 1000000);
    if (!s.left_info.empty() && !s.right_info.empty())
      bag::PinholeFromCameraInfo(s.left_info[0], s.right_info[0], "fuzz");
  });
}

}  // namespace twin::fuzz
