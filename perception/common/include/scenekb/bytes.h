// Byte-level helpers for scenekb's own binary files (the model cache, the
// old journal) and keys (the history store's fact keys): FNV-1a and a
// bounds-checked reader. Header-only; depends on nothing.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>
#include <type_traits>

namespace scenekb {

// 64-bit FNV-1a of `bytes`.
inline uint64_t Fnv1a64(std::string_view bytes) {
  uint64_t h = 14695981039346656037ull;
  for (unsigned char c : bytes) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

// Reads trivially copyable values and byte runs from [p, p + n); every read
// fails (false, nothing consumed) rather than go past the end.
class ByteReader {
 public:
  ByteReader(const char* p, size_t n) : p_(p), end_(p + n) {}
  template <typename T>
  bool Get(T* v) {
    static_assert(std::is_trivially_copyable_v<T>);
    if (remaining() < sizeof(T)) return false;
    std::memcpy(v, p_, sizeof(T));
    p_ += sizeof(T);
    return true;
  }
  bool Bytes(void* dst, size_t n) {
    if (remaining() < n) return false;
    std::memcpy(dst, p_, n);
    p_ += n;
    return true;
  }
  bool GetBytes(size_t n, std::string* s) {
    if (remaining() < n) return false;
    s->assign(p_, n);
    p_ += n;
    return true;
  }
  size_t remaining() const { return static_cast<size_t>(end_ - p_); }
  bool done() const { return p_ == end_; }

 private:
  const char* p_;
  const char* end_;
};

}  // namespace scenekb
