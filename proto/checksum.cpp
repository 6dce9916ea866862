#include "proto/checksum.h"

namespace mapkeep::proto {

void Fnv1a64::Update(const void* data, size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  uint64_t h = h_;
  for (size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
  h_ = h;
}

std::string HexU64(uint64_t v) {
  static const char* kHex = "0123456789abcdef";
  std::string s(16, '0');
  for (int i = 15; i >= 0; --i) {
    s[static_cast<size_t>(i)] = kHex[v & 0xF];
    v >>= 4;
  }
  return s;
}

std::string Fnv1a64::Hex() const { return HexU64(h_); }

std::string Fnv1a64Hex(std::string_view bytes) {
  Fnv1a64 h;
  h.Update(bytes);
  return h.Hex();
}

}  // namespace mapkeep::proto
