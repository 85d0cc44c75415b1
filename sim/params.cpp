#include "sim/params.hpp"

#include <utf8cpp/utf8.h>

#include <cmath>
#include <functional>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

namespace twin::sim {
namespace {

std::string Describe(const YAML::Node& n) {
  if (n.IsScalar()) return "'" + n.Scalar() + "'";
  if (n.IsSequence()) return "a list";
  if (n.IsMap()) return "a map";
  return "nothing";
}

}  // namespace

Params::Params(YAML::Node root, std::string file)
    : Params(std::move(root), std::make_shared<const std::string>(std::move(file)), "",
             std::make_shared<std::set<std::string>>()) {
  if (node_.IsNull()) node_ = YAML::Node(YAML::NodeType::Map);
  if (!node_.IsMap())
    throw InputError(fmt::format("{}: the document must be a map of keys", *file_));
}

Params::Params(YAML::Node node, std::shared_ptr<const std::string> file, std::string path,
               std::shared_ptr<std::set<std::string>> used)
    : node_(std::move(node)),
      file_(std::move(file)),
      path_(std::move(path)),
      used_(std::move(used)) {}

std::string Params::KeyPath(const std::string& key) const {
  return path_.empty() ? key : path_ + "." + key;
}

void Params::Fail(const std::string& key, const std::string& what) const {
  throw InputError(fmt::format("{}: key '{}' {}", *file_, KeyPath(key), what));
}

bool Params::Has(const std::string& key) const { return node_.IsMap() && node_[key].IsDefined(); }

YAML::Node Params::Read(const std::string& key) const {
  used_->insert(KeyPath(key));
  return node_.IsMap() ? node_[key] : YAML::Node();
}

std::optional<double> Params::GetOptionalDouble(const std::string& key) const {
  const YAML::Node n = Read(key);
  if (!n.IsDefined() || n.IsNull()) return std::nullopt;
  double v = 0;
  if (!n.IsScalar() || !YAML::convert<double>::decode(n, v) || !std::isfinite(v)) {
    Fail(key, "must be a finite number, got " + Describe(n));
  }
  return v;
}

double Params::GetDouble(const std::string& key, double def) const {
  return GetOptionalDouble(key).value_or(def);
}

int Params::GetInt(const std::string& key, int def) const {
  const YAML::Node n = Read(key);
  if (!n.IsDefined() || n.IsNull()) return def;
  int v = 0;
  if (!n.IsScalar() || !YAML::convert<int>::decode(n, v)) {
    Fail(key, "must be an integer, got " + Describe(n));
  }
  return v;
}

bool Params::GetBool(const std::string& key, bool def) const {
  const YAML::Node n = Read(key);
  if (!n.IsDefined() || n.IsNull()) return def;
  bool v = false;
  if (!n.IsScalar() || !YAML::convert<bool>::decode(n, v)) {
    Fail(key, "must be true or false, got " + Describe(n));
  }
  return v;
}

std::string Params::GetString(const std::string& key, const std::string& def) const {
  const YAML::Node n = Read(key);
  if (!n.IsDefined() || n.IsNull()) return def;
  if (!n.IsScalar()) Fail(key, "must be a string, got " + Describe(n));
  return n.Scalar();
}

std::string Params::RequireString(const std::string& key) const {
  if (!Has(key)) Fail(key, "is required");
  return GetString(key, "");
}

std::vector<std::string> Params::GetStrings(const std::string& key) const {
  const YAML::Node n = Read(key);
  std::vector<std::string> out;
  if (!n.IsDefined() || n.IsNull()) return out;
  if (!n.IsSequence()) Fail(key, "must be a list of strings, got " + Describe(n));
  for (size_t i = 0; i < n.size(); ++i) {
    if (!n[i].IsScalar()) Fail(key, "must be a list of strings, got " + Describe(n[i]));
    out.push_back(n[i].Scalar());
  }
  return out;
}

std::vector<double> Params::GetDoubles(const std::string& key, const std::vector<double>& def,
                                       size_t expected_size) const {
  const YAML::Node n = Read(key);
  if (!n.IsDefined() || n.IsNull()) return def;
  if (!n.IsSequence()) Fail(key, "must be a list of numbers, got " + Describe(n));
  std::vector<double> out;
  for (const YAML::Node& item : n) {
    double v = 0;
    if (!item.IsScalar() || !YAML::convert<double>::decode(item, v) || !std::isfinite(v)) {
      Fail(key, "must be a list of finite numbers, got an item " + Describe(item));
    }
    out.push_back(v);
  }
  if (expected_size != 0 && out.size() != expected_size) {
    Fail(key, fmt::format("must have {} numbers, got {}", expected_size, out.size()));
  }
  return out;
}

std::vector<std::vector<double>> Params::GetPointList(const std::string& key) const {
  const YAML::Node n = Read(key);
  std::vector<std::vector<double>> out;
  if (!n.IsDefined() || n.IsNull()) return out;
  if (!n.IsSequence()) Fail(key, "must be a list of [x, y, z] points, got " + Describe(n));
  for (size_t i = 0; i < n.size(); ++i) {
    const YAML::Node pt = n[i];
    std::vector<double> v;
    if (pt.IsSequence() && pt.size() == 3) {
      for (const YAML::Node& c : pt) {
        double d = 0;
        if (!c.IsScalar() || !YAML::convert<double>::decode(c, d) || !std::isfinite(d)) break;
        v.push_back(d);
      }
    }
    if (v.size() != 3) Fail(key, fmt::format("item {} must be [x, y, z] of finite numbers", i));
    out.push_back(v);
  }
  return out;
}

Eigen::Vector3d Params::GetVec3(const std::string& key, const Eigen::Vector3d& def) const {
  const std::vector<double> v = GetDoubles(key, {def.x(), def.y(), def.z()}, 3);
  return {v[0], v[1], v[2]};
}

void Params::CheckRange(const std::string& key, double value, double lo, double hi) const {
  if (!(value >= lo && value <= hi)) {
    Fail(key, fmt::format("is {} but must be in [{}, {}]", value, lo, hi));
  }
}

std::vector<std::pair<std::string, int>> Params::GetIntMap(const std::string& key) const {
  const YAML::Node n = Read(key);
  std::vector<std::pair<std::string, int>> out;
  if (!n.IsDefined() || n.IsNull()) return out;
  if (!n.IsMap()) Fail(key, "must be a map of names to integers, got " + Describe(n));
  for (const auto& kv : n) {
    if (!kv.first.IsScalar()) Fail(key, "has a key that is not a name, " + Describe(kv.first));
    const std::string name = kv.first.Scalar();
    used_->insert(KeyPath(key) + "." + name);
    int v = 0;
    if (!kv.second.IsScalar() || !YAML::convert<int>::decode(kv.second, v)) {
      Fail(key + "." + name, "must be an integer, got " + Describe(kv.second));
    }
    out.emplace_back(name, v);
  }
  return out;
}

Params Params::Child(const std::string& key) const {
  const YAML::Node n = Read(key);
  // A missing key reads as an empty map (so defaults apply); a zombie node cannot be assigned to.
  if (!n.IsDefined() || n.IsNull())
    return Params(YAML::Node(YAML::NodeType::Map), file_, KeyPath(key), used_);
  if (!n.IsMap()) Fail(key, "must be a map, got " + Describe(n));
  return Params(n, file_, KeyPath(key), used_);
}

std::vector<Params> Params::List(const std::string& key) const {
  const YAML::Node n = Read(key);
  std::vector<Params> out;
  if (!n.IsDefined() || n.IsNull()) return out;
  if (!n.IsSequence()) Fail(key, "must be a list, got " + Describe(n));
  for (size_t i = 0; i < n.size(); ++i) {
    const std::string item_path = fmt::format("{}[{}]", KeyPath(key), i);
    if (!n[i].IsMap()) {
      throw InputError(
          fmt::format("{}: key '{}' must be a map, got {}", *file_, item_path, Describe(n[i])));
    }
    used_->insert(item_path);
    out.push_back(Params(n[i], file_, item_path, used_));
  }
  return out;
}

void Params::CheckAllKeysUsed() const {
  // Walks maps and lists of maps; a scalar list read as a whole is not descended into.
  std::function<void(const YAML::Node&, const std::string&)> walk = [&](const YAML::Node& n,
                                                                        const std::string& path) {
    if (n.IsMap()) {
      for (const auto& kv : n) {
        // A key that is a list or a map ({a: 1}: 2) is no key of ours.
        if (!kv.first.IsScalar()) {
          throw InputError(fmt::format("{}: under '{}' a key is {}, not a name", *file_,
                                       path.empty() ? "the top level" : path, Describe(kv.first)));
        }
        const std::string key = kv.first.Scalar();
        const std::string p = path.empty() ? key : path + "." + key;
        if (!used_->count(p)) {
          throw InputError(fmt::format("{}: unknown key '{}'", *file_, p));
        }
        walk(kv.second, p);
      }
    } else if (n.IsSequence()) {
      for (size_t i = 0; i < n.size(); ++i) {
        const std::string p = fmt::format("{}[{}]", path, i);
        if (n[i].IsMap() && used_->count(p)) walk(n[i], p);
      }
    }
  };
  walk(node_, path_);
}

namespace {

// The offset of the first byte of `text` that is not well-formed UTF-8 (utfcpp: no overlong
// forms, no surrogates), or npos. YAML files are UTF-8, and every string read from them may end
// up in a JSON file, which must be UTF-8.
size_t FirstNonUtf8(const std::string& text) {
  const auto bad = utf8::find_invalid(text.begin(), text.end());
  return bad == text.end() ? std::string::npos : static_cast<size_t>(bad - text.begin());
}

}  // namespace

YAML::Node ParseYaml(const std::string& text, const std::string& file) {
  if (const size_t at = FirstNonUtf8(text); at != std::string::npos)
    throw InputError(fmt::format("{}: not UTF-8 text (byte {})", file, at));
  try {
    return YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw InputError(
        fmt::format("{}: YAML syntax error at line {}: {}", file, e.mark.line + 1, e.msg));
  }
}

void ApplyOverride(YAML::Node root, const std::string& assignment) {
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0) {
    throw InputError(fmt::format("--set '{}': expected key.path=value", assignment));
  }
  std::string path = assignment.substr(0, eq);
  const std::string value_text = assignment.substr(eq + 1);
  for (char& c : path) {
    if (c == '[') c = '.';
  }
  std::vector<std::string> tokens;
  size_t start = 0;
  while (start <= path.size()) {
    size_t dot = path.find('.', start);
    if (dot == std::string::npos) dot = path.size();
    std::string tok = path.substr(start, dot - start);
    if (!tok.empty() && tok.back() == ']') tok.pop_back();
    if (tok.empty()) throw InputError(fmt::format("--set '{}': empty key in path", assignment));
    tokens.push_back(tok);
    start = dot + 1;
  }
  if (const size_t at = FirstNonUtf8(assignment); at != std::string::npos)
    throw InputError(fmt::format("--set: not UTF-8 text (byte {})", at));
  YAML::Node value;
  try {
    value = YAML::Load(value_text);
  } catch (const YAML::Exception& e) {
    throw InputError(fmt::format("--set '{}': value is not valid YAML: {}", assignment, e.msg));
  }
  std::function<void(YAML::Node, size_t)> set = [&](YAML::Node node, size_t i) {
    const std::string& tok = tokens[i];
    const bool last = i + 1 == tokens.size();
    if (node.IsSequence()) {
      size_t idx = 0;
      try {
        idx = std::stoul(tok);
      } catch (...) {
        throw InputError(
            fmt::format("--set '{}': '{}' is a list, index it with a number", assignment, tok));
      }
      if (idx >= node.size()) {
        throw InputError(fmt::format("--set '{}': index {} is past the end of a list of {}",
                                     assignment, idx, node.size()));
      }
      if (last) {
        node[idx] = value;
      } else {
        set(node[idx], i + 1);
      }
      return;
    }
    if (!node.IsMap() && !node.IsNull()) {
      throw InputError(
          fmt::format("--set '{}': '{}' is inside a value, not a map", assignment, tok));
    }
    if (last) {
      node[tok] = value;
      return;
    }
    if (!node[tok].IsDefined() || node[tok].IsNull()) node[tok] = YAML::Node(YAML::NodeType::Map);
    set(node[tok], i + 1);
  };
  set(root, 0);
}

}  // namespace twin::sim
