#pragma once
// Helpers shared by the libFuzzer targets: split one input into frames / files.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

namespace mapkeep::fuzz {

/// Splits data into up to `max_parts` parts, each prefixed by a little-endian uint16 length;
/// a truncated tail becomes the last part. Keeps every byte reachable by the fuzzer.
inline std::vector<std::string> SplitParts(const uint8_t* data, size_t size, size_t max_parts) {
  std::vector<std::string> parts;
  size_t off = 0;
  while (off < size && parts.size() < max_parts) {
    if (size - off < 2) {
      parts.emplace_back(reinterpret_cast<const char*>(data + off), size - off);
      break;
    }
    const size_t len = static_cast<size_t>(data[off]) | (static_cast<size_t>(data[off + 1]) << 8);
    off += 2;
    const size_t take = std::min(len, size - off);
    parts.emplace_back(reinterpret_cast<const char*>(data + off), take);
    off += take;
  }
  return parts;
}

/// Writes bytes to a file (best effort: the fuzzed reader then reports what it finds).
inline void WriteFile(const std::string& path, const std::string& bytes) {
  FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return;
  std::fwrite(bytes.data(), 1, bytes.size(), f);
  std::fclose(f);
}

}  // namespace mapkeep::fuzz
