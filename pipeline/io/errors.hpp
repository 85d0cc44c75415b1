// Error types shared by every layer.
#pragma once

#include <stdexcept>
#include <string>

namespace twin {

// Bad user input (file, key, value, image): thrown at the API boundary with a message that names
// the input. The CLI prints it as one line and exits non-zero.
class InputError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace twin
