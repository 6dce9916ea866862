#include "core/common/voxel_hash.h"

#include <algorithm>

#include "core/common/parallel.h"

namespace mapkeep {

VoxelGrouping GroupByVoxel(const std::vector<Eigen::Vector3f>& points, float voxel_size_m,
                           size_t reserve_voxels) {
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
  const VoxelGrouping g = GroupByVoxel(cloud.points, voxel_size_m);
  std::vector<uint32_t> first(g.num_voxels());
  for (size_t v = 0; v < g.num_voxels(); ++v) first[v] = g.order[g.offsets[v]];
  PointCloud out = cloud.Select(std::span<const uint32_t>(first));
  for (size_t v = 0; v < g.num_voxels(); ++v) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) c += cloud.points[g.order[k]].cast<double>();
    out.points[v] = (c / static_cast<double>(g.offsets[v + 1] - g.offsets[v])).cast<float>();
  }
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
  int bits = 0;
  while (bits < 14 && (n >> (bits + 12)) > 0) ++bits;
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
  std::vector<uint32_t> offsets(parts + 1, 0);
  for (size_t i = 0; i < n; ++i) ++offsets[part[i] + 1];
  for (size_t p = 0; p < parts; ++p) offsets[p + 1] += offsets[p];
  struct Entry {
    uint32_t index;
    Eigen::Vector3f point;
  };
  std::vector<Entry> sorted(n);
  {
    std::vector<uint32_t> cursor(offsets.begin(), offsets.end() - 1);
    for (size_t i = 0; i < n; ++i) sorted[cursor[part[i]]++] = {static_cast<uint32_t>(i), points[i]};
  }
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
