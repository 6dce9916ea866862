#include "core/persistence/dbscan.h"

#include <array>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numeric>
#include <tuple>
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

  // 2. Connected components of core points (union-find, root = smallest index, so the labels do
  //    not depend on the order of the unions). On sub-cells of side eps / sqrt(3) shrunk by
  //    kSubMargin, any two points of one sub-cell are within eps of each other (also in float
  //    arithmetic: the margin is far above its rounding), so a sub-cell's core points are one
  //    component at once; two sub-cells are joined when some pair of their core points is within
  //    eps — checked once per pair of sub-cells and skipped when they are joined already. The
  //    same components as linking every pair within eps, without visiting every pair: a dense
  //    aggregated session holds ~100 points per eps-cell, and the pairwise pass was most of the
  //    persistence stage's clustering time (1.0 of 1.4 s on a 60-scan 32-beam session).
  std::vector<uint32_t> parent(n);
  std::iota(parent.begin(), parent.end(), 0u);
  auto unite = [&](uint32_t a, uint32_t b) {
    a = FindRoot(parent, a);
    b = FindRoot(parent, b);
    if (a != b) parent[std::max(a, b)] = std::min(a, b);
  };
  std::vector<uint32_t> core_idx;
  std::vector<Eigen::Vector3f> core_pts;
  for (size_t i = 0; i < n; ++i)
    if (out.is_core[i]) {
      core_idx.push_back(static_cast<uint32_t>(i));
      core_pts.push_back(points[i]);
    }
  constexpr float kSubMargin = 1e-3f;
  const float sub_m = params.eps_m / std::sqrt(3.0f) * (1.0f - kSubMargin);
  const VoxelGrouping sub = GroupByVoxel(core_pts, sub_m);
  for (size_t c = 0; c < sub.num_voxels(); ++c)
    for (uint32_t k = sub.offsets[c] + 1; k < sub.offsets[c + 1]; ++k)
      unite(core_idx[sub.order[sub.offsets[c]]], core_idx[sub.order[k]]);
  // Sub-cells that can hold a pair within eps: offsets up to 2 per axis (eps < 2 sub-cells),
  // not 2 on all three axes (their nearest corners are sqrt(3) sub-cells = eps apart, beyond it
  // after the margin). Each unordered pair once: offsets lexicographically after (0, 0, 0).
  std::vector<std::array<int, 3>> offsets;
  for (int dx = -2; dx <= 2; ++dx)
    for (int dy = -2; dy <= 2; ++dy)
      for (int dz = -2; dz <= 2; ++dz) {
        if (std::abs(dx) == 2 && std::abs(dy) == 2 && std::abs(dz) == 2) continue;
        if (std::make_tuple(dx, dy, dz) > std::make_tuple(0, 0, 0)) offsets.push_back({dx, dy, dz});
      }
  for (size_t c = 0; c < sub.num_voxels(); ++c) {
    const VoxelKey k = sub.keys[c];
    const uint32_t first_c = core_idx[sub.order[sub.offsets[c]]];
    for (const auto& o : offsets) {
      const uint32_t v = sub.index.Find({k.x + o[0], k.y + o[1], k.z + o[2]});
      if (v == VoxelMap::kEmpty) continue;
      if (FindRoot(parent, first_c) == FindRoot(parent, core_idx[sub.order[sub.offsets[v]]])) continue;
      bool joined = false;
      for (uint32_t a = sub.offsets[c]; a < sub.offsets[c + 1] && !joined; ++a)
        for (uint32_t b = sub.offsets[v]; b < sub.offsets[v + 1]; ++b)
          if ((core_pts[sub.order[a]] - core_pts[sub.order[b]]).squaredNorm() <= eps_sq) {
            unite(first_c, core_idx[sub.order[sub.offsets[v]]]);
            joined = true;
            break;
          }
    }
  }
  std::vector<int32_t> root_label(n, -1);
  for (size_t i = 0; i < n; ++i) {
    if (!out.is_core[i]) continue;
    const uint32_t r = FindRoot(parent, static_cast<uint32_t>(i));
    if (root_label[r] < 0) root_label[r] = out.num_clusters++;
    out.labels[i] = root_label[r];
  }

  // 3. Border points: the cluster of the nearest core point within eps (ties: smaller index).
  //    Each reads only core points' labels: independent, in parallel.
  std::vector<uint8_t> noise(n, 0);
  ParallelFor(n, [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) {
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
      else noise[i] = 1;
    }
  }, 0);
  for (uint8_t z : noise) out.num_noise += z;
  return out;
}

}  // namespace mapkeep::persistence
