// Record packing and text formatting shared by the PCD and PLY writers.

#include <charconv>

#include "core/io/io_internal.h"

namespace mapkeep::io::internal {
namespace {

template <typename T>
inline void Put(uint8_t* p, T v, bool big_endian) {
  if (!big_endian) {
    std::memcpy(p, &v, sizeof(T));
  } else {
    uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    for (size_t k = 0; k < sizeof(T); ++k) p[k] = b[sizeof(T) - 1 - k];
  }
}

// Calls fn(vector) with the cloud array of a non-xyz field.
template <typename Fn>
void WithField(const PointCloud& c, Field f, Fn&& fn) {
  switch (f) {
    case Field::kIntensity: fn(c.intensity); break;
    case Field::kLabel: fn(c.label); break;
    case Field::kInstance: fn(c.instance); break;
    case Field::kConfidence: fn(c.confidence); break;
    case Field::kTimestamp: fn(c.timestamp); break;
    case Field::kChange: fn(c.change); break;
    case Field::kFirstSeen: fn(c.first_seen); break;
    case Field::kLastSeen: fn(c.last_seen); break;
    case Field::kScanIndex: fn(c.scan_index); break;
  }
}

// Writes field f for all points: value i goes to dst + i * stride.
void PackField(const PointCloud& c, const OutField& f, uint8_t* dst, size_t stride, bool be) {
  const size_t n = c.size();
  if (f.axis >= 0) {
    for (size_t i = 0; i < n; ++i) Put<float>(dst + i * stride, c.points[i][f.axis], be);
    return;
  }
  WithField(c, f.field, [&](const auto& v) {
    using T = typename std::decay_t<decltype(v)>::value_type;
    if (f.field == Field::kLabel) {  // uint16 class written as uint32
      for (size_t i = 0; i < n; ++i) Put<uint32_t>(dst + i * stride, v[i], be);
    } else {
      for (size_t i = 0; i < n; ++i) Put<T>(dst + i * stride, v[i], be);
    }
  });
}

}  // namespace

std::vector<OutField> OutFieldsFor(const PointCloud& cloud) {
  std::vector<OutField> out = {{"x", Scalar::kF32, Field::kScanIndex, 0},
                               {"y", Scalar::kF32, Field::kScanIndex, 1},
                               {"z", Scalar::kF32, Field::kScanIndex, 2}};
  for (Field f : AllFields()) {
    if (!cloud.has(f)) continue;
    Scalar t = Scalar::kU32;
    switch (f) {
      case Field::kIntensity: case Field::kConfidence: t = Scalar::kF32; break;
      case Field::kTimestamp: t = Scalar::kF64; break;
      case Field::kChange: t = Scalar::kU8; break;
      default: t = Scalar::kU32; break;
    }
    out.push_back({FieldName(f), t, f, -1});
  }
  return out;
}

size_t RecordSize(const std::vector<OutField>& fields) {
  size_t s = 0;
  for (const auto& f : fields) s += ScalarSize(f.type);
  return s;
}

void PackRecords(const PointCloud& cloud, const std::vector<OutField>& fields, uint8_t* dst,
                 bool big_endian) {
  const size_t rs = RecordSize(fields);
  const size_t n = cloud.size();
  size_t off = 0;
  size_t k0 = 0;
  if (!big_endian && fields.size() >= 3) {  // x y z in one copy per point
    for (size_t i = 0; i < n; ++i) std::memcpy(dst + i * rs, cloud.points[i].data(), 12);
    off = 12;
    k0 = 3;
  }
  for (size_t k = k0; k < fields.size(); ++k) {
    PackField(cloud, fields[k], dst + off, rs, big_endian);
    off += ScalarSize(fields[k].type);
  }
}

void PackColumnMajor(const PointCloud& cloud, const std::vector<OutField>& fields, uint8_t* dst) {
  size_t off = 0;
  for (const auto& f : fields) {
    const size_t s = ScalarSize(f.type);
    PackField(cloud, f, dst + off, s, false);
    off += s * cloud.size();
  }
}

void AppendAscii(const PointCloud& c, const OutField& f, size_t i, std::string* out) {
  char buf[64];
  std::to_chars_result r{};
  if (f.axis >= 0) {
    r = std::to_chars(buf, buf + sizeof(buf), c.points[i][f.axis]);
  } else {
    WithField(c, f.field, [&](const auto& v) {
      using T = typename std::decay_t<decltype(v)>::value_type;
      if constexpr (std::is_same_v<T, uint8_t> || std::is_same_v<T, uint16_t>)
        r = std::to_chars(buf, buf + sizeof(buf), static_cast<uint32_t>(v[i]));
      else
        r = std::to_chars(buf, buf + sizeof(buf), v[i]);
    });
  }
  out->append(buf, r.ptr);
}

}  // namespace mapkeep::io::internal
