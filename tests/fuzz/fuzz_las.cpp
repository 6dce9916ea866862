// libFuzzer target: the LAS 1.2-1.4 reader (point formats 0-10).
#include <cstdint>

#include "core/io/cloud_io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  mapkeep::io::ReadReport report;
  Eigen::Vector3d origin;
  auto r = mapkeep::io::ParseLas(data, size, "fuzz.las", &report, &origin);
  if (r.ok() && !r->Validate().empty()) __builtin_trap();
  return 0;
}
