// The mesh loader (assimp) and its checks, as a scene's `mesh:` object reads a file: the first
// byte picks the file's extension, the rest is the file.
#include "sim/mesh.hpp"
#include "tests/fuzz/fuzz_support.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const char* const kExtensions[] = {"ply", "stl", "obj", "gltf", "glb", "off"};
  if (size < 1) return 0;
  const std::string name = std::string("mesh.") + kExtensions[data[0] % 6];
  const auto path = twin::fuzz::WriteInput(twin::fuzz::Bytes(data + 1, size - 1), name);
  twin::fuzz::OnlyInputError([&] {
    twin::sim::TriangleMesh mesh = twin::sim::LoadMesh(path, 1.0);
    twin::sim::ValidateMesh(&mesh, name);
    twin::sim::InspectTopology(mesh);
  });
  return 0;
}
