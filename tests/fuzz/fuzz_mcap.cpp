// libFuzzer target: the MCAP reader (records, chunks with zstd / lz4 / none, CRCs), then every
// message it yields through the CDR decoder of its topic type.
#include <cstdint>

#include "core/io/cdr.h"
#include "core/io/mcap.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  auto bag = mapkeep::io::mcap::ParseMcap(data, size, "fuzz.mcap");
  if (!bag.ok()) return 0;
  for (const auto& m : bag->messages) {
    if (m.topic >= bag->topics.size()) __builtin_trap();
    if (bag->topics[m.topic].type == mapkeep::io::ros::kPointCloud2Type) {
      auto c = mapkeep::io::ros::DecodePointCloud2(m.data.data(), m.data.size(), "msg");
      if (c.ok() && !c->cloud.Validate().empty()) __builtin_trap();
    }
  }
  return 0;
}
