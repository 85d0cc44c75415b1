#include "sim/landmarks.hpp"

#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "sim/text.hpp"

namespace twin::sim {
namespace {

using text::Lower;
using text::Trim;

// A field without surrounding blanks and quotes ("x" -> x).
std::string Field(const std::string& s) {
  std::string t = Trim(s);
  if (t.size() >= 2 && (t.front() == '"' || t.front() == '\'') && t.back() == t.front()) {
    t = Trim(t.substr(1, t.size() - 2));
  }
  return t;
}

std::vector<std::string> SplitCommas(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream s(line);
  std::string f;
  while (std::getline(s, f, ',')) out.push_back(Field(f));
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

// The whole text as a number, or false (strtod accepts "nan" and "inf": checked by the caller).
bool ParseDouble(const std::string& s, double* out) {
  if (s.empty()) return false;
  char* end = nullptr;
  errno = 0;
  *out = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size() && errno != ERANGE;
}

const char* Name(LandmarkSpace s) {
  return s == LandmarkSpace::kLps ? "LPS" : s == LandmarkSpace::kRas ? "RAS" : "unknown";
}

LandmarkSpace SpaceFromWord(const std::string& word) {
  const std::string w = Lower(Trim(word));
  if (w == "lps") return LandmarkSpace::kLps;
  if (w == "ras") return LandmarkSpace::kRas;
  return LandmarkSpace::kUnknown;
}

class Reader {
 public:
  Reader(const std::filesystem::path& file, LandmarkSpace requested)
      : file_(file), requested_(requested) {}

  [[noreturn]] void Fail(const std::string& why) const {
    throw InputError(fmt::format("landmark file '{}': {}", file_.string(), why));
  }

  // Combines what the file states with what the caller asked for.
  LandmarkSpace Resolve(LandmarkSpace stated) const {
    if (stated != LandmarkSpace::kUnknown && requested_ != LandmarkSpace::kUnknown &&
        stated != requested_) {
      Fail(fmt::format("the file states {} but {} was asked for", Name(stated), Name(requested_)));
    }
    const LandmarkSpace s = stated != LandmarkSpace::kUnknown ? stated : requested_;
    if (s == LandmarkSpace::kUnknown) {
      Fail(
          "no coordinate system stated; put LPS or RAS in the file name, add a '# LPS' or "
          "'# RAS' line, or pass the space");
    }
    return s;
  }

  void Add(const std::string& id, const Eigen::Vector3d& p, LandmarkSpace space,
           const std::string& where) {
    if (!p.allFinite()) Fail(fmt::format("{}: non-finite coordinates", where));
    if (id.empty()) Fail(fmt::format("{}: empty landmark id", where));
    // RAS -> LPS: x and y change sign.
    const Eigen::Vector3d lps =
        space == LandmarkSpace::kRas ? Eigen::Vector3d(-p.x(), -p.y(), p.z()) : p;
    if (!out_.emplace(id, lps).second)
      Fail(fmt::format("{}: duplicate landmark id '{}'", where, id));
  }

  std::map<std::string, Eigen::Vector3d> Finish() {
    if (out_.empty()) Fail("no landmarks");
    return std::move(out_);
  }

  std::vector<std::string> Lines() const {
    std::ifstream in(file_, std::ios::binary);
    if (!in) Fail("cannot be read");
    std::vector<std::string> lines;
    std::string line;
    while (std::getline(in, line)) {
      if (!line.empty() && line.back() == '\r') line.pop_back();
      lines.push_back(line);
    }
    return lines;
  }

  void MarkupsJson() {
    std::ifstream in(file_, std::ios::binary);
    if (!in) Fail("cannot be read");
    nlohmann::json j;
    try {
      j = nlohmann::json::parse(in);
    } catch (const nlohmann::json::exception& e) {
      Fail(fmt::format("not valid JSON: {}", e.what()));
    }
    if (!j.is_object() || !j.contains("markups") || !j["markups"].is_array()) {
      Fail("no 'markups' array (not a Slicer markups file)");
    }
    for (size_t m = 0; m < j["markups"].size(); ++m) {
      const nlohmann::json& mk = j["markups"][m];
      const std::string where_m = fmt::format("markups[{}]", m);
      if (!mk.is_object()) Fail(where_m + " is not an object");
      LandmarkSpace stated = LandmarkSpace::kUnknown;
      if (mk.contains("coordinateSystem")) {
        if (!mk["coordinateSystem"].is_string()) Fail(where_m + ".coordinateSystem: not a string");
        const std::string cs = mk["coordinateSystem"].get<std::string>();
        stated = SpaceFromWord(cs);
        if (stated == LandmarkSpace::kUnknown) {
          Fail(fmt::format("{}.coordinateSystem '{}' is neither LPS nor RAS", where_m, cs));
        }
      }
      if (mk.contains("coordinateUnits") && !(mk["coordinateUnits"].is_string() &&
                                              mk["coordinateUnits"].get<std::string>() == "mm")) {
        Fail(fmt::format("{}.coordinateUnits is {}, not \"mm\"", where_m,
                         mk["coordinateUnits"].dump()));
      }
      if (!mk.contains("controlPoints")) continue;
      if (!mk["controlPoints"].is_array()) Fail(where_m + ".controlPoints is not an array");
      const LandmarkSpace space = Resolve(stated);
      const nlohmann::json& cps = mk["controlPoints"];
      for (size_t i = 0; i < cps.size(); ++i) {
        const nlohmann::json& cp = cps[i];
        const std::string where = fmt::format("{}.controlPoints[{}]", where_m, i);
        if (!cp.is_object()) Fail(where + " is not an object");
        if (cp.contains("positionStatus") && cp["positionStatus"].is_string()) {
          const std::string status = cp["positionStatus"].get<std::string>();
          if (status == "missing" || status == "undefined") continue;  // placed nowhere
        }
        if (!cp.contains("position") || !cp["position"].is_array() || cp["position"].size() != 3) {
          Fail(where + ": 'position' is not 3 numbers");
        }
        Eigen::Vector3d p;
        for (int k = 0; k < 3; ++k) {
          if (!cp["position"][k].is_number()) Fail(where + ": 'position' is not 3 numbers");
          p[k] = cp["position"][k].get<double>();
        }
        std::string id;
        if (cp.contains("label")) {
          if (!cp["label"].is_string()) Fail(where + ": 'label' is not a string");
          id = Trim(cp["label"].get<std::string>());
        }
        if (id.empty()) id = std::to_string(i + 1);
        Add(id, p, space, where);
      }
    }
  }

  void Fcsv() {
    LandmarkSpace stated = LandmarkSpace::kUnknown;
    // Slicer's default column order; a "# columns =" line overrides it.
    std::vector<std::string> columns = {
        "id", "x",   "y",   "z",    "ow",    "ox",   "oy",
        "oz", "vis", "sel", "lock", "label", "desc", "associatedNodeID"};
    const std::vector<std::string> lines = Lines();
    int row = 0;
    LandmarkSpace space = LandmarkSpace::kUnknown;
    int ix = -1, iy = -1, iz = -1, ilabel = -1;
    for (size_t n = 0; n < lines.size(); ++n) {
      const std::string line = Trim(lines[n]);
      if (line.empty()) continue;
      const std::string where = fmt::format("line {}", n + 1);
      if (line[0] == '#') {
        const size_t eq = line.find('=');
        if (eq == std::string::npos) continue;
        const std::string key = Lower(Trim(line.substr(1, eq - 1)));
        const std::string value = Trim(line.substr(eq + 1));
        if (key == "coordinatesystem") {
          // Slicer 4.x wrote codes: 0 = RAS, 1 = LPS (2 = IJK, not a world frame).
          stated = value == "0"   ? LandmarkSpace::kRas
                   : value == "1" ? LandmarkSpace::kLps
                                  : SpaceFromWord(value);
          if (stated == LandmarkSpace::kUnknown) {
            Fail(fmt::format("{}: CoordinateSystem '{}' is neither LPS nor RAS", where, value));
          }
        } else if (key == "columns") {
          columns = SplitCommas(value);
        }
        continue;
      }
      if (row == 0) {
        space = Resolve(stated);
        const auto find = [&](const std::string& c) {
          for (size_t i = 0; i < columns.size(); ++i) {
            if (Lower(columns[i]) == Lower(c)) return static_cast<int>(i);
          }
          return -1;
        };
        ix = find("x"), iy = find("y"), iz = find("z"), ilabel = find("label");
        if (ix < 0 || iy < 0 || iz < 0) Fail("the columns line names no x, y and z");
      }
      ++row;
      const std::vector<std::string> f = SplitCommas(line);
      if (static_cast<int>(f.size()) <= std::max({ix, iy, iz})) {
        Fail(fmt::format("{}: {} fields, need x, y, z in columns {}, {}, {}", where, f.size(),
                         ix + 1, iy + 1, iz + 1));
      }
      Eigen::Vector3d p;
      const int cols[3] = {ix, iy, iz};
      for (int k = 0; k < 3; ++k) {
        if (!ParseDouble(f[cols[k]], &p[k])) {
          Fail(fmt::format("{}: '{}' is not a number", where, f[cols[k]]));
        }
      }
      std::string id = ilabel >= 0 && ilabel < static_cast<int>(f.size()) ? f[ilabel] : "";
      if (id.empty()) id = std::to_string(row);
      Add(id, p, space, where);
    }
  }

  void Csv() {
    // What the file states: a "# LPS"/"# RAS" line, or a token of its name.
    LandmarkSpace from_name = LandmarkSpace::kUnknown;
    {
      std::string stem = file_.filename().string();
      for (char& c : stem) {
        if (!std::isalnum(static_cast<unsigned char>(c))) c = ' ';
      }
      std::istringstream s(stem);
      std::string token;
      while (s >> token) {
        const LandmarkSpace t = SpaceFromWord(token);
        if (t == LandmarkSpace::kUnknown) continue;
        if (from_name != LandmarkSpace::kUnknown && from_name != t) {
          Fail("the file name says both LPS and RAS");
        }
        from_name = t;
      }
    }
    const std::vector<std::string> lines = Lines();
    LandmarkSpace from_comment = LandmarkSpace::kUnknown;
    for (const std::string& raw : lines) {
      const std::string line = Trim(raw);
      if (line.empty()) continue;
      if (line[0] != '#') break;  // only leading comments
      std::istringstream s(line.substr(1));
      std::string word;
      s >> word;
      const LandmarkSpace t = SpaceFromWord(word);
      if (t != LandmarkSpace::kUnknown) from_comment = t;
    }
    if (from_name != LandmarkSpace::kUnknown && from_comment != LandmarkSpace::kUnknown &&
        from_name != from_comment) {
      Fail(fmt::format("the file name says {} but a comment line says {}", Name(from_name),
                       Name(from_comment)));
    }
    const LandmarkSpace space =
        Resolve(from_comment != LandmarkSpace::kUnknown ? from_comment : from_name);

    int ix = 0, iy = 1, iz = 2;
    size_t width = 3;
    bool first = true;
    int row = 0;
    for (size_t n = 0; n < lines.size(); ++n) {
      const std::string line = Trim(lines[n]);
      if (line.empty() || line[0] == '#') continue;
      const std::string where = fmt::format("line {}", n + 1);
      const std::vector<std::string> f = SplitCommas(line);
      double unused = 0;
      if (first && !f.empty() && !ParseDouble(f[0], &unused)) {
        // A header: it must name x, y and z.
        ix = iy = iz = -1;
        for (size_t i = 0; i < f.size(); ++i) {
          const std::string c = Lower(f[i]);
          if (c == "x") ix = static_cast<int>(i);
          if (c == "y") iy = static_cast<int>(i);
          if (c == "z") iz = static_cast<int>(i);
        }
        if (ix < 0 || iy < 0 || iz < 0) {
          Fail(fmt::format("{}: a header without x, y and z columns: '{}'", where, line));
        }
        width = f.size();
        first = false;
        continue;
      }
      first = false;
      ++row;
      if (f.size() != width) {
        Fail(fmt::format("{}: {} fields, expected {} ('{}')", where, f.size(), width, line));
      }
      Eigen::Vector3d p;
      const int cols[3] = {ix, iy, iz};
      for (int k = 0; k < 3; ++k) {
        if (!ParseDouble(f[cols[k]], &p[k])) {
          Fail(fmt::format("{}: '{}' is not a number", where, f[cols[k]]));
        }
      }
      Add(std::to_string(row), p, space, where);
    }
  }

 private:
  std::filesystem::path file_;
  LandmarkSpace requested_;
  std::map<std::string, Eigen::Vector3d> out_;
};

bool EndsWith(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

std::map<std::string, Eigen::Vector3d> ReadLandmarks(const std::filesystem::path& file,
                                                     LandmarkSpace space) {
  Reader r(file, space);
  std::error_code ec;
  if (!std::filesystem::is_regular_file(file, ec)) r.Fail("does not exist or is not a file");
  const std::string name = Lower(file.filename().string());
  if (EndsWith(name, ".mrk.json") || EndsWith(name, ".json")) {
    r.MarkupsJson();
  } else if (EndsWith(name, ".fcsv")) {
    r.Fcsv();
  } else if (EndsWith(name, ".csv")) {
    r.Csv();
  } else {
    r.Fail("unknown format (need .mrk.json, .fcsv or .csv)");
  }
  return r.Finish();
}

}  // namespace twin::sim
