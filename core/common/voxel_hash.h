#pragma once
// Voxel keys and a flat open-addressing hash map from voxel key to a 32-bit value.
// Used by DBSCAN, change detection, evaluation and downsampling: presize it (Reserve) and it
// never allocates on the hot path. Not thread-safe for writes.

#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"
#include "core/common/parallel.h"

namespace mapkeep {

struct VoxelKey {
  int32_t x = 0, y = 0, z = 0;
  bool operator==(const VoxelKey& o) const { return x == o.x && y == o.y && z == o.z; }
  bool operator!=(const VoxelKey& o) const { return !(*this == o); }
};

inline VoxelKey ToVoxelKey(const Eigen::Vector3f& p, float inv_voxel_size) {
  return {static_cast<int32_t>(std::floor(p.x() * inv_voxel_size)),
          static_cast<int32_t>(std::floor(p.y() * inv_voxel_size)),
          static_cast<int32_t>(std::floor(p.z() * inv_voxel_size))};
}

inline uint64_t HashVoxelKey(const VoxelKey& k) {
  // Teschner et al. primes, then a 64-bit finalizer for good low bits.
  uint64_t h = (static_cast<uint64_t>(static_cast<uint32_t>(k.x)) * 73856093ull) ^
               (static_cast<uint64_t>(static_cast<uint32_t>(k.y)) * 19349669ull) ^
               (static_cast<uint64_t>(static_cast<uint32_t>(k.z)) * 83492791ull);
  h ^= h >> 33;
  h *= 0xff51afd7ed558ccdull;
  h ^= h >> 33;
  return h;
}

/// Flat hash map VoxelKey -> uint32_t (linear probing, power-of-two capacity, load <= 0.5).
class VoxelMap {
 public:
  static constexpr uint32_t kEmpty = std::numeric_limits<uint32_t>::max();

  VoxelMap() { Rehash(16); }
  explicit VoxelMap(size_t expected) { Reserve(expected); }

  void Reserve(size_t expected) {
    size_t cap = 16;
    while (cap < expected * 2) cap <<= 1;
    if (cap > keys_.size()) Rehash(cap);
  }
  size_t size() const { return size_; }

  /// Returns the value for `key`, or kEmpty.
  uint32_t Find(const VoxelKey& key) const {
    size_t i = HashVoxelKey(key) & mask_;
    while (true) {
      if (values_[i] == kEmpty) return kEmpty;
      if (keys_[i] == key) return values_[i];
      i = (i + 1) & mask_;
    }
  }

  /// Inserts key -> value if absent. Returns the stored value (existing or new).
  uint32_t Insert(const VoxelKey& key, uint32_t value) {
    if ((size_ + 1) * 2 > keys_.size()) Rehash(keys_.size() * 2);
    size_t i = HashVoxelKey(key) & mask_;
    while (true) {
      if (values_[i] == kEmpty) {
        keys_[i] = key;
        values_[i] = value;
        ++size_;
        return value;
      }
      if (keys_[i] == key) return values_[i];
      i = (i + 1) & mask_;
    }
  }

  /// Makes this the map keys[v] -> v for every v (keys distinct; the previous content is
  /// dropped), filled on `num_threads` threads (0 = hardware concurrency). Find answers as after
  /// inserting them one by one; the slots (ForEach's order) may differ.
  void AssignIndices(const std::vector<VoxelKey>& keys, int num_threads = 0);

  /// Calls fn(key, value) for every entry (unspecified order).
  template <typename Fn>
  void ForEach(Fn&& fn) const {
    for (size_t i = 0; i < keys_.size(); ++i)
      if (values_[i] != kEmpty) fn(keys_[i], values_[i]);
  }

  void Clear() {
    std::fill(values_.begin(), values_.end(), kEmpty);
    size_ = 0;
  }

 private:
  void Rehash(size_t cap) {
    std::vector<VoxelKey> old_keys = std::move(keys_);
    std::vector<uint32_t> old_values = std::move(values_);
    keys_.assign(cap, VoxelKey{});
    values_.assign(cap, kEmpty);
    mask_ = cap - 1;
    size_ = 0;
    for (size_t i = 0; i < old_keys.size(); ++i)
      if (old_values[i] != kEmpty) Insert(old_keys[i], old_values[i]);
  }

  std::vector<VoxelKey> keys_;
  std::vector<uint32_t> values_;
  size_t mask_ = 0;
  size_t size_ = 0;
};

/// Voxel-grid downsampling: one point per occupied voxel (the centroid; other fields from the
/// point nearest the centroid's voxel-first point, i.e. the first point seen in the voxel).
PointCloud VoxelDownsample(const PointCloud& cloud, float voxel_size_m);

/// The same points as VoxelDownsample(cloud, voxel_m).points (bit for bit) on `num_threads`
/// threads (0 = hardware concurrency), without copying the input into a PointCloud: one
/// centroid per occupied voxel, voxels in the order of their first point, each centroid summed
/// in double in point order. The points are partitioned by the high bits of their voxel key's
/// hash (VoxelMap probes with the low bits) by a stable counting sort, so a voxel's points stay
/// in point order within one partition; partitions (a few thousand points, cache-sized tables)
/// are reduced in parallel and each centroid is stored at its voxel's first point, which gives
/// the output order.
std::vector<Eigen::Vector3f> VoxelDownsamplePoints(const std::vector<Eigen::Vector3f>& points,
                                                   float voxel_m, int num_threads = 0);

/// Indices of points grouped by voxel: for voxel v (0..num_voxels-1), points
/// order[offsets[v] .. offsets[v+1]) fall in it; keys[v] is its key.
struct VoxelGrouping {
  std::vector<VoxelKey> keys;
  std::vector<uint32_t> offsets;  // num_voxels + 1
  std::vector<uint32_t> order;    // point indices
  VoxelMap index;                 // key -> voxel id
  size_t num_voxels() const { return keys.size(); }
};
/// values[g.order[q]] at slot q: per-point data laid out voxel by voxel, so that a pass over a
/// voxel's points reads them contiguously instead of gathering them by index.
template <typename T>
std::vector<T> InVoxelOrder(const VoxelGrouping& g, const std::vector<T>& values, int num_threads = 0) {
  std::vector<T> out(g.order.size());
  ParallelFor(out.size(), [&](size_t b, size_t e) {
    for (size_t q = b; q < e; ++q) out[q] = values[g.order[q]];
  }, num_threads);
  return out;
}

/// `reserve_voxels`: the index's initial size (0 = a quarter of the points, for fine voxels).
/// Coarse voxels are few: a small index that grows as voxels appear stays in cache and fills
/// several times faster than a sparse one of n/4 slots (core/eval's 3 m AWD voxels).
VoxelGrouping GroupByVoxel(const std::vector<Eigen::Vector3f>& points, float voxel_size_m,
                           size_t reserve_voxels = 0);

}  // namespace mapkeep
