#include "core/common/voxel_hash.h"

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

}  // namespace mapkeep
