#pragma once
// fnv1a64 (docs/protocol.md "Checksums"): 64-bit FNV-1a, streamed, printed as 16 hex digits.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace mapkeep::proto {

class Fnv1a64 {
 public:
  void Update(const void* data, size_t n);
  void Update(std::string_view s) { Update(s.data(), s.size()); }
  uint64_t Digest() const { return h_; }
  std::string Hex() const;

 private:
  uint64_t h_ = 0xcbf29ce484222325ull;
};

std::string Fnv1a64Hex(std::string_view bytes);
std::string HexU64(uint64_t v);

}  // namespace mapkeep::proto
