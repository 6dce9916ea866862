#include "core/persistence/dbscan.h"

#include <array>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

#include "core/common/kdtree.h"  // ParallelFor
#include "core/common/voxel_hash.h"

namespace mapkeep::persistence {
namespace {

uint32_t FindRoot(std::vector<uint32_t>& parent, uint32_t i) {
  while (parent[i] != i) {
    parent[i] = parent[parent[i]];
    i = parent[i];
  }
  return i;
}

}  // namespace

Result<DbscanResult> Dbscan(const std::vector<Eigen::Vector3f>& points, const DbscanParams& params) {
  if (!std::isfinite(params.eps_m) || params.eps_m <= 0.0f)
    return Status::InvalidArgument("dbscan: eps_m must be a positive finite number, got " +
                                   std::to_string(params.eps_m));
  if (params.min_points < 1)
    return Status::InvalidArgument("dbscan: min_points must be >= 1, got " +
                                   std::to_string(params.min_points));
  for (size_t i = 0; i < points.size(); ++i)
    if (!points[i].allFinite())
      return Status::InvalidArgument("dbscan: point " + std::to_string(i) + " is not finite");

  const size_t n = points.size();
  DbscanResult out;
  out.labels.assign(n, -1);
  out.is_core.assign(n, 0);
  if (n == 0) return out;

  const VoxelGrouping grid = GroupByVoxel(points, params.eps_m);
  const size_t num_cells = grid.num_voxels();
  // The (up to) 27 occupied neighbour cells of every cell, kEmpty-terminated.
  std::vector<std::array<uint32_t, 27>> neighbours(num_cells);
  for (size_t c = 0; c < num_cells; ++c) {
    const VoxelKey k = grid.keys[c];
    int m = 0;
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          const uint32_t v = grid.index.Find({k.x + dx, k.y + dy, k.z + dz});
          if (v != VoxelMap::kEmpty) neighbours[c][m++] = v;
        }
    if (m < 27) neighbours[c][m] = VoxelMap::kEmpty;
  }
  std::vector<uint32_t> cell_of(n);
  for (size_t c = 0; c < num_cells; ++c)
    for (uint32_t k = grid.offsets[c]; k < grid.offsets[c + 1]; ++k) cell_of[grid.order[k]] = static_cast<uint32_t>(c);

  const float eps_sq = params.eps_m * params.eps_m;
  const size_t min_points = static_cast<size_t>(params.min_points);
  // Calls fn(j, dist_sq) for every j within eps of point i; fn returns false to stop.
  auto for_neighbours = [&](size_t i, auto&& fn) {
    const Eigen::Vector3f& p = points[i];
    for (uint32_t v : neighbours[cell_of[i]]) {
      if (v == VoxelMap::kEmpty) break;
      for (uint32_t k = grid.offsets[v]; k < grid.offsets[v + 1]; ++k) {
        const uint32_t j = grid.order[k];
        const float d = (points[j] - p).squaredNorm();
        if (d <= eps_sq && !fn(j, d)) return;
      }
    }
  };

  // 1. Core points (early exit once min_points neighbours are found). A cell holding at least
  //    min_points points is not enough on its own (its diagonal exceeds eps), so count.
  ParallelFor(n, [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) {
      size_t count = 0;
      for_neighbours(i, [&](uint32_t, float) { return ++count < min_points; });
      out.is_core[i] = count >= min_points ? 1 : 0;
    }
  }, 0);

  // 2. Connected components of core points (union-find).
  std::vector<uint32_t> parent(n);
  std::iota(parent.begin(), parent.end(), 0u);
  for (size_t i = 0; i < n; ++i) {
    if (!out.is_core[i]) continue;
    for_neighbours(i, [&](uint32_t j, float) {
      if (j > i && out.is_core[j]) {
        const uint32_t a = FindRoot(parent, static_cast<uint32_t>(i)), b = FindRoot(parent, j);
        if (a != b) parent[std::max(a, b)] = std::min(a, b);  // root = smallest index
      }
      return true;
    });
  }
  std::vector<int32_t> root_label(n, -1);
  for (size_t i = 0; i < n; ++i) {
    if (!out.is_core[i]) continue;
    const uint32_t r = FindRoot(parent, static_cast<uint32_t>(i));
    if (root_label[r] < 0) root_label[r] = out.num_clusters++;
    out.labels[i] = root_label[r];
  }

  // 3. Border points: the cluster of the nearest core point within eps (ties: smaller index).
  for (size_t i = 0; i < n; ++i) {
    if (out.is_core[i]) continue;
    float best = std::numeric_limits<float>::infinity();
    uint32_t best_j = std::numeric_limits<uint32_t>::max();
    for_neighbours(i, [&](uint32_t j, float d) {
      if (out.is_core[j] && (d < best || (d == best && j < best_j))) {
        best = d;
        best_j = j;
      }
      return true;
    });
    if (best_j != std::numeric_limits<uint32_t>::max()) out.labels[i] = out.labels[best_j];
    else ++out.num_noise;
  }
  return out;
}

}  // namespace mapkeep::persistence
