#pragma once
// PointCloud: mapkeep's structure-of-arrays point cloud.
//
// Positions are float32 xyz in the cloud's frame (the frame is the caller's business and is
// carried in variable names: `cloud_map`, `scan_sensor`). Every optional field is its own
// contiguous array that is either empty (field absent) or exactly size() long. Algorithms read
// only the arrays they need, so passes stream through memory.
//
// Thread safety: none; a const PointCloud may be read from many threads.

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace mapkeep {

/// Per-point change class of ProbPer-LiLo eq. 18-22 (0 = not classified).
enum class ChangeClass : uint8_t {
  kUnknown = 0,
  kPreviouslyExplored = 1,  // seen in the prior only, outside the session's observed region
  kNewlyExplored = 2,       // seen in the session only, outside the prior's observed region
  kCoExisting = 3,          // in both, unchanged
  kObsolete = 4,            // in the prior, observed by the session, gone -> delta map
  kEmerging = 5,            // in the session, observed-free in the prior -> new structure
};
const char* ChangeClassName(ChangeClass c);
inline constexpr int kNumChangeClasses = 6;  // including kUnknown

/// Optional point fields. The bit values are part of storage formats: never renumber.
enum class Field : uint32_t {
  kIntensity = 1u << 0,   // float, sensor units (KITTI: 0..1, Ouster reflectivity: raw)
  kLabel = 1u << 1,       // uint16 SemanticKITTI class id (label & 0xFFFF)
  kInstance = 1u << 2,    // uint32 instance id (0 = none)
  kConfidence = 1u << 3,  // float label confidence in [0, 1]
  kTimestamp = 1u << 4,   // double seconds (session: since started_at)
  kChange = 1u << 5,      // uint8 ChangeClass
  kFirstSeen = 1u << 6,   // uint32 map version that first held the point
  kLastSeen = 1u << 7,    // uint32 map version that last confirmed the point
  kScanIndex = 1u << 8,   // uint32 index of the scan the point came from
};
using FieldMask = uint32_t;
inline constexpr FieldMask operator|(Field a, Field b) {
  return static_cast<FieldMask>(a) | static_cast<FieldMask>(b);
}
inline constexpr FieldMask operator|(FieldMask a, Field b) { return a | static_cast<FieldMask>(b); }
inline constexpr bool HasField(FieldMask mask, Field f) {
  return (mask & static_cast<FieldMask>(f)) != 0;
}
inline constexpr FieldMask kAllFields = 0x1FFu;
/// "intensity", "label", ... (the names used in PCD/PLY files and --json output).
const char* FieldName(Field f);
/// Fields in bit order, for iteration.
std::span<const Field> AllFields();

class PointCloud {
 public:
  PointCloud() = default;
  explicit PointCloud(size_t n) : points(n) {}

  // ---- data (public, like a struct: algorithms index the arrays directly) ----
  std::vector<Eigen::Vector3f> points;
  std::vector<float> intensity;
  std::vector<uint16_t> label;
  std::vector<uint32_t> instance;
  std::vector<float> confidence;
  std::vector<double> timestamp;
  std::vector<uint8_t> change;  // ChangeClass values
  std::vector<uint32_t> first_seen;
  std::vector<uint32_t> last_seen;
  std::vector<uint32_t> scan_index;

  size_t size() const { return points.size(); }
  bool empty() const { return points.empty(); }

  /// Fields that are present (non-empty). Check Validate() for size consistency.
  FieldMask fields() const;
  bool has(Field f) const { return HasField(fields(), f); }
  bool has_intensity() const { return !intensity.empty(); }
  bool has_label() const { return !label.empty(); }
  bool has_instance() const { return !instance.empty(); }
  bool has_confidence() const { return !confidence.empty(); }
  bool has_timestamp() const { return !timestamp.empty(); }
  bool has_change() const { return !change.empty(); }

  /// Adds the fields in `mask` that are absent, filled with `0` (confidence: 1.0).
  void AddFields(FieldMask mask);
  /// Drops the fields in `mask`.
  void RemoveFields(FieldMask mask);
  /// Resizes positions and every present field.
  void Resize(size_t n);
  void Reserve(size_t n);
  void Clear();

  /// Appends `other`. Fields present in only one of the two are added to the result, filled
  /// with defaults for the points of the cloud that lacked them.
  void Append(const PointCloud& other);
  /// Appends point `i` of `other` (which must have the same field set as *this).
  void PushBackFrom(const PointCloud& other, size_t i);
  /// The points at `indices`, with all fields.
  PointCloud Select(std::span<const size_t> indices) const;
  PointCloud Select(std::span<const uint32_t> indices) const;
  /// The points where keep[i] != 0.
  PointCloud Filter(std::span<const uint8_t> keep) const;

  /// Empty string when consistent, else what is wrong ("label has 10 entries, points 12").
  std::string Validate() const;
  /// Removes points with NaN/Inf coordinates; returns how many were removed.
  size_t RemoveNonFinite();

  /// Axis-aligned bounds; min > max when empty.
  Eigen::AlignedBox3f Bounds() const;
};

/// Applies a rigid transform to the positions in place (T_dst_src maps src into dst).
void TransformInPlace(PointCloud& cloud, const Eigen::Isometry3d& T_dst_src);
PointCloud Transformed(const PointCloud& cloud, const Eigen::Isometry3d& T_dst_src);

}  // namespace mapkeep
