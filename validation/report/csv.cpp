#include "validation/report/csv.hpp"

#include "pipeline/io/files.hpp"

namespace twin::validation::report {

void WriteCsv(const std::filesystem::path& path, const std::vector<std::string>& header,
              const std::vector<std::vector<std::string>>& rows) {
  std::string out;
  auto add = [&](const std::vector<std::string>& cells) {
    for (size_t i = 0; i < cells.size(); ++i) out += (i ? "," : "") + cells[i];
    out += "\n";
  };
  add(header);
  for (const auto& r : rows) add(r);
  io::WriteFileAtomic(path, out);
}

}  // namespace twin::validation::report
