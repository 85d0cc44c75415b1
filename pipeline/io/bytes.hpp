// Arrays of trivially copyable elements as bytes (a length, then the elements): how a reader that
// runs in a child process (io::RunIsolated) sends its result back to the parent.
#pragma once

#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

namespace twin::io {

template <typename T>
void PutArray(std::string* out, const std::vector<T>& v) {
  const uint64_t n = v.size();
  out->append(reinterpret_cast<const char*>(&n), sizeof n);
  if (n > 0) out->append(reinterpret_cast<const char*>(v.data()), n * sizeof(T));
}

// Reads what PutArray wrote at `*at` and moves past it; std::runtime_error when `in` is short.
template <typename T>
void TakeArray(const std::string& in, size_t* at, std::vector<T>* v) {
  uint64_t n = 0;
  if (*at + sizeof n > in.size()) throw std::runtime_error("short");
  std::memcpy(&n, in.data() + *at, sizeof n);
  *at += sizeof n;
  if (n > (in.size() - *at) / sizeof(T)) throw std::runtime_error("short");
  v->resize(n);
  if (n > 0) std::memcpy(static_cast<void*>(v->data()), in.data() + *at, n * sizeof(T));
  *at += n * sizeof(T);
}

}  // namespace twin::io
