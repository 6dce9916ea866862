#pragma once
// The blob file format (docs/storage_format.md, "Blob files"): an 80-byte self-describing
// header followed by a payload. Blobs hold point tiles, delta logs and opaque bytes
// (attachments). Content address = XXH64 of the whole file (header + payload).
//
// The decoders take untrusted bytes: they never trust a size field (every size is checked
// against the buffer and against the limits before anything is allocated), verify both
// checksums before decompressing, and return Corruption naming the problem. They never throw.

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::storage {

inline constexpr char kBlobMagic[4] = {'M', 'K', 'B', 'L'};
inline constexpr uint16_t kBlobFormatVersion = 1;
inline constexpr size_t kBlobHeaderSize = 80;

enum class BlobKind : uint16_t {
  kPoints = 1,  // a point cloud: positions relative to `origin`, fields by mask
  kBytes = 2,   // opaque bytes (attachments)
};

enum class BlobCodec : uint32_t {
  kNone = 0,  // payload stored as is
  kZstd = 1,  // payload is one zstd frame
};

struct BlobHeader {
  uint16_t format_version = kBlobFormatVersion;
  BlobKind kind = BlobKind::kPoints;
  BlobCodec codec = BlobCodec::kZstd;
  FieldMask field_mask = 0;      // kPoints only (core/common/cloud.h Field bits)
  uint64_t point_count = 0;      // kPoints only
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // kPoints: positions are float32 deltas
  uint64_t uncompressed_size = 0;
  uint64_t payload_size = 0;     // bytes after the header, exactly
  uint64_t payload_checksum = 0; // XXH64 of the stored payload
};

struct DecodeLimits {
  /// Largest payload (uncompressed) accepted; guards allocation on hostile input.
  uint64_t max_uncompressed_bytes = uint64_t{4} << 30;
};

struct EncodeOptions {
  BlobCodec codec = BlobCodec::kZstd;
  int zstd_level = 3;
};

/// Bytes per point for the positions plus the fields in `mask` (0 for unknown bits).
size_t BytesPerPoint(FieldMask mask);

/// Encodes `cloud` (positions in the map frame) with positions stored as float32 deltas from
/// `origin` (double). Payload before compression: SoA arrays dx, dy, dz, then each present
/// field in Field bit order, each array byte-shuffled (byte plane 0 of all elements, then
/// plane 1, ...) for better compression. InvalidArgument when the cloud is inconsistent.
Result<std::vector<uint8_t>> EncodePointBlob(const PointCloud& cloud,
                                             const Eigen::Vector3d& origin,
                                             const EncodeOptions& options = {});
Result<std::vector<uint8_t>> EncodeBytesBlob(std::span<const uint8_t> bytes,
                                             const EncodeOptions& options = {});

/// Parses and validates the header only (magic, version, header checksum, kind, codec,
/// field bits, size consistency with `size`).
Result<BlobHeader> ParseBlobHeader(const uint8_t* data, size_t size,
                                   const DecodeLimits& limits = {});
/// Full validation (header + payload checksum) without decoding into a cloud.
Status VerifyBlob(const uint8_t* data, size_t size, const DecodeLimits& limits = {});

/// Decodes a kPoints blob; positions are returned in the map frame (origin + delta, rounded to
/// float32; bit-identical to what was encoded whenever origin - position is exact in float32,
/// which holds for tile origins at multiples of the tile size).
Result<PointCloud> DecodePointBlob(const uint8_t* data, size_t size,
                                   const DecodeLimits& limits = {});
/// Decodes a kPoints blob into points [offset, offset + point_count) of `out`, which must
/// already have that many points and every field of the blob (other fields are untouched).
Status DecodePointBlobInto(const uint8_t* data, size_t size, const DecodeLimits& limits,
                           PointCloud* out, size_t offset);
Result<std::vector<uint8_t>> DecodeBytesBlob(const uint8_t* data, size_t size,
                                             const DecodeLimits& limits = {});

}  // namespace mapkeep::storage
