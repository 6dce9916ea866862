// libFuzzer target: the place database reader (a map-store attachment).
#include <cstdint>
#include <vector>

#include "core/place/place_db.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  std::vector<uint8_t> bytes(data, data + size);
  auto db = mapkeep::place::PlaceDatabase::Deserialize(bytes);
  if (db.ok())
    for (const auto& p : db->places())
      if (p.descriptor.spectrum.size() != static_cast<size_t>(p.descriptor.rings) * p.descriptor.harmonics)
        __builtin_trap();
  return 0;
}
