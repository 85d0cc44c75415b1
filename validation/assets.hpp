// The project's own files that commands use by default (trained models, the stereo pair and the
// photograph of the benchmarks), found from any working folder.
#pragma once

#include <filesystem>

namespace twin::validation {

// `relative` (a path under the repository, e.g. "assets/locate/model.pt") as it is when it
// exists from the working folder, else under the source tree this program was built from when
// it exists there, else as it is (so that the error that follows names it).
std::filesystem::path DefaultAsset(const std::filesystem::path& relative);

}  // namespace twin::validation
