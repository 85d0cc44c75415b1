// The scene YAML loader with --set overrides: the input is the scene text; its leading lines
// "#set key.path=value" (YAML comments) are also given as overrides, as `--set` would. Inputs
// that name a skull are skipped: a specimen is generated (procedural, CT, mesh: seconds to
// minutes within the loader's ranges, e.g. grid 2048), which is no parser work; the specimen
// loaders have their own targets (mesh, volume, landmarks) and tests.
#include <sstream>

#include "sim/scene.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(twin::fuzz::Bytes(data, size));
  if (text.find("skull") != std::string::npos) return 0;
  std::vector<std::string> overrides;
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line) && line.rfind("#set ", 0) == 0;)
    overrides.push_back(line.substr(5));
  twin::fuzz::OnlyInputError([&] { twin::sim::ParseSceneHead(text, "fuzz.yaml", overrides); });
  twin::fuzz::OnlyInputError(
      [&] { twin::sim::ParseScene(text, "fuzz.yaml", twin::fuzz::ScratchDir(), overrides); });
  return 0;
}
