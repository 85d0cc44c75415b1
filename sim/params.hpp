// Strict reading of YAML scene files (pbrt-v4 style): every key is read by name, and an unknown
// or misspelt key, a wrong type or an out-of-range value is an InputError naming file and key.
#pragma once

#include <yaml-cpp/yaml.h>

#include <Eigen/Core>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace twin::sim {

// A view of one YAML map. Children share the record of keys read so far, so that the root's
// CheckAllKeysUsed() finds every key that no reader asked for.
class Params {
 public:
  Params(YAML::Node root, std::string file);

  const std::string& file() const { return *file_; }
  const std::string& path() const { return path_; }
  std::string KeyPath(const std::string& key) const;

  bool Has(const std::string& key) const;
  double GetDouble(const std::string& key, double def) const;
  std::optional<double> GetOptionalDouble(const std::string& key) const;
  int GetInt(const std::string& key, int def) const;
  bool GetBool(const std::string& key, bool def) const;
  std::string GetString(const std::string& key, const std::string& def) const;
  std::string RequireString(const std::string& key) const;
  std::vector<std::string> GetStrings(const std::string& key) const;  // empty when absent
  std::vector<double> GetDoubles(const std::string& key, const std::vector<double>& def,
                                 size_t expected_size) const;  // expected_size 0: any length
  Eigen::Vector3d GetVec3(const std::string& key, const Eigen::Vector3d& def) const;
  // A list of [x, y, z] points (empty when absent).
  std::vector<std::vector<double>> GetPointList(const std::string& key) const;

  // A map from names to integers, e.g. material names to labels; every entry is read.
  std::vector<std::pair<std::string, int>> GetIntMap(const std::string& key) const;

  // A child map; absent keys give an empty map so defaults apply.
  Params Child(const std::string& key) const;
  // A list of maps.
  std::vector<Params> List(const std::string& key) const;

  // Throws InputError "<file>: <what> (key 'a.b.c')".
  [[noreturn]] void Fail(const std::string& key, const std::string& what) const;
  void CheckRange(const std::string& key, double value, double lo, double hi) const;

  // Throws for the first key in the document that no Get/Child/List call read.
  void CheckAllKeysUsed() const;

 private:
  Params(YAML::Node node, std::shared_ptr<const std::string> file, std::string path,
         std::shared_ptr<std::set<std::string>> used);
  YAML::Node Read(const std::string& key) const;  // marks the key used

  YAML::Node node_;
  std::shared_ptr<const std::string> file_;
  std::string path_;
  std::shared_ptr<std::set<std::string>> used_;
};

// Parses YAML text; throws InputError naming `file` and the line on syntax errors.
YAML::Node ParseYaml(const std::string& text, const std::string& file);

// Applies one "--set key.path=value" override to a parsed document. List items are addressed
// by index ("objects.1.pose.translation_mm=[0,0,480]" or "objects[1]..."). The value is parsed
// as YAML. A key that does not exist is created, so that strict reading then reports it.
void ApplyOverride(YAML::Node root, const std::string& assignment);

}  // namespace twin::sim
