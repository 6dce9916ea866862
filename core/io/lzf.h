#pragma once
// LZF (the liblzf format PCL uses for binary_compressed PCD). Written from the format
// description: a stream of runs, each starting with a control byte c:
//   c < 32: a literal run of c + 1 bytes follows;
//   else:   a back-reference, length L = c >> 5 (+ next byte when L == 7) + 2, offset
//           ((c & 31) << 8 | next byte) + 1 bytes back in the output.

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "core/common/status.h"

namespace mapkeep::io {

/// Compresses `size` bytes; the output is never longer than size + size / 32 + 1.
std::vector<uint8_t> LzfCompress(const uint8_t* data, size_t size);

/// Decompresses into exactly `out_size` bytes (bounds-checked: a corrupt stream, a reference
/// before the start, or an output size mismatch gives kCorruption naming `name`).
Status LzfDecompress(const uint8_t* in, size_t in_size, uint8_t* out, size_t out_size,
                     const std::string& name);

}  // namespace mapkeep::io
