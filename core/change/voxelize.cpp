#include "core/change/voxelize.h"

#include <algorithm>

#include <Eigen/Eigenvalues>

#include "core/common/parallel.h"

namespace mapkeep::change {
namespace {

// The unit normal of points given by their moments about some origin (sum s, sum of outer
// products ss, count n): the smallest principal axis. Zero when undefined, i.e. when the points
// are (nearly) one point or a line (two small eigenvalues), or, with `plane_only`, when they
// spread across that axis more than a quarter of their spread along the plane's shorter axis
// (SightNormals: a bush's or a corner's points are no plane).
Eigen::Vector3f SmallestAxis(const Eigen::Vector3d& s, const Eigen::Matrix3d& ss, double n, bool plane_only) {
  const Eigen::Vector3d mean = s / n;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
  es.computeDirect(ss / n - mean * mean.transpose());
  const Eigen::Vector3d ev = es.eigenvalues();
  if (!(ev(1) > 1e-10) || (plane_only && 16.0 * ev(0) > ev(1))) return Eigen::Vector3f::Zero();
  return es.eigenvectors().col(0).cast<float>().normalized();
}

}  // namespace

SemanticVoxelGrid Voxelize(const PointCloud& cloud, const VoxelizeParams& params) {
  SemanticVoxelGrid grid;
  grid.voxel_size_m = params.voxel_size_m;
  if (cloud.empty() || params.voxel_size_m <= 0.0f) return grid;
  grid.groups = GroupByVoxel(cloud.points, params.voxel_size_m);
  const size_t n = grid.size();
  grid.centroids.resize(n);
  grid.normals.assign(n, Eigen::Vector3f::Zero());
  grid.labels.assign(n, 0);
  const bool labelled = cloud.has_label();
  const auto& off = grid.groups.offsets;
  const auto& order = grid.groups.order;
  ParallelFor(
      n,
      [&](size_t b, size_t e) {
        std::vector<std::pair<uint16_t, uint32_t>> votes;
        for (size_t v = b; v < e; ++v) {
          const uint32_t begin = off[v], end = off[v + 1];
          const double cnt = static_cast<double>(end - begin);
          // Centre on the first point for numerical stability of the covariance.
          const Eigen::Vector3d p0 = cloud.points[order[begin]].cast<double>();
          Eigen::Vector3d s = Eigen::Vector3d::Zero();
          Eigen::Matrix3d ss = Eigen::Matrix3d::Zero();
          for (uint32_t k = begin; k < end; ++k) {
            const Eigen::Vector3d d = cloud.points[order[k]].cast<double>() - p0;
            s += d;
            ss.noalias() += d * d.transpose();
          }
          const Eigen::Vector3d mean = s / cnt;
          grid.centroids[v] = (p0 + mean).cast<float>();
          if (static_cast<int>(end - begin) >= params.min_points_for_normal)
            grid.normals[v] = SmallestAxis(s, ss, cnt, /*plane_only=*/false);
          if (labelled) {
            votes.clear();
            for (uint32_t k = begin; k < end; ++k) {
              const uint16_t l = cloud.label[order[k]];
              auto it = std::find_if(votes.begin(), votes.end(), [l](auto& x) { return x.first == l; });
              if (it == votes.end()) votes.emplace_back(l, 1u);
              else ++it->second;
            }
            // Ties go to the smaller id, so the vote is deterministic.
            uint16_t best = votes[0].first;
            uint32_t best_n = votes[0].second;
            for (const auto& [l, c] : votes)
              if (c > best_n || (c == best_n && l < best)) best = l, best_n = c;
            grid.labels[v] = best;
          }
        }
      },
      params.num_threads);
  return grid;
}

std::vector<Eigen::Vector3f> SightNormals(const SemanticVoxelGrid& grid, const PointCloud& cloud, int min_points,
                                          int num_threads, const std::vector<uint8_t>* only) {
  std::vector<Eigen::Vector3f> out = grid.normals;
  const auto& off = grid.groups.offsets;
  const auto& order = grid.groups.order;
  ParallelFor(
      grid.size(),
      [&](size_t b, size_t e) {
        for (size_t v = b; v < e; ++v) {
          if (!out[v].isZero() || (only && !(*only)[v])) continue;
          const VoxelKey k = grid.key(v);
          const Eigen::Vector3d p0 = grid.centroids[v].cast<double>();
          Eigen::Vector3d s = Eigen::Vector3d::Zero();
          Eigen::Matrix3d ss = Eigen::Matrix3d::Zero();
          size_t n = 0;
          for (int dz = -1; dz <= 1; ++dz)
            for (int dy = -1; dy <= 1; ++dy)
              for (int dx = -1; dx <= 1; ++dx) {
                const uint32_t id = grid.groups.index.Find({k.x + dx, k.y + dy, k.z + dz});
                if (id == VoxelMap::kEmpty) continue;
                for (uint32_t j = off[id]; j < off[id + 1]; ++j) {
                  const Eigen::Vector3d d = cloud.points[order[j]].cast<double>() - p0;
                  s += d;
                  ss.noalias() += d * d.transpose();
                  ++n;
                }
              }
          if (static_cast<int>(n) >= std::max(min_points, 3))
            out[v] = SmallestAxis(s, ss, static_cast<double>(n), /*plane_only=*/true);
        }
      },
      num_threads);
  return out;
}

}  // namespace mapkeep::change
