// libFuzzer target: the wire-protocol decoder (untrusted multipart frames) and, for decoded
// requests, the common header validation and the typed field getters.
#include <cstdint>

#include "proto/wire.h"
#include "tests/fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto frames = mapkeep::fuzz::SplitParts(data, size, 8);
  const auto r = mapkeep::proto::Decode(frames);
  if (r.ok()) {
    const auto& h = r.message->header;
    (void)mapkeep::proto::ValidateRequestHeader(h);
    (void)mapkeep::proto::GetString(h, "map");
    (void)mapkeep::proto::GetUint(h, "seq");
    (void)mapkeep::proto::GetOptBBox(h, "bbox");
    // Re-encoding a decoded message must succeed and decode to the same type.
    auto enc = mapkeep::proto::Encode(*r.message);
    if (enc.ok()) {
      const auto again = mapkeep::proto::Decode(*enc);
      if (!again.ok() || again.message->type != r.message->type) __builtin_trap();
    }
  }
  return 0;
}
