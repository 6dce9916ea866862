#pragma once
// PersistenceHistory: mapkeep's extension beyond ProbPer-LiLo's two-map fusion. Per cluster
// location (a 2-D cell of the map's xy plane) it keeps the evidence of every past session: when
// it was looked at, whether an object of a candidate class was there, and its class. The survival
// posterior of a cluster then uses the whole history (survival.h), so an object seen unmoved in
// ten sessions is treated as static even if its class is "car" while one seen once is not.
//
// Serialised to bytes (little-endian, self-describing, checksummed) so the pipeline/daemon can
// store it as a version attachment in the map store:
//   "MKPH" | u32 version=1 | f32 cell_m | u64 num_cells |
//   per cell: i32 cx, i32 cy | u32 num_entries | entries: f64 time_s, f32 x, f32 y, f32 z,
//             u16 class, u8 present, u8 reserved, u16 num_shape, num_shape x (f32 x, y, z) |
//   u64 FNV-1a 64 of everything before it.
// Thread safety: none for writes; const methods may be called concurrently.

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "core/common/status.h"

namespace mapkeep::persistence {

struct HistoryEntry {
  double time_s = 0.0;        // absolute seconds (the map's timeline)
  Eigen::Vector3f centroid_m = Eigen::Vector3f::Zero();  // where it was seen (or looked at)
  uint16_t semantic_class = 0;
  uint8_t present = 0;        // 1 = an object was there, 0 = the space was seen empty
  /// A sample of the object's surface (map frame, <= kMaxShapePoints): lets a later session tell
  /// "the same object, unmoved" from "another object in the same spot" (surface overlap).
  std::vector<Eigen::Vector3f> shape_m;
  static constexpr size_t kMaxShapePoints = 512;
};

class PersistenceHistory {
 public:
  explicit PersistenceHistory(float cell_m = 2.0f) : cell_m_(cell_m) {}

  float cell_m() const { return cell_m_; }
  size_t num_cells() const { return cells_.size(); }
  size_t num_entries() const;

  void Add(const HistoryEntry& entry);
  /// Entries whose centroid lies within `radius_m` (xy) of `p` and whose time is < before_s,
  /// collapsed per session time (present if any entry of that time is present), ascending.
  std::vector<HistoryEntry> Lookup(const Eigen::Vector3f& p, float radius_m, double before_s) const;
  /// Every entry (not collapsed) whose centroid lies within `radius_m` (xy) of `p` and whose time
  /// is < before_s, ascending by time.
  std::vector<HistoryEntry> Entries(const Eigen::Vector3f& p, float radius_m, double before_s) const;

  std::vector<uint8_t> Serialize() const;
  static Result<PersistenceHistory> Deserialize(const std::vector<uint8_t>& bytes);

  bool operator==(const PersistenceHistory& o) const;

 private:
  std::pair<int32_t, int32_t> CellOf(const Eigen::Vector3f& p) const;
  float cell_m_;
  std::map<std::pair<int32_t, int32_t>, std::vector<HistoryEntry>> cells_;
};

}  // namespace mapkeep::persistence
