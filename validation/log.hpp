// Progress and result lines of long work: commands pass a sink (the CLI's is stderr or stdout).
#pragma once

#include <cmath>
#include <cstdio>
#include <functional>
#include <string>

namespace twin::validation {

using Log = std::function<void(const std::string&)>;

// "12m05s" or "1h02m" for a progress line's time left; "?" when unknown.
inline std::string Duration(double s) {
  if (!std::isfinite(s) || s < 0 || s > 1e7) return "?";
  const int t = static_cast<int>(std::lround(s));
  char buf[32];
  if (t >= 3600) {
    std::snprintf(buf, sizeof buf, "%dh%02dm", t / 3600, t / 60 % 60);
  } else {
    std::snprintf(buf, sizeof buf, "%dm%02ds", t / 60, t % 60);
  }
  return buf;
}

}  // namespace twin::validation
