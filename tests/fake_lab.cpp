// A stand-in for a lab's own programs in the CI runner's tests: each mode is a bug that a real
// pipeline might have. Usage: twin_fake_lab shift-labels IN.png OUT.png | negate IN.tiff OUT.tiff
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: twin_fake_lab shift-labels|negate IN OUT\n");
    return 2;
  }
  const std::string mode = argv[1];
  cv::Mat m = cv::imread(argv[2], cv::IMREAD_UNCHANGED);
  if (m.empty()) {
    std::fprintf(stderr, "twin_fake_lab: cannot read %s\n", argv[2]);
    return 2;
  }
  if (mode == "shift-labels") {
    cv::Mat out = m + 1;  // every class id one too high
    out.setTo(0, m == 6);
    return cv::imwrite(argv[3], out) ? 0 : 1;
  }
  if (mode == "negate") return cv::imwrite(argv[3], -m) ? 0 : 1;
  std::fprintf(stderr, "twin_fake_lab: unknown mode %s\n", mode.c_str());
  return 2;
}
