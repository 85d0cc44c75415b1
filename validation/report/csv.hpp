// CSV tables of the reports (one header row, already formatted cells; RFC 4180 quoting), written
// atomically.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

namespace twin::validation::report {

void WriteCsv(const std::filesystem::path& path, const std::vector<std::string>& header,
              const std::vector<std::vector<std::string>>& rows);

}  // namespace twin::validation::report
