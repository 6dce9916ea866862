// libFuzzer target: the tile-blob / delta-log decoder of the map store (untrusted bytes from
// disk), and the session archive reader of the protocol.
#include <cstdint>
#include <string_view>

#include "proto/session_archive.h"
#include "storage/blob_format.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  mapkeep::storage::DecodeLimits limits;
  limits.max_uncompressed_bytes = 64u << 20;
  auto header = mapkeep::storage::ParseBlobHeader(data, size, limits);
  (void)header;
  (void)mapkeep::storage::VerifyBlob(data, size, limits);
  auto cloud = mapkeep::storage::DecodePointBlob(data, size, limits);
  if (cloud.ok() && !cloud->Validate().empty()) __builtin_trap();
  auto bytes = mapkeep::storage::DecodeBytesBlob(data, size, limits);
  (void)bytes;
  auto archive = mapkeep::proto::ParseArchive(std::string_view(reinterpret_cast<const char*>(data), size));
  if (archive.ok())
    for (const auto& e : *archive)
      if (!mapkeep::proto::IsSafeArchivePath(e.path)) __builtin_trap();
  return 0;
}
