// libFuzzer target: the rosbag2 sqlite3 (.db3) reader of the client, on database images in
// memory (sqlite3_deserialize).
#include <cstdint>

#include "client/bag_db3.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  int version = 0;
  auto bag = mapkeep::cli::ParseDb3(data, size, "fuzz.db3", &version);
  if (!bag.ok()) return 0;
  for (const auto& m : bag->messages)
    if (m.topic >= bag->topics.size()) __builtin_trap();
  return 0;
}
