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

GeometricObjects FindInSlice(const std::vector<Eigen::Vector3f>& points, const std::vector<uint8_t>& use,
                             const GeometricObjectParams& p);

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
                                      const GeometricObjectParams& params) {
  GeometricObjects out;
  out.is_object.assign(points.size(), 0);
  // Two height slices: up to car_max_height_m (cars, vans, people: what is parked under street
  // trees, whose crowns would join them in the taller slice) and up to max_height_m (trucks,
  // buses, trailers). An object of the lower slice that the taller one also finds is kept once.
  for (const float cap : {params.car_max_height_m, params.max_height_m}) {
    GeometricObjectParams p = params;
    p.max_height_m = cap;
    GeometricObjects g = FindInSlice(points, use, p);
    for (auto& object : g.objects) {
      const bool known = std::any_of(object.begin(), object.end(), [&](uint32_t i) { return out.is_object[i] != 0; });
      if (known) continue;
      for (uint32_t i : object) out.is_object[i] = 1;
      out.objects.push_back(std::move(object));
    }
    out.components += g.components;
  }
  return out;
}

namespace {

GeometricObjects FindInSlice(const std::vector<Eigen::Vector3f>& points, const std::vector<uint8_t>& use,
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
  std::vector<float> height_of(points.size(), 0.0f);
  for (size_t k = 0; k < slice.size(); ++k) height_of[slice[k]] = height[k];
  for (const auto& m : members) {
    if (m.size() < p.min_points) continue;
    std::vector<uint32_t> idx(m.size());
    for (size_t j = 0; j < m.size(); ++j) idx[j] = slice[m[j]];
    // Several objects linked through the gaps between them (cars parked in a row, side by side
    // in a lot): cut at the gaps, and at the emptiest place while too long for one object.
    std::vector<std::vector<uint32_t>> pieces =
        SplitOversized(points, std::move(idx), p.max_length_m, p.min_gap_m);
    for (auto& piece : pieces) {
      if (piece.size() < p.min_points) continue;
      float top = 0.0f;
      for (uint32_t i : piece) top = std::max(top, height_of[i]);
      if (top < p.min_top_m || top > p.max_height_m - p.top_margin_m) continue;
      std::vector<Eigen::Vector3f> q(piece.size());
      for (size_t j = 0; j < piece.size(); ++j) q[j] = points[piece[j]];
      if (!looks_movable(ComputePrincipalFootprint(q))) continue;
      for (uint32_t i : piece) out.is_object[i] = 1;
      out.objects.push_back(std::move(piece));
    }
  }
  return out;
}

}  // namespace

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
                                                  std::vector<uint32_t> members, float max_length_m,
                                                  float min_gap_m) {
  std::vector<std::vector<uint32_t>> done;
  std::vector<std::vector<uint32_t>> todo;
  todo.push_back(std::move(members));
  constexpr float kBin = 0.2f;
  constexpr size_t kMinSide = 10;  // points on each side of a gap cut
  while (!todo.empty()) {
    std::vector<uint32_t> m = std::move(todo.back());
    todo.pop_back();
    std::vector<Eigen::Vector3f> pts(m.size());
    for (size_t j = 0; j < m.size(); ++j) pts[j] = points[m[j]];
    const PrincipalFootprint f = ComputePrincipalFootprint(pts);
    if (!f.valid || m.size() < 2 * kMinSide) {
      done.push_back(std::move(m));
      continue;
    }
    std::vector<float> u(m.size());
    for (size_t j = 0; j < m.size(); ++j) u[j] = f.Local(pts[j]).x();
    float cut = std::numeric_limits<float>::quiet_NaN();
    if (min_gap_m > 0) {
      // The widest empty stretch with kMinSide points on either side, over directions every
      // 15 deg from the major axis (the gap between two cars parked side by side runs along
      // their sides, which the principal axis of a partial view need not follow); it must
      // exceed min_gap_m and three times the points' median spacing in that direction (a far
      // object's sparse samples are not gaps).
      float widest_excess = 0.0f;
      std::vector<float> proj(m.size()), best_proj;
      for (int k = 0; k < 12; ++k) {
        const float a = static_cast<float>(k) * static_cast<float>(M_PI) / 12.0f;
        const Eigen::Vector2f d = f.axes * Eigen::Vector2f(std::cos(a), std::sin(a));
        for (size_t j = 0; j < m.size(); ++j) proj[j] = d.dot(pts[j].head<2>() - f.centre);
        std::vector<float> sorted = proj;
        std::sort(sorted.begin(), sorted.end());
        std::vector<float> steps(sorted.size() - 1);
        for (size_t j = 0; j + 1 < sorted.size(); ++j) steps[j] = sorted[j + 1] - sorted[j];
        std::vector<float> tmp = steps;
        std::nth_element(tmp.begin(), tmp.begin() + static_cast<std::ptrdiff_t>(tmp.size() / 2), tmp.end());
        const float need = std::max(min_gap_m, 3.0f * tmp[tmp.size() / 2]);
        for (size_t j = kMinSide - 1; j + kMinSide < sorted.size(); ++j)
          if (steps[j] - need > widest_excess) {
            widest_excess = steps[j] - need;
            cut = 0.5f * (sorted[j] + sorted[j + 1]);
            best_proj = proj;
          }
      }
      if (!best_proj.empty()) u = std::move(best_proj);
    }
    if (std::isnan(cut) && f.length() > max_length_m) {
      const int bins = std::max(1, static_cast<int>(std::ceil(f.length() / kBin)));
      std::vector<size_t> count(static_cast<size_t>(bins), 0);
      for (float x : u) ++count[static_cast<size_t>(std::clamp(static_cast<int>((x - f.lo[0]) / kBin), 0, bins - 1))];
      // The emptiest bin at least 1 m from either end, else the middle.
      const int margin = std::min(bins / 2, static_cast<int>(std::ceil(1.0f / kBin)));
      int best = bins / 2;
      size_t best_n = std::numeric_limits<size_t>::max();
      for (int b = margin; b < bins - margin; ++b)
        if (count[static_cast<size_t>(b)] < best_n) best_n = count[static_cast<size_t>(b)], best = b;
      std::vector<size_t> sorted = count;
      std::nth_element(sorted.begin(), sorted.begin() + bins / 2, sorted.end());
      if (best_n == std::numeric_limits<size_t>::max() || 4 * best_n > sorted[static_cast<size_t>(bins / 2)])
        best = bins / 2;
      cut = f.lo[0] + (static_cast<float>(best) + 0.5f) * kBin;
    }
    if (std::isnan(cut)) {
      done.push_back(std::move(m));
      continue;
    }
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
