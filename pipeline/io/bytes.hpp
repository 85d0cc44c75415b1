// Arrays of trivially copyable elements as bytes (a length, then the elements): how a reader that
// runs in a child process (io::RunIsolated) sends its result back to the parent.
#pragma once

#include <cstdint>
#include <cstring>
#include <stdexcept>
#include <string>
#include <string_view>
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

// One trivially copyable value, and a string laid out as PutArray lays out its chars.
template <typename T>
void PutValue(std::string* out, const T& v) {
  out->append(reinterpret_cast<const char*>(&v), sizeof v);
}
template <typename T>
T TakeValue(const std::string& in, size_t* at) {
  T v;
  if (*at + sizeof v > in.size()) throw std::runtime_error("short");
  std::memcpy(&v, in.data() + *at, sizeof v);
  *at += sizeof v;
  return v;
}
inline void PutString(std::string* out, std::string_view s) {
  PutValue<uint64_t>(out, s.size());
  out->append(s);
}
inline std::string TakeString(const std::string& in, size_t* at) {
  const uint64_t n = TakeValue<uint64_t>(in, at);
  if (n > in.size() - *at) throw std::runtime_error("short");
  std::string s = in.substr(*at, n);
  *at += n;
  return s;
}

}  // namespace twin::io
