// Small text helpers for the readers of header-based files (NRRD, landmark files).
#pragma once

#include <cctype>
#include <string>

namespace twin::sim::text {

inline std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// Without leading and trailing blanks (space, tab, CR, LF).
inline std::string Trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r\n");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r\n") - a + 1);
}

}  // namespace twin::sim::text
