#include "validation/report/csv.hpp"

#include "pipeline/io/files.hpp"

namespace twin::validation::report {

void WriteCsv(const std::filesystem::path& path, const std::vector<std::string>& header,
              const std::vector<std::vector<std::string>>& rows) {
  std::string out;
  // RFC 4180: a cell with a comma, quote or line break is quoted, its quotes doubled.
  auto cell = [](const std::string& c) {
    if (c.find_first_of(",\"\r\n") == std::string::npos) return c;
    std::string q(1, '"');
    for (char ch : c) {
      if (ch == '"') q.push_back('"');
      q.push_back(ch);
    }
    q.push_back('"');
    return q;
  };
  auto add = [&](const std::vector<std::string>& cells) {
    for (size_t i = 0; i < cells.size(); ++i) {
      if (i) out.push_back(',');
      out += cell(cells[i]);
    }
    out += "\n";
  };
  add(header);
  for (const auto& r : rows) add(r);
  io::WriteFileAtomic(path, out);
}

}  // namespace twin::validation::report
