// libFuzzer target: the PCD parser (ascii, binary, binary_compressed/LZF).
#include <cstdint>

#include "core/io/cloud_io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  mapkeep::io::ReadReport report;
  auto r = mapkeep::io::ParsePcd(data, size, "fuzz.pcd", &report);
  if (r.ok() && !r->Validate().empty()) __builtin_trap();  // a returned cloud must be consistent
  return 0;
}
