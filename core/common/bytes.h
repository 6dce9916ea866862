#pragma once
// Little-endian byte helpers for mapkeep's binary attachments (persistence history, sight
// lines): append a value, read values back with bounds checks, and the FNV-1a 64 checksum that
// closes each format. The targets are little-endian (x86-64, aarch64), so values are copied as
// they lie in memory.
// Thread safety: ByteReader is a cursor over bytes it does not own; one per thread.

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

namespace mapkeep {

inline uint64_t Fnv1a64(const uint8_t* d, size_t n, uint64_t h = 1469598103934665603ull) {
  for (size_t i = 0; i < n; ++i) h = (h ^ d[i]) * 1099511628211ull;
  return h;
}

template <typename T>
void PutBytes(std::vector<uint8_t>& out, T v) {
  const size_t at = out.size();
  out.resize(at + sizeof(T));
  std::memcpy(out.data() + at, &v, sizeof(T));
}

template <typename T>
T LoadBytes(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

class ByteReader {
 public:
  ByteReader(const uint8_t* d, size_t n) : d_(d), n_(n) {}
  /// false (and *v untouched) when fewer than sizeof(T) bytes remain.
  template <typename T>
  bool Get(T* v) {
    if (n_ - pos_ < sizeof(T)) return false;
    std::memcpy(v, d_ + pos_, sizeof(T));
    pos_ += sizeof(T);
    return true;
  }
  size_t remaining() const { return n_ - pos_; }
  size_t pos() const { return pos_; }

 private:
  const uint8_t* d_;
  size_t n_, pos_ = 0;
};

}  // namespace mapkeep
