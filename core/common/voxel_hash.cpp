#include "core/common/voxel_hash.h"

#include <algorithm>
#include <thread>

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
  const size_t threads = num_threads > 0 ? static_cast<size_t>(num_threads)
                                       : std::max(1u, std::thread::hardware_concurrency());
  const size_t shards = std::max<size_t>(1, std::min<size_t>(threads, n / 65536 + 1));
  struct Shard {
    std::vector<uint32_t> first;  // first point of each voxel, ascending
    std::vector<uint32_t> count;
    std::vector<Eigen::Vector3d> sum;
  };
  std::vector<Shard> sh(shards);
  auto run = [&](size_t s) {
    Shard& out = sh[s];
    VoxelMap map(n / shards + 16);
    out.first.reserve(n / shards + 16);
    out.count.reserve(n / shards + 16);
    out.sum.reserve(n / shards + 16);
    for (size_t i = 0; i < n; ++i) {
      const VoxelKey k = ToVoxelKey(points[i], inv);
      if (shards > 1 && (HashVoxelKey(k) >> 40) % shards != s) continue;
      const uint32_t next = static_cast<uint32_t>(out.first.size());
      const uint32_t v = map.Insert(k, next);
      if (v == next) {
        out.first.push_back(static_cast<uint32_t>(i));
        out.count.push_back(1);
        out.sum.push_back(points[i].cast<double>());
      } else {
        ++out.count[v];
        out.sum[v] += points[i].cast<double>();
      }
    }
  };
  std::vector<std::thread> pool;
  for (size_t s = 1; s < shards; ++s) pool.emplace_back(run, s);
  run(0);
  for (auto& t : pool) t.join();
  size_t total = 0;
  for (const Shard& s : sh) total += s.first.size();
  std::vector<Eigen::Vector3f> out;
  out.reserve(total);
  std::vector<size_t> pos(shards, 0);
  for (size_t k = 0; k < total; ++k) {
    size_t best = shards;
    for (size_t s = 0; s < shards; ++s)
      if (pos[s] < sh[s].first.size() && (best == shards || sh[s].first[pos[s]] < sh[best].first[pos[best]]))
        best = s;
    const size_t v = pos[best]++;
    out.push_back((sh[best].sum[v] / static_cast<double>(sh[best].count[v])).cast<float>());
  }
  return out;
}

}  // namespace mapkeep
