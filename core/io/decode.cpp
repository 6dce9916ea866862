// Field mapping and column decoding shared by the PCD, PLY and LAS readers.

#include <algorithm>
#include <cmath>
#include <limits>
#include <type_traits>

#include "core/io/io_internal.h"

namespace mapkeep::io::internal {
namespace {

template <typename S, bool kSwap>
inline S Load(const uint8_t* p) {
  if constexpr (!kSwap || sizeof(S) == 1) {
    S v;
    std::memcpy(&v, p, sizeof(S));
    return v;
  } else {
    uint8_t b[sizeof(S)];
    for (size_t k = 0; k < sizeof(S); ++k) b[k] = p[sizeof(S) - 1 - k];
    S v;
    std::memcpy(&v, b, sizeof(S));
    return v;
  }
}

// Saturating conversion to an unsigned integer type; NaN and negatives give 0.
template <typename U, typename S>
inline U ToUnsigned(S v) {
  constexpr auto kMax = std::numeric_limits<U>::max();
  if constexpr (std::is_floating_point_v<S>) {
    if (!(v >= S(0))) return 0;
    if (v >= static_cast<S>(kMax)) return kMax;
    return static_cast<U>(v);
  } else if constexpr (std::is_signed_v<S>) {
    if (v < 0) return 0;
    if (static_cast<uint64_t>(v) > kMax) return kMax;
    return static_cast<U>(v);
  } else {
    if (static_cast<uint64_t>(v) > kMax) return kMax;
    return static_cast<U>(v);
  }
}

template <typename S, bool kSwap>
void DecodeTyped(const uint8_t* p, size_t n, size_t stride, Target target, bool split_instance,
                 PointCloud* c) {
  auto at = [&](size_t i) { return Load<S, kSwap>(p + i * stride); };
  switch (target) {
    case Target::kX:
      for (size_t i = 0; i < n; ++i) c->points[i].x() = static_cast<float>(at(i));
      break;
    case Target::kY:
      for (size_t i = 0; i < n; ++i) c->points[i].y() = static_cast<float>(at(i));
      break;
    case Target::kZ:
      for (size_t i = 0; i < n; ++i) c->points[i].z() = static_cast<float>(at(i));
      break;
    case Target::kIntensity:
      for (size_t i = 0; i < n; ++i) c->intensity[i] = static_cast<float>(at(i));
      break;
    case Target::kLabel:
      if constexpr (std::is_integral_v<S>) {
        for (size_t i = 0; i < n; ++i) {
          const uint32_t u = ToUnsigned<uint32_t>(at(i));
          c->label[i] = static_cast<uint16_t>(u & 0xFFFFu);
          if (split_instance) c->instance[i] = u >> 16;
        }
      } else {
        for (size_t i = 0; i < n; ++i) c->label[i] = ToUnsigned<uint16_t>(at(i));
      }
      break;
    case Target::kClass:
      for (size_t i = 0; i < n; ++i) c->label[i] = ToUnsigned<uint16_t>(at(i));
      break;
    case Target::kInstance:
      for (size_t i = 0; i < n; ++i) c->instance[i] = ToUnsigned<uint32_t>(at(i));
      break;
    case Target::kConfidence:
      for (size_t i = 0; i < n; ++i) c->confidence[i] = static_cast<float>(at(i));
      break;
    case Target::kTimestamp:
      if constexpr (std::is_integral_v<S> && sizeof(S) == 8) {
        for (size_t i = 0; i < n; ++i) c->timestamp[i] = static_cast<double>(at(i)) * 1e-9;
      } else {
        for (size_t i = 0; i < n; ++i) c->timestamp[i] = static_cast<double>(at(i));
      }
      break;
    case Target::kChange:
      for (size_t i = 0; i < n; ++i) c->change[i] = ToUnsigned<uint8_t>(at(i));
      break;
    case Target::kFirstSeen:
      for (size_t i = 0; i < n; ++i) c->first_seen[i] = ToUnsigned<uint32_t>(at(i));
      break;
    case Target::kLastSeen:
      for (size_t i = 0; i < n; ++i) c->last_seen[i] = ToUnsigned<uint32_t>(at(i));
      break;
    case Target::kScanIndex:
      for (size_t i = 0; i < n; ++i) c->scan_index[i] = ToUnsigned<uint32_t>(at(i));
      break;
    case Target::kNone:
      break;
  }
}

template <bool kSwap>
void DecodeColumn(const uint8_t* p, size_t n, const Column& col, bool split, PointCloud* c) {
  switch (col.type) {
    case Scalar::kI8: DecodeTyped<int8_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kU8: DecodeTyped<uint8_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kI16: DecodeTyped<int16_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kU16: DecodeTyped<uint16_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kI32: DecodeTyped<int32_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kU32: DecodeTyped<uint32_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kI64: DecodeTyped<int64_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kU64: DecodeTyped<uint64_t, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kF32: DecodeTyped<float, kSwap>(p, n, col.stride, col.target, split, c); break;
    case Scalar::kF64: DecodeTyped<double, kSwap>(p, n, col.stride, col.target, split, c); break;
  }
}

}  // namespace

size_t ScalarSize(Scalar s) {
  switch (s) {
    case Scalar::kI8: case Scalar::kU8: return 1;
    case Scalar::kI16: case Scalar::kU16: return 2;
    case Scalar::kI32: case Scalar::kU32: case Scalar::kF32: return 4;
    case Scalar::kI64: case Scalar::kU64: case Scalar::kF64: return 8;
  }
  return 0;
}

bool ScalarIsInteger(Scalar s) { return s != Scalar::kF32 && s != Scalar::kF64; }

Target TargetForName(std::string_view raw) {
  const std::string n = Lower(raw);
  if (n == "x") return Target::kX;
  if (n == "y") return Target::kY;
  if (n == "z") return Target::kZ;
  if (n == "intensity" || n == "reflectivity" || n == "scalar_intensity") return Target::kIntensity;
  if (n == "label") return Target::kLabel;
  if (n == "class" || n == "classification" || n == "scalar_classification" ||
      n == "scalar_label")
    return Target::kClass;
  if (n == "instance") return Target::kInstance;
  if (n == "confidence" || n == "score") return Target::kConfidence;
  if (n == "t" || n == "time" || n == "timestamp" || n == "gps_time" || n == "scalar_gpstime")
    return Target::kTimestamp;
  if (n == "change") return Target::kChange;
  if (n == "first_seen") return Target::kFirstSeen;
  if (n == "last_seen") return Target::kLastSeen;
  if (n == "scan_index") return Target::kScanIndex;
  return Target::kNone;
}

void EnsureTarget(Target target, PointCloud* c) {
  const size_t n = c->size();
  switch (target) {
    case Target::kIntensity: if (c->intensity.empty()) AllocateFilled(&c->intensity, n, decltype(c->intensity)::value_type(0.0f)); break;
    case Target::kLabel:
    case Target::kClass: if (c->label.empty()) AllocateFilled(&c->label, n, uint16_t{0}); break;
    case Target::kInstance: if (c->instance.empty()) AllocateFilled(&c->instance, n, decltype(c->instance)::value_type(0)); break;
    case Target::kConfidence: if (c->confidence.empty()) AllocateFilled(&c->confidence, n, decltype(c->confidence)::value_type(1.0f)); break;
    case Target::kTimestamp: if (c->timestamp.empty()) AllocateFilled(&c->timestamp, n, decltype(c->timestamp)::value_type(0.0)); break;
    case Target::kChange: if (c->change.empty()) AllocateFilled(&c->change, n, decltype(c->change)::value_type(0)); break;
    case Target::kFirstSeen: if (c->first_seen.empty()) AllocateFilled(&c->first_seen, n, decltype(c->first_seen)::value_type(0)); break;
    case Target::kLastSeen: if (c->last_seen.empty()) AllocateFilled(&c->last_seen, n, decltype(c->last_seen)::value_type(0)); break;
    case Target::kScanIndex: if (c->scan_index.empty()) AllocateFilled(&c->scan_index, n, decltype(c->scan_index)::value_type(0)); break;
    default: break;
  }
}

void DecodeColumns(const uint8_t* base, size_t n, const std::vector<Column>& columns,
                   PointCloud* c) {
  bool has_instance_column = false;
  for (const Column& col : columns) has_instance_column |= col.target == Target::kInstance;
  // Fast path: x y z float32 little endian, adjacent, same stride.
  const Column* cx = nullptr;
  const Column* cy = nullptr;
  const Column* cz = nullptr;
  for (const Column& col : columns) {
    if (col.target == Target::kX) cx = &col;
    if (col.target == Target::kY) cy = &col;
    if (col.target == Target::kZ) cz = &col;
  }
  const bool fast_xyz = cx && cy && cz && cx->type == Scalar::kF32 && cy->type == Scalar::kF32 &&
                        cz->type == Scalar::kF32 && !cx->big_endian && !cy->big_endian &&
                        !cz->big_endian && cy->offset == cx->offset + 4 &&
                        cz->offset == cx->offset + 8 && cx->stride == cy->stride &&
                        cx->stride == cz->stride;
  if (fast_xyz) {
    const uint8_t* p = base + cx->offset;
    const size_t stride = cx->stride;
    for (size_t i = 0; i < n; ++i) std::memcpy(c->points[i].data(), p + i * stride, 12);
  }
  bool split = false;
  for (const Column& col : columns) {
    if (col.target == Target::kNone) continue;
    if (fast_xyz && (&col == cx || &col == cy || &col == cz)) continue;
    EnsureTarget(col.target, c);
    const bool split_here = col.target == Target::kLabel && ScalarIsInteger(col.type) &&
                            ScalarSize(col.type) >= 4 && !has_instance_column;
    if (split_here) {
      EnsureTarget(Target::kInstance, c);
      split = true;
    }
    if (col.big_endian)
      DecodeColumn<true>(base + col.offset, n, col, split_here, c);
    else
      DecodeColumn<false>(base + col.offset, n, col, split_here, c);
  }
  if (split && std::all_of(c->instance.begin(), c->instance.end(), [](uint32_t v) { return v == 0; }))
    c->RemoveFields(static_cast<FieldMask>(Field::kInstance));
}

void StoreValue(Target target, size_t i, double v, bool is_int64, PointCloud* c) {
  auto u32 = [](double d) { return ToUnsigned<uint32_t>(d); };
  switch (target) {
    case Target::kX: c->points[i].x() = static_cast<float>(v); break;
    case Target::kY: c->points[i].y() = static_cast<float>(v); break;
    case Target::kZ: c->points[i].z() = static_cast<float>(v); break;
    case Target::kIntensity: c->intensity[i] = static_cast<float>(v); break;
    case Target::kLabel: {
      const uint32_t u = u32(v);
      c->label[i] = static_cast<uint16_t>(u & 0xFFFFu);
      if (!c->instance.empty() && (u >> 16) != 0) c->instance[i] = u >> 16;
      break;
    }
    case Target::kClass: c->label[i] = ToUnsigned<uint16_t>(v); break;
    case Target::kInstance: c->instance[i] = u32(v); break;
    case Target::kConfidence: c->confidence[i] = static_cast<float>(v); break;
    case Target::kTimestamp: c->timestamp[i] = is_int64 ? v * 1e-9 : v; break;
    case Target::kChange: c->change[i] = ToUnsigned<uint8_t>(v); break;
    case Target::kFirstSeen: c->first_seen[i] = u32(v); break;
    case Target::kLastSeen: c->last_seen[i] = u32(v); break;
    case Target::kScanIndex: c->scan_index[i] = u32(v); break;
    case Target::kNone: break;
  }
}

void FinishCloud(PointCloud* cloud, ReadReport* report, const DecodeOptions& opts) {
  if (report) report->points_in_file = cloud->size();
  size_t dropped = 0;
  if (!opts.keep_non_finite) {
    bool any = false;
    for (const auto& p : cloud->points) any |= !p.allFinite();
    if (any) dropped = cloud->RemoveNonFinite();
  }
  if (report) report->dropped_non_finite = dropped;
}

}  // namespace mapkeep::io::internal
