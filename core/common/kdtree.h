#pragma once
// KdTree3f: a 3-D KD-tree over a borrowed array of points (nanoflann underneath, hidden from
// callers). The points must outlive the tree and must not change while it is in use.
// Queries are const and thread-safe; build once, query from many threads. The tree is built by
// nanoflann's buildIndex() (once) and Nearest/Knn/Radius/AnyWithin are nanoflann's searches.
// InBox reads a leaf-ordered copy of the points (12 bytes a point), made on its first call.

#include <cstdint>
#include <memory>
#include <span>
#include <utility>
#include <vector>

#include <Eigen/Core>

namespace mapkeep {

class KdTree3f {
 public:
  KdTree3f();
  explicit KdTree3f(const std::vector<Eigen::Vector3f>& points, int leaf_size = 16);
  ~KdTree3f();
  KdTree3f(KdTree3f&&) noexcept;
  KdTree3f& operator=(KdTree3f&&) noexcept;

  /// (Re)builds over `points` (borrowed).
  void Build(const std::vector<Eigen::Vector3f>& points, int leaf_size = 16);
  size_t size() const;
  /// The points' indices in the tree's leaf order (leaf by leaf, left to right): a spatially
  /// coherent order in which to run many queries. Empty before Build.
  std::span<const uint32_t> LeafOrder() const;

  /// Nearest neighbour: returns false when the tree is empty. dist_sq is squared metres.
  bool Nearest(const Eigen::Vector3f& q, uint32_t* index, float* dist_sq) const;
  /// The nearest neighbour if its squared distance is <= max_dist_sq, else false: the same
  /// point as Nearest (ties too), found faster because the search starts from that bound (a
  /// correspondence search that drops pairs beyond a distance anyway).
  bool NearestWithin(const Eigen::Vector3f& q, float max_dist_sq, uint32_t* index, float* dist_sq) const;
  /// k nearest, ascending distance; returns how many were found (<= k).
  size_t Knn(const Eigen::Vector3f& q, size_t k, uint32_t* indices, float* dists_sq) const;
  /// All points within `radius_m`, appended as (index, squared distance), unsorted.
  size_t Radius(const Eigen::Vector3f& q, float radius_m,
                std::vector<std::pair<uint32_t, float>>& out) const;
  /// True if any point lies within `radius_m` (early exit).
  bool AnyWithin(const Eigen::Vector3f& q, float radius_m) const;
  /// All points p with lo <= p <= hi on every axis (inclusive), appended as indices. Exact:
  /// only comparisons of coordinates (subtrees are skipped by their points' exact extents).
  size_t InBox(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, std::vector<uint32_t>& out) const;
  /// The leaves as [begin, end) ranges of LeafOrder(), left to right.
  std::vector<std::pair<uint32_t, uint32_t>> LeafRanges() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Nearest-neighbour distances (metres) from every query point to `reference`, in parallel
/// (std::thread over `num_threads`, 0 = hardware concurrency). Distances beyond
/// `max_distance_m` (if > 0) are reported as +inf.
std::vector<float> NearestDistances(const std::vector<Eigen::Vector3f>& query,
                                    const KdTree3f& reference, float max_distance_m = 0.0f,
                                    int num_threads = 0);

}  // namespace mapkeep

#include "core/common/parallel.h"  // ParallelFor
