#include "storage/blob_format.h"

#include <zstd.h>

#include <cstring>
#include <string>

#include "storage/hash.h"

namespace mapkeep::storage {
namespace {

template <typename T>
void Put(uint8_t* p, T v) {
  std::memcpy(p, &v, sizeof(T));
}
template <typename T>
T Get(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

size_t FieldElementSize(Field f) {
  switch (f) {
    case Field::kIntensity: return sizeof(float);
    case Field::kLabel: return sizeof(uint16_t);
    case Field::kInstance: return sizeof(uint32_t);
    case Field::kConfidence: return sizeof(float);
    case Field::kTimestamp: return sizeof(double);
    case Field::kChange: return sizeof(uint8_t);
    case Field::kFirstSeen: return sizeof(uint32_t);
    case Field::kLastSeen: return sizeof(uint32_t);
    case Field::kScanIndex: return sizeof(uint32_t);
  }
  return 0;
}

// Pointer to a field's array (resized to n when `resize`), as bytes.
uint8_t* FieldData(PointCloud& c, Field f, size_t n) {
  switch (f) {
    case Field::kIntensity: c.intensity.resize(n); return reinterpret_cast<uint8_t*>(c.intensity.data());
    case Field::kLabel: c.label.resize(n); return reinterpret_cast<uint8_t*>(c.label.data());
    case Field::kInstance: c.instance.resize(n); return reinterpret_cast<uint8_t*>(c.instance.data());
    case Field::kConfidence: c.confidence.resize(n); return reinterpret_cast<uint8_t*>(c.confidence.data());
    case Field::kTimestamp: c.timestamp.resize(n); return reinterpret_cast<uint8_t*>(c.timestamp.data());
    case Field::kChange: c.change.resize(n); return c.change.data();
    case Field::kFirstSeen: c.first_seen.resize(n); return reinterpret_cast<uint8_t*>(c.first_seen.data());
    case Field::kLastSeen: c.last_seen.resize(n); return reinterpret_cast<uint8_t*>(c.last_seen.data());
    case Field::kScanIndex: c.scan_index.resize(n); return reinterpret_cast<uint8_t*>(c.scan_index.data());
  }
  return nullptr;
}
const uint8_t* FieldDataConst(const PointCloud& c, Field f) {
  switch (f) {
    case Field::kIntensity: return reinterpret_cast<const uint8_t*>(c.intensity.data());
    case Field::kLabel: return reinterpret_cast<const uint8_t*>(c.label.data());
    case Field::kInstance: return reinterpret_cast<const uint8_t*>(c.instance.data());
    case Field::kConfidence: return reinterpret_cast<const uint8_t*>(c.confidence.data());
    case Field::kTimestamp: return reinterpret_cast<const uint8_t*>(c.timestamp.data());
    case Field::kChange: return c.change.data();
    case Field::kFirstSeen: return reinterpret_cast<const uint8_t*>(c.first_seen.data());
    case Field::kLastSeen: return reinterpret_cast<const uint8_t*>(c.last_seen.data());
    case Field::kScanIndex: return reinterpret_cast<const uint8_t*>(c.scan_index.data());
  }
  return nullptr;
}

// Byte shuffle of n elements of `elem` bytes: out[b*n + i] = in[i*elem + b]. Loops run over i
// with all byte planes at once so both sides stream sequentially.
template <size_t E>
void ShuffleT(const uint8_t* in, size_t n, uint8_t* out) {
  for (size_t i = 0; i < n; ++i) {
    for (size_t b = 0; b < E; ++b) out[b * n + i] = in[i * E + b];
  }
}
template <size_t E>
void UnshuffleT(const uint8_t* in, size_t n, uint8_t* out) {
  for (size_t i = 0; i < n; ++i) {
    for (size_t b = 0; b < E; ++b) out[i * E + b] = in[b * n + i];
  }
}
void Shuffle(const uint8_t* in, size_t n, size_t elem, uint8_t* out) {
  switch (elem) {
    case 1: std::memcpy(out, in, n); return;
    case 2: ShuffleT<2>(in, n, out); return;
    case 4: ShuffleT<4>(in, n, out); return;
    case 8: ShuffleT<8>(in, n, out); return;
    default:
      for (size_t b = 0; b < elem; ++b) {
        for (size_t i = 0; i < n; ++i) out[b * n + i] = in[i * elem + b];
      }
  }
}
void Unshuffle(const uint8_t* in, size_t n, size_t elem, uint8_t* out) {
  switch (elem) {
    case 1: std::memcpy(out, in, n); return;
    case 2: UnshuffleT<2>(in, n, out); return;
    case 4: UnshuffleT<4>(in, n, out); return;
    case 8: UnshuffleT<8>(in, n, out); return;
    default:
      for (size_t b = 0; b < elem; ++b) {
        for (size_t i = 0; i < n; ++i) out[i * elem + b] = in[b * n + i];
      }
  }
}

Result<std::vector<uint8_t>> Finish(BlobHeader h, std::vector<uint8_t> raw,
                                    const EncodeOptions& options) {
  std::vector<uint8_t> out;
  h.uncompressed_size = raw.size();
  h.codec = options.codec;
  if (options.codec == BlobCodec::kZstd) {
    const size_t bound = ZSTD_compressBound(raw.size());
    out.resize(kBlobHeaderSize + bound);
    const size_t n = ZSTD_compress(out.data() + kBlobHeaderSize, bound, raw.data(), raw.size(),
                                   options.zstd_level);
    if (ZSTD_isError(n)) {
      return Status::Internal(std::string("zstd compression failed: ") + ZSTD_getErrorName(n));
    }
    out.resize(kBlobHeaderSize + n);
  } else if (options.codec == BlobCodec::kNone) {
    out.resize(kBlobHeaderSize + raw.size());
    if (!raw.empty()) std::memcpy(out.data() + kBlobHeaderSize, raw.data(), raw.size());
  } else {
    return Status::InvalidArgument("unknown blob codec");
  }
  h.payload_size = out.size() - kBlobHeaderSize;
  h.payload_checksum = Hash64(out.data() + kBlobHeaderSize, h.payload_size);
  uint8_t* p = out.data();
  std::memcpy(p, kBlobMagic, 4);
  Put<uint16_t>(p + 4, h.format_version);
  Put<uint16_t>(p + 6, static_cast<uint16_t>(h.kind));
  Put<uint32_t>(p + 8, static_cast<uint32_t>(h.codec));
  Put<uint32_t>(p + 12, h.field_mask);
  Put<uint64_t>(p + 16, h.point_count);
  Put<double>(p + 24, h.origin.x());
  Put<double>(p + 32, h.origin.y());
  Put<double>(p + 40, h.origin.z());
  Put<uint64_t>(p + 48, h.uncompressed_size);
  Put<uint64_t>(p + 56, h.payload_size);
  Put<uint64_t>(p + 64, h.payload_checksum);
  Put<uint64_t>(p + 72, Hash64(p, 72));
  return out;
}

// Validated payload, decompressed into `raw` (resized; capacity re-used across calls).
Status Payload(const uint8_t* data, const BlobHeader& h, std::vector<uint8_t>& raw) {
  const uint8_t* payload = data + kBlobHeaderSize;
  if (Hash64(payload, h.payload_size) != h.payload_checksum) {
    return Status::Corruption("blob payload checksum mismatch");
  }
  if (h.codec == BlobCodec::kNone) {
    raw.assign(payload, payload + h.payload_size);
    return Status::Ok();
  }
  const unsigned long long content = ZSTD_getFrameContentSize(payload, h.payload_size);
  if (content == ZSTD_CONTENTSIZE_ERROR || content == ZSTD_CONTENTSIZE_UNKNOWN) {
    return Status::Corruption("blob payload is not a zstd frame with a content size");
  }
  if (content != h.uncompressed_size) {
    return Status::Corruption("blob zstd frame holds " + std::to_string(content) +
                              " bytes, header says " + std::to_string(h.uncompressed_size));
  }
  raw.resize(h.uncompressed_size);
  const size_t n = ZSTD_decompress(raw.data(), raw.size(), payload, h.payload_size);
  if (ZSTD_isError(n)) {
    return Status::Corruption(std::string("blob zstd decompression failed: ") +
                              ZSTD_getErrorName(n));
  }
  if (n != h.uncompressed_size) {
    return Status::Corruption("blob decompressed to " + std::to_string(n) + " bytes, expected " +
                              std::to_string(h.uncompressed_size));
  }
  return Status::Ok();
}

uint8_t* FieldPtr(PointCloud& c, Field f) { return const_cast<uint8_t*>(FieldDataConst(c, f)); }
size_t FieldSize(const PointCloud& c, Field f) {
  switch (f) {
    case Field::kIntensity: return c.intensity.size();
    case Field::kLabel: return c.label.size();
    case Field::kInstance: return c.instance.size();
    case Field::kConfidence: return c.confidence.size();
    case Field::kTimestamp: return c.timestamp.size();
    case Field::kChange: return c.change.size();
    case Field::kFirstSeen: return c.first_seen.size();
    case Field::kLastSeen: return c.last_seen.size();
    case Field::kScanIndex: return c.scan_index.size();
  }
  return 0;
}

}  // namespace

size_t BytesPerPoint(FieldMask mask) {
  size_t bytes = 3 * sizeof(float);
  for (Field f : AllFields()) {
    if (HasField(mask, f)) bytes += FieldElementSize(f);
  }
  return bytes;
}

Result<std::vector<uint8_t>> EncodePointBlob(const PointCloud& cloud,
                                             const Eigen::Vector3d& origin,
                                             const EncodeOptions& options) {
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument("cannot encode cloud: " + problem);
  if (!origin.allFinite()) return Status::InvalidArgument("cannot encode cloud: origin not finite");
  const size_t n = cloud.size();
  const FieldMask mask = cloud.fields();
  std::vector<uint8_t> raw(n * BytesPerPoint(mask));
  std::vector<float> tmp(n);
  size_t off = 0;
  for (int axis = 0; axis < 3; ++axis) {
    for (size_t i = 0; i < n; ++i) {
      tmp[i] = static_cast<float>(static_cast<double>(cloud.points[i][axis]) - origin[axis]);
    }
    Shuffle(reinterpret_cast<const uint8_t*>(tmp.data()), n, sizeof(float), raw.data() + off);
    off += n * sizeof(float);
  }
  for (Field f : AllFields()) {
    if (!HasField(mask, f)) continue;
    const size_t e = FieldElementSize(f);
    Shuffle(FieldDataConst(cloud, f), n, e, raw.data() + off);
    off += n * e;
  }
  BlobHeader h;
  h.kind = BlobKind::kPoints;
  h.field_mask = mask;
  h.point_count = n;
  h.origin = origin;
  return Finish(h, std::move(raw), options);
}

Result<std::vector<uint8_t>> EncodeBytesBlob(std::span<const uint8_t> bytes,
                                             const EncodeOptions& options) {
  BlobHeader h;
  h.kind = BlobKind::kBytes;
  return Finish(h, std::vector<uint8_t>(bytes.begin(), bytes.end()), options);
}

Result<BlobHeader> ParseBlobHeader(const uint8_t* data, size_t size, const DecodeLimits& limits) {
  if (data == nullptr || size < kBlobHeaderSize) {
    return Status::Corruption("blob truncated: " + std::to_string(size) +
                              " bytes, the header alone needs " + std::to_string(kBlobHeaderSize));
  }
  if (std::memcmp(data, kBlobMagic, 4) != 0) return Status::Corruption("blob has a bad magic");
  if (Hash64(data, 72) != Get<uint64_t>(data + 72)) {
    return Status::Corruption("blob header checksum mismatch");
  }
  BlobHeader h;
  h.format_version = Get<uint16_t>(data + 4);
  if (h.format_version != kBlobFormatVersion) {
    return Status::Unsupported("blob format version " + std::to_string(h.format_version) +
                               " (this build reads " + std::to_string(kBlobFormatVersion) + ")");
  }
  const uint16_t kind = Get<uint16_t>(data + 6);
  if (kind != 1 && kind != 2) return Status::Corruption("blob kind " + std::to_string(kind) + " unknown");
  h.kind = static_cast<BlobKind>(kind);
  const uint32_t codec = Get<uint32_t>(data + 8);
  if (codec > 1) return Status::Corruption("blob codec " + std::to_string(codec) + " unknown");
  h.codec = static_cast<BlobCodec>(codec);
  h.field_mask = Get<uint32_t>(data + 12);
  h.point_count = Get<uint64_t>(data + 16);
  h.origin = {Get<double>(data + 24), Get<double>(data + 32), Get<double>(data + 40)};
  h.uncompressed_size = Get<uint64_t>(data + 48);
  h.payload_size = Get<uint64_t>(data + 56);
  h.payload_checksum = Get<uint64_t>(data + 64);
  if (h.payload_size != size - kBlobHeaderSize) {
    return Status::Corruption("blob payload is " + std::to_string(size - kBlobHeaderSize) +
                              " bytes, header says " + std::to_string(h.payload_size) +
                              (size - kBlobHeaderSize < h.payload_size ? " (truncated)" : ""));
  }
  if (h.uncompressed_size > limits.max_uncompressed_bytes) {
    return Status::Corruption("blob uncompressed size " + std::to_string(h.uncompressed_size) +
                              " exceeds the limit " + std::to_string(limits.max_uncompressed_bytes));
  }
  if (h.codec == BlobCodec::kNone && h.uncompressed_size != h.payload_size) {
    return Status::Corruption("uncompressed blob: payload and uncompressed sizes differ");
  }
  if (h.kind == BlobKind::kPoints) {
    if ((h.field_mask & ~kAllFields) != 0) {
      return Status::Corruption("blob field mask has unknown bits");
    }
    if (!h.origin.allFinite()) return Status::Corruption("blob origin is not finite");
    const uint64_t bpp = BytesPerPoint(h.field_mask);
    if (h.point_count > h.uncompressed_size / bpp ||
        h.point_count * bpp != h.uncompressed_size) {
      return Status::Corruption("blob: " + std::to_string(h.point_count) + " points of " +
                                std::to_string(bpp) + " bytes do not make " +
                                std::to_string(h.uncompressed_size) + " bytes");
    }
  } else if (h.field_mask != 0 || h.point_count != 0) {
    return Status::Corruption("bytes blob with a field mask or point count");
  }
  return h;
}

Status VerifyBlob(const uint8_t* data, size_t size, const DecodeLimits& limits) {
  MAPKEEP_ASSIGN_OR_RETURN(BlobHeader h, ParseBlobHeader(data, size, limits));
  if (Hash64(data + kBlobHeaderSize, h.payload_size) != h.payload_checksum) {
    return Status::Corruption("blob payload checksum mismatch");
  }
  return Status::Ok();
}

Status DecodePointBlobInto(const uint8_t* data, size_t size, const DecodeLimits& limits,
                           PointCloud* out, size_t offset) {
  MAPKEEP_ASSIGN_OR_RETURN(BlobHeader h, ParseBlobHeader(data, size, limits));
  if (h.kind != BlobKind::kPoints) return Status::InvalidArgument("blob holds bytes, not points");
  const size_t n = h.point_count;
  if (out->size() < offset || out->size() - offset < n) {
    return Status::InvalidArgument("decode target too small");
  }
  for (Field f : AllFields()) {
    if (HasField(h.field_mask, f) && FieldSize(*out, f) != out->size()) {
      return Status::InvalidArgument(std::string("decode target lacks field ") + FieldName(f));
    }
  }
  thread_local std::vector<uint8_t> raw;  // re-used: no fresh pages per tile
  MAPKEEP_RETURN_IF_ERROR(Payload(data, h, raw));
  size_t off = 0;
  for (int axis = 0; axis < 3; ++axis) {
    const uint8_t* planes = raw.data() + off;
    const double o = h.origin[axis];
    for (size_t i = 0; i < n; ++i) {
      const uint8_t b[4] = {planes[i], planes[n + i], planes[2 * n + i], planes[3 * n + i]};
      float d;
      std::memcpy(&d, b, 4);
      out->points[offset + i][axis] = static_cast<float>(o + static_cast<double>(d));
    }
    off += n * sizeof(float);
  }
  for (Field f : AllFields()) {
    if (!HasField(h.field_mask, f)) continue;
    const size_t e = FieldElementSize(f);
    Unshuffle(raw.data() + off, n, e, FieldPtr(*out, f) + offset * e);
    off += n * e;
  }
  return Status::Ok();
}

Result<PointCloud> DecodePointBlob(const uint8_t* data, size_t size, const DecodeLimits& limits) {
  MAPKEEP_ASSIGN_OR_RETURN(BlobHeader h, ParseBlobHeader(data, size, limits));
  if (h.kind != BlobKind::kPoints) return Status::InvalidArgument("blob holds bytes, not points");
  PointCloud cloud(h.point_count);
  for (Field f : AllFields()) {
    if (HasField(h.field_mask, f)) FieldData(cloud, f, h.point_count);
  }
  MAPKEEP_RETURN_IF_ERROR(DecodePointBlobInto(data, size, limits, &cloud, 0));
  return cloud;
}

Result<std::vector<uint8_t>> DecodeBytesBlob(const uint8_t* data, size_t size,
                                             const DecodeLimits& limits) {
  MAPKEEP_ASSIGN_OR_RETURN(BlobHeader h, ParseBlobHeader(data, size, limits));
  if (h.kind != BlobKind::kBytes) return Status::InvalidArgument("blob holds points, not bytes");
  std::vector<uint8_t> out;
  MAPKEEP_RETURN_IF_ERROR(Payload(data, h, out));
  return out;
}

}  // namespace mapkeep::storage
