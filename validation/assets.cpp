#include "validation/assets.hpp"

namespace twin::validation {

std::filesystem::path DefaultAsset(const std::filesystem::path& relative) {
  std::error_code ec;
  if (std::filesystem::exists(relative, ec)) return relative;
  const std::filesystem::path in_source = std::filesystem::path(TWIN_SOURCE_ROOT) / relative;
  if (std::filesystem::exists(in_source, ec)) return in_source;
  return relative;
}

}  // namespace twin::validation
