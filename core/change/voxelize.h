#pragma once
// Semantic voxelization of a static map (ProbPer-LiLo section VI.A): per voxel the label by
// vote, the centroid m_v, the average normal N_v (PCA of the voxel's points) and the point
// count. Voxels live on the global lattice floor(p / voxel_size_m), so two grids built with the
// same voxel size share keys.
//
// Thread safety: Voxelize is a pure function; it uses `num_threads` worker threads internally.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::change {

struct VoxelizeParams {
  float voxel_size_m = 0.5f;
  /// Voxels with fewer points get a zero normal (undefined; the normal test is then skipped).
  int min_points_for_normal = 4;
  int num_threads = 0;  // 0 = hardware concurrency
};

struct SemanticVoxelGrid {
  float voxel_size_m = 0.0f;
  /// keys, offsets and order (the points of each voxel) and key -> voxel id.
  VoxelGrouping groups;
  std::vector<Eigen::Vector3f> centroids;  // m_v, map frame
  std::vector<Eigen::Vector3f> normals;    // unit N_v (sign arbitrary), or zero if undefined
  std::vector<uint16_t> labels;            // majority label; 0 when the cloud has no labels

  size_t size() const { return groups.num_voxels(); }
  uint32_t count(size_t v) const { return groups.offsets[v + 1] - groups.offsets[v]; }
  const VoxelKey& key(size_t v) const { return groups.keys[v]; }
};

/// Voxelizes `cloud` (positions and, when present, label). Empty cloud -> empty grid.
SemanticVoxelGrid Voxelize(const PointCloud& cloud, const VoxelizeParams& params = {});

}  // namespace mapkeep::change
