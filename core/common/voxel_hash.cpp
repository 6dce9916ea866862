#include "core/common/voxel_hash.h"

#include <algorithm>
#include <mutex>
#include <thread>

#include "core/common/parallel.h"

namespace mapkeep {

namespace {

// Partitions of a parallel pass: the top `bits` bits of a key's hash (VoxelMap probes with the
// low bits), ~4 Ki points a partition so that its table and sums stay in cache. A voxel's points
// all fall in one partition.
int PartitionBits(size_t n) {
  int bits = 0;
  while (bits < 14 && (n >> (bits + 12)) > 0) ++bits;
  return bits;
}

// Items 0..n-1 ordered by bucket, stable (within a bucket in item order): a counting sort.
// offsets (num_buckets + 1) delimit each bucket's run of the returned order.
template <typename Bucket>
std::vector<uint32_t> StableBucketOrder(const std::vector<Bucket>& bucket, size_t num_buckets,
                                        std::vector<uint32_t>* offsets) {
  offsets->assign(num_buckets + 1, 0);
  for (const Bucket b : bucket) ++(*offsets)[static_cast<size_t>(b) + 1];
  for (size_t b = 0; b < num_buckets; ++b) (*offsets)[b + 1] += (*offsets)[b];
  std::vector<uint32_t> order(bucket.size());
  std::vector<uint32_t> cursor(offsets->begin(), offsets->end() - 1);
  for (size_t i = 0; i < bucket.size(); ++i) order[cursor[bucket[i]]++] = static_cast<uint32_t>(i);
  return order;
}

// Below this many points the serial pass is faster than starting threads.
constexpr size_t kParallelGroupingMin = size_t{1} << 17;

// GroupByVoxel on all cores, with exactly the serial result (voxels in the order of their first
// point, each voxel's points in point order): keys and partitions in parallel; a stable counting
// sort of the points by partition; per partition (in parallel) its voxels and their first
// points; a voxel's id is the rank of its first point among all first points; per partition the
// ids, counts and the voxels' slices of `order` (a voxel lies in one partition only, so the
// writes never meet); the index of the keys by VoxelMap::AssignIndices (not made when
// `with_index` is false: VoxelDownsample reads only the groups).
VoxelGrouping GroupByVoxelParallel(const std::vector<Eigen::Vector3f>& points, float inv, bool with_index) {
  const size_t n = points.size();
  const int bits = PartitionBits(n);
  const size_t parts = size_t{1} << bits;
  const int shift = 64 - bits;
  std::vector<VoxelKey> key(n);
  std::vector<uint16_t> part(n);
  ParallelFor(n, [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) {
      key[i] = ToVoxelKey(points[i], inv);
      part[i] = bits == 0 ? 0 : static_cast<uint16_t>(HashVoxelKey(key[i]) >> shift);
    }
  }, 0, 65536);
  std::vector<uint32_t> poff;
  const std::vector<uint32_t> sorted = StableBucketOrder(part, parts, &poff);
  // Per partition p, its local voxels l live at slot poff[p] + l of first/count/global.
  std::vector<uint32_t> local(n), first(n), count(n), num_local(parts, 0);
  std::vector<uint8_t> is_first(n, 0);
  ParallelFor(parts, [&](size_t pb, size_t pe) {
    VoxelMap map;
    for (size_t p = pb; p < pe; ++p) {
      const uint32_t b = poff[p], e = poff[p + 1];
      map.Clear();
      map.Reserve(e - b);
      uint32_t nl = 0;
      for (uint32_t k = b; k < e; ++k) {
        const uint32_t i = sorted[k];
        const uint32_t l = map.Insert(key[i], nl);
        if (l == nl) {
          first[b + nl] = i;
          count[b + nl] = 0;
          is_first[i] = 1;
          ++nl;
        }
        local[k] = l;
        ++count[b + l];
      }
      num_local[p] = nl;
    }
  }, 0, 1);
  std::vector<uint32_t> rank(n);
  uint32_t nv = 0;
  for (size_t i = 0; i < n; ++i)
    if (is_first[i]) rank[i] = nv++;
  VoxelGrouping g;
  g.keys.resize(nv);
  std::vector<uint32_t> counts(nv);
  std::vector<uint32_t>& global = first;  // first[slot] becomes the slot's voxel id
  ParallelFor(parts, [&](size_t pb, size_t pe) {
    for (size_t p = pb; p < pe; ++p)
      for (uint32_t s = poff[p]; s < poff[p] + num_local[p]; ++s) {
        const uint32_t v = rank[first[s]];
        g.keys[v] = key[first[s]];
        counts[v] = count[s];
        global[s] = v;
      }
  }, 0, 1);
  g.offsets.assign(nv + 1, 0);
  for (uint32_t v = 0; v < nv; ++v) g.offsets[v + 1] = g.offsets[v] + counts[v];
  g.order.resize(n);
  std::vector<uint32_t>& cursor = counts;
  std::copy(g.offsets.begin(), g.offsets.end() - 1, cursor.begin());
  ParallelFor(parts, [&](size_t pb, size_t pe) {
    for (size_t p = pb; p < pe; ++p)
      for (uint32_t k = poff[p]; k < poff[p + 1]; ++k) g.order[cursor[global[poff[p] + local[k]]]++] = sorted[k];
  }, 0, 1);
  if (with_index) g.index.AssignIndices(g.keys);
  return g;
}

}  // namespace

// The table is cut into ranges of slots; a key belongs to the range of its home slot. Each
// range is filled by one thread, probing only inside the range; a key whose probe would leave
// it is set aside and inserted afterwards on one thread, probing on as Insert does (few: at load
// 0.5 and thousands of slots a range, only runs that reach a range's end). Every key is then
// reachable from its home slot through occupied slots, which is all Find needs.
void VoxelMap::AssignIndices(const std::vector<VoxelKey>& keys, int num_threads) {
  const size_t n = keys.size();
  size_t cap = 16;
  while (cap < n * 2) cap <<= 1;
  keys_.assign(cap, VoxelKey{});
  values_.assign(cap, kEmpty);
  mask_ = cap - 1;
  size_ = n;
  int slot_bits = 0;
  while ((size_t{1} << slot_bits) < cap) ++slot_bits;
  int range_bits = 0;
  while (range_bits < 12 && slot_bits - range_bits > 13) ++range_bits;  // >= 8 Ki slots a range
  const size_t ranges = size_t{1} << range_bits;
  const int shift = slot_bits - range_bits;
  std::vector<uint32_t> home(n);
  ParallelFor(n, [&](size_t b, size_t e) {
    for (size_t v = b; v < e; ++v) home[v] = static_cast<uint32_t>(HashVoxelKey(keys[v]) & mask_);
  }, num_threads, 65536);
  std::vector<uint32_t> range_of(n);
  for (size_t v = 0; v < n; ++v) range_of[v] = home[v] >> shift;
  std::vector<uint32_t> roff;
  const std::vector<uint32_t> by_range = StableBucketOrder(range_of, ranges, &roff);
  std::vector<uint32_t> deferred;
  std::mutex mu;
  ParallelFor(ranges, [&](size_t rb, size_t re) {
    std::vector<uint32_t> mine;
    for (size_t r = rb; r < re; ++r) {
      const size_t end = (r + 1) << shift;
      for (uint32_t k = roff[r]; k < roff[r + 1]; ++k) {
        const uint32_t v = by_range[k];
        size_t i = home[v];
        while (i < end && values_[i] != kEmpty) ++i;
        if (i == end) {
          mine.push_back(v);
          continue;
        }
        keys_[i] = keys[v];
        values_[i] = v;
      }
    }
    std::lock_guard<std::mutex> lock(mu);
    deferred.insert(deferred.end(), mine.begin(), mine.end());
  }, num_threads, 1);
  std::sort(deferred.begin(), deferred.end());  // the same slots for any thread count
  for (uint32_t v : deferred) {
    size_t i = home[v];
    while (values_[i] != kEmpty) i = (i + 1) & mask_;
    keys_[i] = keys[v];
    values_[i] = v;
  }
}

VoxelGrouping GroupByVoxel(const std::vector<Eigen::Vector3f>& points, float voxel_size_m,
                           size_t reserve_voxels) {
  if (points.size() >= kParallelGroupingMin && std::thread::hardware_concurrency() > 1)
    return GroupByVoxelParallel(points, 1.0f / voxel_size_m, /*with_index=*/true);
  VoxelGrouping g;
  const float inv = 1.0f / voxel_size_m;
  g.index.Reserve(reserve_voxels > 0 ? reserve_voxels : points.size() / 4 + 16);
  std::vector<uint32_t> voxel_of(points.size());
  std::vector<uint32_t> counts;
  for (size_t i = 0; i < points.size(); ++i) {
    const VoxelKey k = ToVoxelKey(points[i], inv);
    const uint32_t next = static_cast<uint32_t>(g.keys.size());
    const uint32_t v = g.index.Insert(k, next);
    if (v == next) {
      g.keys.push_back(k);
      counts.push_back(0);
    }
    voxel_of[i] = v;
    ++counts[v];
  }
  g.offsets.assign(g.keys.size() + 1, 0);
  for (size_t v = 0; v < counts.size(); ++v) g.offsets[v + 1] = g.offsets[v] + counts[v];
  std::vector<uint32_t> cursor(g.offsets.begin(), g.offsets.end() - 1);
  g.order.resize(points.size());
  for (size_t i = 0; i < points.size(); ++i) g.order[cursor[voxel_of[i]]++] = static_cast<uint32_t>(i);
  return g;
}

PointCloud VoxelDownsample(const PointCloud& cloud, float voxel_size_m) {
  if (cloud.empty() || voxel_size_m <= 0) return cloud;
  const VoxelGrouping g = cloud.size() >= kParallelGroupingMin && std::thread::hardware_concurrency() > 1
                              ? GroupByVoxelParallel(cloud.points, 1.0f / voxel_size_m, /*with_index=*/false)
                              : GroupByVoxel(cloud.points, voxel_size_m);
  std::vector<uint32_t> first(g.num_voxels());
  for (size_t v = 0; v < g.num_voxels(); ++v) first[v] = g.order[g.offsets[v]];
  PointCloud out = cloud.Select(std::span<const uint32_t>(first));
  ParallelFor(g.num_voxels(), [&](size_t b, size_t e) {
    for (size_t v = b; v < e; ++v) {
      Eigen::Vector3d c = Eigen::Vector3d::Zero();
      for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) c += cloud.points[g.order[k]].cast<double>();
      out.points[v] = (c / static_cast<double>(g.offsets[v + 1] - g.offsets[v])).cast<float>();
    }
  }, 0, 65536);
  return out;
}


std::vector<Eigen::Vector3f> VoxelDownsamplePoints(const std::vector<Eigen::Vector3f>& points,
                                                   float voxel_m, int num_threads) {
  if (voxel_m <= 0.0f) return points;
  const float inv = 1.0f / voxel_m;
  const size_t n = points.size();
  if (n == 0) return {};
  // Partitions: the top bits of the key's hash (VoxelMap probes with the low bits). A voxel's
  // points all fall in one partition, in point order; ~4 Ki points per partition keep its
  // table and sums in cache.
  const int bits = PartitionBits(n);
  const size_t parts = size_t{1} << bits;
  const int shift = 64 - bits;
  auto part_of = [&](const VoxelKey& k) -> uint32_t {
    return bits == 0 ? 0u : static_cast<uint32_t>(HashVoxelKey(k) >> shift);
  };
  // 1. Partition of every point (in parallel), 2. a stable counting sort of (index, point) by
  // partition: within a partition the points keep their order.
  std::vector<uint16_t> part(n);
  ParallelFor(
      n,
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) part[i] = static_cast<uint16_t>(part_of(ToVoxelKey(points[i], inv)));
      },
      num_threads, 65536);
  std::vector<uint32_t> offsets;
  const std::vector<uint32_t> order = StableBucketOrder(part, parts, &offsets);
  struct Entry {
    uint32_t index;
    Eigen::Vector3f point;
  };
  std::vector<Entry> sorted(n);
  ParallelFor(n, [&](size_t b, size_t e) {
    for (size_t k = b; k < e; ++k) sorted[k] = {order[k], points[order[k]]};
  }, num_threads, 65536);
  // 3. Per partition: voxels by first point, centroids summed in double in point order; each
  // centroid is stored at its voxel's first point. 4. Those, in point order, are the output.
  std::vector<Eigen::Vector3f> at_first(n);
  std::vector<uint8_t> is_first(n, 0);
  ParallelFor(
      parts,
      [&](size_t pb, size_t pe) {
        VoxelMap map;
        std::vector<uint32_t> first, count;
        std::vector<Eigen::Vector3d> sum;
        for (size_t p = pb; p < pe; ++p) {
          const size_t b = offsets[p], e = offsets[p + 1];
          map.Clear();
          map.Reserve(e - b);
          first.clear();
          count.clear();
          sum.clear();
          for (size_t k = b; k < e; ++k) {
            const Entry& en = sorted[k];
            const uint32_t next = static_cast<uint32_t>(first.size());
            const uint32_t v = map.Insert(ToVoxelKey(en.point, inv), next);
            if (v == next) {
              first.push_back(en.index);
              count.push_back(1);
              sum.push_back(en.point.cast<double>());
            } else {
              ++count[v];
              sum[v] += en.point.cast<double>();
            }
          }
          for (size_t v = 0; v < first.size(); ++v) {
            at_first[first[v]] = (sum[v] / static_cast<double>(count[v])).cast<float>();
            is_first[first[v]] = 1;
          }
        }
      },
      num_threads, 1);
  std::vector<Eigen::Vector3f> out;
  out.reserve(n);
  for (size_t i = 0; i < n; ++i)
    if (is_first[i]) out.push_back(at_first[i]);
  return out;
}

}  // namespace mapkeep
