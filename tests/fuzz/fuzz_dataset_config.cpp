// The dataset file reader (`dataset --config`): the input is the YAML file. Beside it are a base
// scene (the built-in default scene, which has a skull) and a CT folder with strains A and B
// (empty files: the reader only checks that they are there), so that inputs get past the paths.
#include "sim/dataset.hpp"
#include "sim/scene.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const bool files = [] {
    twin::fuzz::WriteInput(twin::sim::DefaultSceneText(), "base.yaml");
    std::filesystem::create_directories(twin::fuzz::ScratchDir() / "strains");
    for (const char* f : {"A.nii.gz", "A.mrk.json", "B.nii.gz", "B.mrk.json"})
      twin::fuzz::WriteInput("", std::string("strains/") + f);
    return true;
  }();
  (void)files;
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data, size), "dataset.yaml");
  twin::fuzz::OnlyInputError([&] { twin::sim::LoadDatasetConfig(path); });
  return 0;
}
