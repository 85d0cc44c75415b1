// The point-cloud input of `register`: the input is a PLY file, read and prepared as the model
// cloud is (the pipeline's checks: too few points, non-finite points, labels).
#include "pipeline/registration/register.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data, size), "cloud.ply");
  twin::fuzz::OnlyInputError([&] {
    const twin::io::ColoredCloud cloud = twin::pipeline::ReadPly(path);
    twin::pipeline::PreparedModel model(cloud, twin::pipeline::RegistrationOptions{});
  });
  return 0;
}
