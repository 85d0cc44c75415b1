// Progress and result lines of long work: commands pass a sink (the CLI's is stderr or stdout).
#pragma once

#include <functional>
#include <string>

namespace twin::validation {

using Log = std::function<void(const std::string&)>;

}  // namespace twin::validation
