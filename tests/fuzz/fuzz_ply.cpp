// libFuzzer target: the PLY parser (ascii, binary little/big endian, any property order).
#include <cstdint>

#include "core/io/cloud_io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  mapkeep::io::ReadReport report;
  auto r = mapkeep::io::ParsePly(data, size, "fuzz.ply", &report);
  if (r.ok() && !r->Validate().empty()) __builtin_trap();
  return 0;
}
