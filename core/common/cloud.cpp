#include "core/common/cloud.h"

#include <array>
#include <cmath>
#include <sstream>

#include "core/common/parallel.h"

namespace mapkeep {

const char* ChangeClassName(ChangeClass c) {
  switch (c) {
    case ChangeClass::kUnknown: return "unknown";
    case ChangeClass::kPreviouslyExplored: return "previously_explored";
    case ChangeClass::kNewlyExplored: return "newly_explored";
    case ChangeClass::kCoExisting: return "co_existing";
    case ChangeClass::kObsolete: return "obsolete";
    case ChangeClass::kEmerging: return "emerging";
  }
  return "invalid";
}

const char* FieldName(Field f) {
  switch (f) {
    case Field::kIntensity: return "intensity";
    case Field::kLabel: return "label";
    case Field::kInstance: return "instance";
    case Field::kConfidence: return "confidence";
    case Field::kTimestamp: return "timestamp";
    case Field::kChange: return "change";
    case Field::kFirstSeen: return "first_seen";
    case Field::kLastSeen: return "last_seen";
    case Field::kScanIndex: return "scan_index";
  }
  return "invalid";
}

std::span<const Field> AllFields() {
  static constexpr std::array<Field, 9> kFields = {
      Field::kIntensity, Field::kLabel,    Field::kInstance, Field::kConfidence, Field::kTimestamp,
      Field::kChange,    Field::kFirstSeen, Field::kLastSeen, Field::kScanIndex};
  return kFields;
}

namespace {

// Calls fn(field, vector&) for every optional field array of `c`.
template <typename Cloud, typename Fn>
void ForEachField(Cloud& c, Fn&& fn) {
  fn(Field::kIntensity, c.intensity);
  fn(Field::kLabel, c.label);
  fn(Field::kInstance, c.instance);
  fn(Field::kConfidence, c.confidence);
  fn(Field::kTimestamp, c.timestamp);
  fn(Field::kChange, c.change);
  fn(Field::kFirstSeen, c.first_seen);
  fn(Field::kLastSeen, c.last_seen);
  fn(Field::kScanIndex, c.scan_index);
}

template <typename V>
typename V::value_type DefaultFor(Field f) {
  if (f == Field::kConfidence) return static_cast<typename V::value_type>(1);
  return typename V::value_type{};
}

// Same ForEachField over two clouds in lockstep.
template <typename Fn>
void ForEachFieldPair(PointCloud& a, const PointCloud& b, Fn&& fn) {
  fn(Field::kIntensity, a.intensity, b.intensity);
  fn(Field::kLabel, a.label, b.label);
  fn(Field::kInstance, a.instance, b.instance);
  fn(Field::kConfidence, a.confidence, b.confidence);
  fn(Field::kTimestamp, a.timestamp, b.timestamp);
  fn(Field::kChange, a.change, b.change);
  fn(Field::kFirstSeen, a.first_seen, b.first_seen);
  fn(Field::kLastSeen, a.last_seen, b.last_seen);
  fn(Field::kScanIndex, a.scan_index, b.scan_index);
}

template <typename Index>
PointCloud SelectImpl(const PointCloud& src, std::span<const Index> indices) {
  PointCloud out;
  out.points.resize(indices.size());
  ForEachFieldPair(out, src, [&](Field, auto& dst, const auto& from) {
    if (!from.empty()) dst.resize(indices.size());
  });
  // A gather of every field, on all cores in contiguous chunks: the static and delta clouds of
  // a session (millions of points, nine fields) were ~5% of its processing, all on one thread.
  ParallelFor(indices.size(), [&](size_t b, size_t e) {
    for (size_t k = b; k < e; ++k) out.points[k] = src.points[indices[k]];
    ForEachFieldPair(out, src, [&](Field, auto& dst, const auto& from) {
      if (from.empty()) return;
      for (size_t k = b; k < e; ++k) dst[k] = from[indices[k]];
    });
  }, 0, /*min_per_thread=*/65536);
  return out;
}

}  // namespace

FieldMask PointCloud::fields() const {
  FieldMask mask = 0;
  ForEachField(*this, [&](Field f, const auto& v) {
    if (!v.empty()) mask |= static_cast<FieldMask>(f);
  });
  return mask;
}

void PointCloud::AddFields(FieldMask mask) {
  const size_t n = size();
  ForEachField(*this, [&](Field f, auto& v) {
    if (HasField(mask, f) && v.empty()) v.assign(n, DefaultFor<std::decay_t<decltype(v)>>(f));
  });
}

void PointCloud::RemoveFields(FieldMask mask) {
  ForEachField(*this, [&](Field f, auto& v) {
    if (HasField(mask, f)) {
      v.clear();
      v.shrink_to_fit();
    }
  });
}

void PointCloud::Resize(size_t n) {
  points.resize(n, Eigen::Vector3f::Zero());
  ForEachField(*this, [&](Field f, auto& v) {
    if (!v.empty()) v.resize(n, DefaultFor<std::decay_t<decltype(v)>>(f));
  });
}

void PointCloud::Reserve(size_t n) {
  points.reserve(n);
  ForEachField(*this, [&](Field, auto& v) {
    if (!v.empty()) v.reserve(n);
  });
}

void PointCloud::Clear() {
  points.clear();
  ForEachField(*this, [&](Field, auto& v) { v.clear(); });
}

void PointCloud::Append(const PointCloud& other) {
  const size_t n0 = size();
  const size_t n1 = other.size();
  const bool this_was_empty = n0 == 0 && fields() == 0;
  points.insert(points.end(), other.points.begin(), other.points.end());
  ForEachFieldPair(*this, other, [&](Field f, auto& dst, const auto& src) {
    using V = std::decay_t<decltype(dst)>;
    const auto def = DefaultFor<V>(f);
    if (dst.empty() && src.empty()) return;
    if (dst.empty() && !this_was_empty) dst.assign(n0, def);
    if (src.empty()) {
      dst.resize(n0 + n1, def);
    } else {
      dst.insert(dst.end(), src.begin(), src.end());
    }
  });
}

void PointCloud::PushBackFrom(const PointCloud& other, size_t i) {
  points.push_back(other.points[i]);
  ForEachFieldPair(*this, other, [&](Field, auto& dst, const auto& src) {
    if (!src.empty()) dst.push_back(src[i]);
  });
}

PointCloud PointCloud::Select(std::span<const size_t> indices) const {
  return SelectImpl(*this, indices);
}
PointCloud PointCloud::Select(std::span<const uint32_t> indices) const {
  return SelectImpl(*this, indices);
}

PointCloud PointCloud::Filter(std::span<const uint8_t> keep) const {
  std::vector<uint32_t> idx;
  idx.reserve(keep.size());
  for (size_t i = 0; i < keep.size() && i < size(); ++i)
    if (keep[i]) idx.push_back(static_cast<uint32_t>(i));
  return SelectImpl(*this, std::span<const uint32_t>(idx));
}

std::string PointCloud::Validate() const {
  std::ostringstream err;
  ForEachField(*this, [&](Field f, const auto& v) {
    if (!v.empty() && v.size() != points.size() && err.tellp() == 0)
      err << FieldName(f) << " has " << v.size() << " entries, points " << points.size();
  });
  return err.str();
}

size_t PointCloud::RemoveNonFinite() {
  std::vector<uint8_t> keep(size());
  size_t removed = 0;
  for (size_t i = 0; i < size(); ++i) {
    keep[i] = points[i].allFinite() ? 1 : 0;
    removed += keep[i] ? 0 : 1;
  }
  if (removed > 0) *this = Filter(keep);
  return removed;
}

Eigen::AlignedBox3f PointCloud::Bounds() const {
  Eigen::AlignedBox3f box;  // empty
  for (const auto& p : points) box.extend(p);
  return box;
}

void TransformInPlace(PointCloud& cloud, const Eigen::Isometry3d& T_dst_src) {
  const Eigen::Matrix3f R = T_dst_src.linear().cast<float>();
  const Eigen::Vector3d t = T_dst_src.translation();
  // Rotate in float, translate in double-then-float so large offsets keep precision.
  for (auto& p : cloud.points) {
    const Eigen::Vector3d q = (R * p).cast<double>() + t;
    p = q.cast<float>();
  }
}

PointCloud Transformed(const PointCloud& cloud, const Eigen::Isometry3d& T_dst_src) {
  PointCloud out = cloud;
  TransformInPlace(out, T_dst_src);
  return out;
}

}  // namespace mapkeep
