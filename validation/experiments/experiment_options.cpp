#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "validation/experiments/experiments.hpp"

namespace twin::validation {

void ExperimentOptions::Check() const {
  sgbm.Check();
  if (captures < 2)
    throw InputError(fmt::format("ExperimentOptions.captures must be >= 2, got {}", captures));
  if (out_dir.empty()) throw InputError("ExperimentOptions.out_dir is empty");
}

void CheckExperimentFolder(const std::filesystem::path& out_dir, bool overwrite) {
  if (!overwrite && std::filesystem::exists(out_dir / "result.json"))
    throw InputError(
        fmt::format("'{}' holds an experiment's results (result.json): --overwrite replaces them",
                    out_dir.string()));
}

void ClearExperimentFolder(const std::filesystem::path& out_dir) {
  if (!std::filesystem::exists(out_dir / "result.json")) return;
  for (const auto& e : std::filesystem::directory_iterator(out_dir)) {
    std::error_code ec;
    std::filesystem::remove_all(e.path(), ec);
    if (ec)
      throw InputError(
          fmt::format("cannot remove '{}' for --overwrite: {}", e.path().string(), ec.message()));
  }
}

void WriteExperimentResult(const nlohmann::json& result, const std::filesystem::path& json,
                           const std::filesystem::path& out_dir) {
  io::WriteJsonAtomic(json, result);
  io::WriteJsonAtomic(out_dir / "result.json", result);
}

}  // namespace twin::validation
