// The image-pair input of `disparity` (and `reconstruct`, which reads pairs the same way): byte 0
// picks the format, bytes 1-2 the left file's length (little-endian), then the left file and the
// right file. The pair is read, checked and matched by SGBM, as the command does.
#include <algorithm>

#include "tests/fuzz/fuzz_support.hpp"
#include "validation/stereo/stereo_files.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const char* const kExtensions[] = {"png", "jpg", "tif", "bmp"};
  if (size < 3) return 0;
  const std::string ext = kExtensions[data[0] % 4];
  const size_t left = std::min<size_t>(size - 3, data[1] | (size_t{data[2]} << 8));
  twin::validation::DisparityArgs a;
  a.left = twin::fuzz::WriteInput(twin::fuzz::Bytes(data + 3, left), "left." + ext);
  a.right =
      twin::fuzz::WriteInput(twin::fuzz::Bytes(data + 3 + left, size - 3 - left), "right." + ext);
  a.out = twin::fuzz::ScratchDir() / "disparity.tiff";
  a.sgbm.num_disparities = 16;  // small images: the range must not dominate the run time
  a.threads = 1;
  twin::fuzz::OnlyInputError([&] { twin::validation::RunDisparity(a, [](const std::string&) {}); });
  return 0;
}
