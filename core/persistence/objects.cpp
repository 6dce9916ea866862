#include "core/persistence/objects.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include <Eigen/Eigenvalues>

#include "core/common/semantic.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::persistence {
namespace {

// Union-find over voxel ids.
struct DisjointSets {
  explicit DisjointSets(size_t n) : parent(n) { std::iota(parent.begin(), parent.end(), 0u); }
  uint32_t Find(uint32_t a) {
    while (parent[a] != a) a = parent[a] = parent[parent[a]];
    return a;
  }
  void Unite(uint32_t a, uint32_t b) {
    a = Find(a);
    b = Find(b);
    if (a != b) parent[std::max(a, b)] = std::min(a, b);
  }
  std::vector<uint32_t> parent;
};

VoxelKey CellOf(const Eigen::Vector3f& p, float inv) {
  return {static_cast<int32_t>(std::floor(p.x() * inv)), static_cast<int32_t>(std::floor(p.y() * inv)), 0};
}

}  // namespace

PrincipalFootprint ComputePrincipalFootprint(const std::vector<Eigen::Vector3f>& pts) {
  PrincipalFootprint f;
  if (pts.empty()) return f;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const Eigen::Vector3f& q : pts) mean += q.head<2>().cast<double>();
  mean /= static_cast<double>(pts.size());
  Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
  for (const Eigen::Vector3f& q : pts) {
    const Eigen::Vector2d x = q.head<2>().cast<double>() - mean;
    cov += x * x.transpose();
  }
  // Eigen sorts eigenvalues ascending: the major axis is the second eigenvector.
  const Eigen::Matrix2f ev = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(cov).eigenvectors().cast<float>();
  f.axes.col(0) = ev.col(1);
  f.axes.col(1) = ev.col(0);
  f.centre = mean.cast<float>();
  std::vector<float> along[2];
  for (const Eigen::Vector3f& q : pts) {
    const Eigen::Vector2f u = f.Local(q);
    along[0].push_back(u.x());
    along[1].push_back(u.y());
  }
  for (int a = 0; a < 2; ++a) {
    const size_t n = along[a].size(), k_lo = n / 100, k_hi = n - 1 - n / 100;
    std::nth_element(along[a].begin(), along[a].begin() + static_cast<std::ptrdiff_t>(k_lo), along[a].end());
    f.lo[a] = along[a][k_lo];
    std::nth_element(along[a].begin(), along[a].begin() + static_cast<std::ptrdiff_t>(k_hi), along[a].end());
    f.hi[a] = along[a][k_hi];
  }
  f.valid = true;
  return f;
}

GeometricObjects FindGeometricObjects(const std::vector<Eigen::Vector3f>& points,
                                      const std::vector<uint8_t>& use,
                                      const GeometricObjectParams& p) {
  GeometricObjects out;
  out.is_object.assign(points.size(), 0);
  auto used = [&](size_t i) { return use.empty() || use[i] != 0; };
  // ---- ground: lowest point per cell, then the lowest within the window ----
  const float inv_cell = 1.0f / p.ground_cell_m;
  VoxelMap cells(points.size() / 32 + 16);
  std::vector<float> cell_min;
  std::vector<uint32_t> cell_of(points.size(), VoxelMap::kEmpty);
  for (size_t i = 0; i < points.size(); ++i) {
    if (!used(i)) continue;
    const uint32_t id = cells.Insert(CellOf(points[i], inv_cell), static_cast<uint32_t>(cell_min.size()));
    if (id == cell_min.size()) cell_min.push_back(points[i].z());
    cell_min[id] = std::min(cell_min[id], points[i].z());
    cell_of[i] = id;
  }
  std::vector<float> ground(cell_min.size(), std::numeric_limits<float>::infinity());
  const int w = std::max(0, p.ground_window_cells);
  cells.ForEach([&](const VoxelKey& k, uint32_t id) {
    float g = cell_min[id];
    for (int dy = -w; dy <= w; ++dy)
      for (int dx = -w; dx <= w; ++dx) {
        const uint32_t n = cells.Find({k.x + dx, k.y + dy, 0});
        if (n != VoxelMap::kEmpty) g = std::min(g, cell_min[n]);
      }
    ground[id] = g;
  });
  // ---- the height slice, linked through cells of link_m ----
  const float inv_link = 1.0f / p.link_m;
  std::vector<uint32_t> slice;
  std::vector<float> height;  // above ground, per slice point
  for (size_t i = 0; i < points.size(); ++i) {
    if (cell_of[i] == VoxelMap::kEmpty) continue;
    const float h = points[i].z() - ground[cell_of[i]];
    if (h < p.min_height_m || h > p.max_height_m) continue;
    slice.push_back(static_cast<uint32_t>(i));
    height.push_back(h);
  }
  VoxelMap voxels(slice.size() / 4 + 16);
  std::vector<uint32_t> voxel_of(slice.size());
  std::vector<VoxelKey> keys;
  for (size_t k = 0; k < slice.size(); ++k) {
    const VoxelKey key = ToVoxelKey(points[slice[k]], inv_link);
    const uint32_t v = voxels.Insert(key, static_cast<uint32_t>(keys.size()));
    if (v == keys.size()) keys.push_back(key);
    voxel_of[k] = v;
  }
  DisjointSets sets(keys.size());
  for (size_t v = 0; v < keys.size(); ++v)
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const uint32_t n = voxels.Find({keys[v].x + dx, keys[v].y + dy, keys[v].z + dz});
          if (n != VoxelMap::kEmpty && n > v) sets.Unite(static_cast<uint32_t>(v), n);
        }
  std::vector<int32_t> component_of_root(keys.size(), -1);
  std::vector<std::vector<uint32_t>> members;  // slice indices per component
  for (size_t k = 0; k < slice.size(); ++k) {
    const uint32_t root = sets.Find(voxel_of[k]);
    if (component_of_root[root] < 0) {
      component_of_root[root] = static_cast<int32_t>(members.size());
      members.emplace_back();
    }
    members[component_of_root[root]].push_back(static_cast<uint32_t>(k));
  }
  out.components = members.size();
  // ---- the shape test ----
  auto looks_movable = [&](const PrincipalFootprint& f) {
    if (!f.valid || f.width() > p.max_width_m) return false;
    if (f.width() < p.wall_max_width_m && f.length() > p.wall_min_length_m) return false;
    return f.length() <= p.max_length_m;
  };
  for (const auto& m : members) {
    if (m.size() < p.min_points) continue;
    float top = 0.0f;
    for (uint32_t k : m) top = std::max(top, height[k]);
    if (top < p.min_top_m || top > p.max_height_m - p.top_margin_m) continue;
    std::vector<uint32_t> idx(m.size());
    for (size_t j = 0; j < m.size(); ++j) idx[j] = slice[m[j]];
    std::vector<Eigen::Vector3f> pts(idx.size());
    for (size_t j = 0; j < idx.size(); ++j) pts[j] = points[idx[j]];
    const PrincipalFootprint f = ComputePrincipalFootprint(pts);
    if (!f.valid || f.width() > p.max_width_m) continue;
    // Too long for one object: a row of parked cars linked through the gaps between them.
    std::vector<std::vector<uint32_t>> pieces;
    if (f.length() > p.max_length_m)
      pieces = SplitOversized(points, std::move(idx), p.max_length_m);
    else
      pieces.push_back(std::move(idx));
    for (auto& piece : pieces) {
      if (piece.size() < p.min_points) continue;
      std::vector<Eigen::Vector3f> q(piece.size());
      for (size_t j = 0; j < piece.size(); ++j) q[j] = points[piece[j]];
      if (!looks_movable(ComputePrincipalFootprint(q))) continue;
      for (uint32_t i : piece) out.is_object[i] = 1;
      out.objects.push_back(std::move(piece));
    }
  }
  return out;
}

float MaxObjectLength(uint16_t c) {
  namespace s = semantic;
  if (c == s::kCar || c == s::kMovingCar) return 6.5f;
  if (c == s::kPerson || c == s::kMovingPerson) return 1.5f;
  if (c == s::kBicycle || c == s::kMotorcycle || c == s::kBicyclist || c == s::kMotorcyclist ||
      c == s::kMovingBicyclist || c == s::kMovingMotorcyclist)
    return 2.5f;
  return 13.0f;
}

std::vector<std::vector<uint32_t>> SplitOversized(const std::vector<Eigen::Vector3f>& points,
                                                  std::vector<uint32_t> members, float max_length_m) {
  std::vector<std::vector<uint32_t>> done;
  std::vector<std::vector<uint32_t>> todo;
  todo.push_back(std::move(members));
  constexpr float kBin = 0.2f;
  while (!todo.empty()) {
    std::vector<uint32_t> m = std::move(todo.back());
    todo.pop_back();
    std::vector<Eigen::Vector3f> pts(m.size());
    for (size_t j = 0; j < m.size(); ++j) pts[j] = points[m[j]];
    const PrincipalFootprint f = ComputePrincipalFootprint(pts);
    if (!f.valid || f.length() <= max_length_m || m.size() < 2) {
      done.push_back(std::move(m));
      continue;
    }
    const int bins = std::max(1, static_cast<int>(std::ceil(f.length() / kBin)));
    std::vector<size_t> count(static_cast<size_t>(bins), 0);
    std::vector<float> u(m.size());
    for (size_t j = 0; j < m.size(); ++j) {
      u[j] = f.Local(pts[j]).x();
      const int b = std::clamp(static_cast<int>((u[j] - f.lo[0]) / kBin), 0, bins - 1);
      ++count[static_cast<size_t>(b)];
    }
    // The emptiest bin at least 1 m from either end.
    const int margin = std::min(bins / 2, static_cast<int>(std::ceil(1.0f / kBin)));
    int best = bins / 2;
    size_t best_n = std::numeric_limits<size_t>::max();
    for (int b = margin; b < bins - margin; ++b)
      if (count[static_cast<size_t>(b)] < best_n) best_n = count[static_cast<size_t>(b)], best = b;
    std::vector<size_t> sorted = count;
    std::nth_element(sorted.begin(), sorted.begin() + bins / 2, sorted.end());
    const size_t median = sorted[static_cast<size_t>(bins / 2)];
    if (best_n == std::numeric_limits<size_t>::max() || 4 * best_n > median) best = bins / 2;
    const float cut = f.lo[0] + (static_cast<float>(best) + 0.5f) * kBin;
    std::vector<uint32_t> a, b;
    for (size_t j = 0; j < m.size(); ++j) (u[j] < cut ? a : b).push_back(m[j]);
    if (a.empty() || b.empty()) {  // no progress possible
      done.push_back(std::move(m));
      continue;
    }
    todo.push_back(std::move(b));
    todo.push_back(std::move(a));
  }
  return done;
}

}  // namespace mapkeep::persistence
