#pragma once
// XXH64 (Yann Collet's xxHash, 64-bit variant, reimplemented from the public specification so
// the store needs no extra package). Used for blob content addresses and blob checksums; the
// values are part of the on-disk format (docs/storage_format.md): never change the algorithm.

#include <cstddef>
#include <cstdint>
#include <string>

namespace mapkeep::storage {

/// XXH64 of `size` bytes with `seed` (the store always uses seed 0).
uint64_t Hash64(const void* data, size_t size, uint64_t seed = 0);

/// 16 lower-case hex digits, most significant first.
std::string HashToHex(uint64_t h);
/// Parses 16 hex digits; false when `hex` is not exactly that.
bool HexToHash(const std::string& hex, uint64_t* h);

}  // namespace mapkeep::storage
