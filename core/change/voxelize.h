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

/// The surface normal of each voxel for line-of-sight tests: its own (grid.normals) or, for a
/// voxel with too few points for one, the normal of the points of it and its 26 neighbours
/// where those (min_points or more) lie on a plane: spread across the normal at most a quarter
/// of the spread along the plane's shorter axis (a wall's range noise against the metre of wall
/// around it; a bush's or a corner's points are no plane). Zero where neither is defined.
/// At range a facade's voxel holds one or two returns, and without a normal no sight line to it
/// is grazing: a beam that runs along the facade passes within a through radius of its points
/// and "sees through" them (development seed 4, vlp32c, session 1: one such facade's 1,300 points
/// reported emerging). `cloud` is the grid's. With `only` (one flag per voxel), voxels without a
/// flag keep their own normal (zero or not): a neighbourhood fit costs about as much as the grid
/// itself where most voxels lack a normal, and callers ask few voxels.
std::vector<Eigen::Vector3f> SightNormals(const SemanticVoxelGrid& grid, const PointCloud& cloud, int min_points,
                                          int num_threads = 0, const std::vector<uint8_t>* only = nullptr);

}  // namespace mapkeep::change
