// Shared by the fuzz targets (libFuzzer's LLVMFuzzerTestOneInput, or replay_main.cpp's replay of
// a corpus): the loaders take paths, so an input becomes a file in a scratch folder of this
// process; bad input may only leave by InputError, the one clear line the CLI prints. Any other
// exception escapes to std::terminate, which libFuzzer reports as a crash.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>

#include "pipeline/io/errors.hpp"

namespace twin::fuzz {

// A folder of this process under the temporary directory, removed at exit.
const std::filesystem::path& ScratchDir();

// Writes bytes to ScratchDir() / name (replacing it) and returns the path.
std::filesystem::path WriteInput(std::string_view bytes, const std::string& name);

inline std::string_view Bytes(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

// Runs f; InputError is the expected answer to a bad input and is swallowed (printed when the
// environment sets TWIN_FUZZ_VERBOSE, to see how far a seed gets).
template <class F>
void OnlyInputError(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    if (std::getenv("TWIN_FUZZ_VERBOSE")) std::fprintf(stderr, "InputError: %s\n", e.what());
  }
}

}  // namespace twin::fuzz
