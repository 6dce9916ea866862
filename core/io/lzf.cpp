#include "core/io/lzf.h"

#include <algorithm>
#include <cstring>

#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

constexpr size_t kMaxLiteral = 32;
constexpr size_t kMaxOffset = 1 << 13;    // 8192
constexpr size_t kMaxMatch = 264;         // 7 + 255 + 2
constexpr int kHashLog = 15;

inline uint32_t Hash3(const uint8_t* p) {
  const uint32_t v = (uint32_t{p[0]} << 16) | (uint32_t{p[1]} << 8) | p[2];
  return (v * 2654435761u) >> (32 - kHashLog);
}

}  // namespace

std::vector<uint8_t> LzfCompress(const uint8_t* data, size_t size) {
  std::vector<uint8_t> out_vec;
  internal::AllocateUninit(&out_vec, size + size / kMaxLiteral + 16);
  uint8_t* out = out_vec.data();
  size_t op = 0;
  std::vector<uint32_t> table(size_t{1} << kHashLog, UINT32_MAX);
  size_t lit_start = 0;  // first byte of the pending literal run
  auto flush_literals = [&](size_t end) {
    while (lit_start < end) {
      const size_t n = std::min(kMaxLiteral, end - lit_start);
      out[op++] = static_cast<uint8_t>(n - 1);
      std::memcpy(out + op, data + lit_start, n);
      op += n;
      lit_start += n;
    }
  };
  size_t ip = 0;
  while (ip + 2 < size) {
    const uint32_t h = Hash3(data + ip);
    const uint32_t ref = table[h];
    table[h] = static_cast<uint32_t>(ip);
    if (ref != UINT32_MAX && ref < ip && ip - ref - 1 < kMaxOffset && data[ref] == data[ip] &&
        data[ref + 1] == data[ip + 1] && data[ref + 2] == data[ip + 2]) {
      size_t len = 3;
      const size_t max_len = std::min(kMaxMatch, size - ip);
      while (len < max_len && data[ref + len] == data[ip + len]) ++len;
      flush_literals(ip);
      const size_t off = ip - ref - 1;
      const size_t l = len - 2;
      if (l < 7) {
        out[op++] = static_cast<uint8_t>((off >> 8) + (l << 5));
      } else {
        out[op++] = static_cast<uint8_t>((off >> 8) + (7 << 5));
        out[op++] = static_cast<uint8_t>(l - 7);
      }
      out[op++] = static_cast<uint8_t>(off & 0xFF);
      // Index the first positions inside the match for better ratios.
      for (size_t k = 1; k < 3 && k < len && ip + k + 2 < size; ++k)
        table[Hash3(data + ip + k)] = static_cast<uint32_t>(ip + k);
      ip += len;
      lit_start = ip;
    } else {
      ++ip;
    }
  }
  flush_literals(size);
  out_vec.resize(op);
  return out_vec;
}

Status LzfDecompress(const uint8_t* in, size_t in_size, uint8_t* out, size_t out_size,
                     const std::string& name) {
  size_t ip = 0;
  size_t op = 0;
  auto corrupt = [&](const std::string& what) {
    return Status::Corruption(name + ": LZF data corrupted: " + what + " (input byte " +
                              std::to_string(ip) + ", output byte " + std::to_string(op) + ")");
  };
  while (ip < in_size) {
    const size_t ctrl = in[ip++];
    if (ctrl < 32) {
      const size_t len = ctrl + 1;
      if (len > in_size - ip) return corrupt("literal run past the end of the input");
      if (len > out_size - op) return corrupt("literal run past the declared size");
      std::memcpy(out + op, in + ip, len);
      ip += len;
      op += len;
    } else {
      size_t len = ctrl >> 5;
      if (len == 7) {
        if (ip >= in_size) return corrupt("truncated back-reference");
        len += in[ip++];
      }
      if (ip >= in_size) return corrupt("truncated back-reference");
      const size_t back = ((ctrl & 0x1F) << 8) + in[ip++] + 1;
      len += 2;
      if (back > op) return corrupt("back-reference before the start of the output");
      if (len > out_size - op) return corrupt("back-reference past the declared size");
      const uint8_t* ref = out + op - back;
      uint8_t* dst = out + op;
      if (back >= len) {
        std::memcpy(dst, ref, len);
      } else {
        for (size_t k = 0; k < len; ++k) dst[k] = ref[k];
      }
      op += len;
    }
  }
  if (op != out_size)
    return Status::Corruption(name + ": LZF data corrupted: decompressed " + std::to_string(op) +
                              " bytes, header declares " + std::to_string(out_size));
  return Status::Ok();
}

}  // namespace mapkeep::io
