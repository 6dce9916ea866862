#pragma once
// Byte-exact LAS 1.2 / 1.4 (R15) files built by hand: the public header block and helpers.
// Used by tests/io/las_test.cpp and the fuzz seed generator (tests/fuzz/fuzz_seed_gen.cpp).

#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>

namespace mapkeep::testing::las {

template <typename T>
void Put(std::string* s, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  s->append(b, sizeof(T));
}
inline void PutChars(std::string* s, const std::string& text, size_t n) {
  std::string f = text.substr(0, n);
  f.resize(n, '\0');
  *s += f;
}
// The public header block, versions 1.2 (227 bytes) and 1.4 (375 bytes).
inline std::string LasHeader(int minor, uint8_t format, uint16_t record_length, uint64_t n,
                      uint32_t num_vlrs, uint32_t vlr_bytes, const double scale[3],
                      const double offset[3], const double mn[3], const double mx[3]) {
  const uint16_t header_size = minor == 4 ? 375 : 227;
  std::string h;
  h += "LASF";
  Put<uint16_t>(&h, 0);       // file source id
  Put<uint16_t>(&h, minor == 4 ? 0x10 : 0);  // global encoding (WKT bit for 1.4)
  h += std::string(16, '\0');  // GUID
  h.push_back(1);
  h.push_back(static_cast<char>(minor));
  PutChars(&h, "mapkeep test", 32);
  PutChars(&h, "hand-written", 32);
  Put<uint16_t>(&h, 100);   // day of year
  Put<uint16_t>(&h, 2026);  // year
  Put<uint16_t>(&h, header_size);
  Put<uint32_t>(&h, header_size + vlr_bytes);  // offset to point data
  Put<uint32_t>(&h, num_vlrs);
  h.push_back(static_cast<char>(format));
  Put<uint16_t>(&h, record_length);
  Put<uint32_t>(&h, minor == 4 && format >= 6 ? 0u : static_cast<uint32_t>(n));  // legacy count
  for (int k = 0; k < 5; ++k) Put<uint32_t>(&h, k == 0 && !(minor == 4 && format >= 6) ? static_cast<uint32_t>(n) : 0u);
  for (int k = 0; k < 3; ++k) Put<double>(&h, scale[k]);
  for (int k = 0; k < 3; ++k) Put<double>(&h, offset[k]);
  for (int k = 0; k < 3; ++k) {
    Put<double>(&h, mx[k]);
    Put<double>(&h, mn[k]);
  }
  if (minor == 4) {
    Put<uint64_t>(&h, 0);  // start of waveform data packet record
    Put<uint64_t>(&h, 0);  // start of first EVLR
    Put<uint32_t>(&h, 0);  // number of EVLRs
    Put<uint64_t>(&h, n);  // number of point records
    for (int k = 0; k < 15; ++k) Put<uint64_t>(&h, k == 0 ? n : 0);
  }
  return h;
}

inline int32_t Quantize(double v, double scale, double offset) {
  return static_cast<int32_t>(std::llround((v - offset) / scale));
}

}  // namespace mapkeep::testing::las
