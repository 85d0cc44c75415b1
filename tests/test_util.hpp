// Small helpers shared by the tests.
#pragma once

#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace twin::testing {

// A fresh folder under the system temp folder, removed at scope exit.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = std::filesystem::temp_directory_path() /
            ("twin_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

// The file's bytes; empty when it cannot be read.
inline std::string Slurp(const std::filesystem::path& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

inline void WriteText(const std::filesystem::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary);
  out << text;
}

// The rows of a report CSV keyed by its header (cells split at commas: no quoted cells).
inline std::vector<std::map<std::string, std::string>> ReadCsvRows(
    const std::filesystem::path& path) {
  std::ifstream in(path);
  auto split = [](const std::string& line) {
    std::vector<std::string> cells;
    std::stringstream l(line);
    for (std::string c; std::getline(l, c, ',');) cells.push_back(c);
    return cells;
  };
  std::string line;
  std::getline(in, line);
  const std::vector<std::string> header = split(line);
  std::vector<std::map<std::string, std::string>> rows;
  while (std::getline(in, line)) {
    const std::vector<std::string> cells = split(line);
    auto& row = rows.emplace_back();
    for (size_t i = 0; i < header.size() && i < cells.size(); ++i) row[header[i]] = cells[i];
  }
  return rows;
}

#ifdef TWIN_SOURCE_DIR  // the test targets that read the source tree define it (CMakeLists.txt)
// A file or folder under tests/data/ of the source tree.
inline std::filesystem::path TestData(const std::string& name) {
  return std::filesystem::path(TWIN_SOURCE_DIR) / "tests" / "data" / name;
}

// The text of tests/data/scenes/NAME, for the tests that parse a scene themselves. A missing
// file throws rather than parsing as an empty scene.
inline std::string ReadTestScene(const std::string& name) {
  const std::filesystem::path path = TestData("scenes/" + name);
  if (!std::filesystem::is_regular_file(path)) throw std::runtime_error("no " + path.string());
  return Slurp(path);
}
#endif

}  // namespace twin::testing
