#include "core/common/kdtree.h"

#include <cmath>
#include <limits>

#include <nanoflann.hpp>

namespace mapkeep {

namespace {

struct PointsAdaptor {
  const std::vector<Eigen::Vector3f>* pts = nullptr;
  size_t kdtree_get_point_count() const { return pts ? pts->size() : 0; }
  float kdtree_get_pt(size_t i, size_t dim) const { return (*pts)[i][static_cast<int>(dim)]; }
  template <class BBOX>
  bool kdtree_get_bbox(BBOX&) const { return false; }
};

using Tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, PointsAdaptor>,
                                                 PointsAdaptor, 3, uint32_t>;

// Stops at the first point inside the radius.
struct AnyResultSet {
  float radius;
  bool found = false;
  void init() {}
  void clear() { found = false; }
  size_t size() const { return found ? 1 : 0; }
  bool full() const { return found; }
  bool addPoint(float dist, uint32_t) {
    if (dist < radius) found = true;
    return !found;
  }
  float worstDist() const { return found ? 0.0f : radius; }
};

// Appends (index, dist) pairs within the radius to a caller-owned vector.
struct AppendResultSet {
  float radius;
  std::vector<std::pair<uint32_t, float>>* out;
  size_t count = 0;
  void init() {}
  void clear() {}
  size_t size() const { return count; }
  bool full() const { return true; }
  bool addPoint(float dist, uint32_t index) {
    if (dist < radius) {
      out->emplace_back(index, dist);
      ++count;
    }
    return true;
  }
  float worstDist() const { return radius; }
};

}  // namespace

struct KdTree3f::Impl {
  PointsAdaptor adaptor;
  std::unique_ptr<Tree> tree;
};

KdTree3f::KdTree3f() : impl_(std::make_unique<Impl>()) {}
KdTree3f::KdTree3f(const std::vector<Eigen::Vector3f>& points, int leaf_size) : KdTree3f() {
  Build(points, leaf_size);
}
KdTree3f::~KdTree3f() = default;
KdTree3f::KdTree3f(KdTree3f&&) noexcept = default;
KdTree3f& KdTree3f::operator=(KdTree3f&&) noexcept = default;

void KdTree3f::Build(const std::vector<Eigen::Vector3f>& points, int leaf_size) {
  impl_->adaptor.pts = &points;
  impl_->tree = std::make_unique<Tree>(
      3, impl_->adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(static_cast<size_t>(leaf_size)));
  if (!points.empty()) impl_->tree->buildIndex();
}

size_t KdTree3f::size() const { return impl_->adaptor.kdtree_get_point_count(); }

bool KdTree3f::Nearest(const Eigen::Vector3f& q, uint32_t* index, float* dist_sq) const {
  if (size() == 0) return false;
  return Knn(q, 1, index, dist_sq) == 1;
}

size_t KdTree3f::Knn(const Eigen::Vector3f& q, size_t k, uint32_t* indices, float* dists_sq) const {
  if (size() == 0 || k == 0) return 0;
  nanoflann::KNNResultSet<float, uint32_t> rs(k);
  rs.init(indices, dists_sq);
  impl_->tree->findNeighbors(rs, q.data(), nanoflann::SearchParams());
  return rs.size();
}

size_t KdTree3f::Radius(const Eigen::Vector3f& q, float radius_m,
                        std::vector<std::pair<uint32_t, float>>& out) const {
  if (size() == 0) return 0;
  AppendResultSet rs{radius_m * radius_m, &out};
  impl_->tree->findNeighbors(rs, q.data(), nanoflann::SearchParams());
  return rs.count;
}

bool KdTree3f::AnyWithin(const Eigen::Vector3f& q, float radius_m) const {
  if (size() == 0) return false;
  AnyResultSet rs{radius_m * radius_m};
  impl_->tree->findNeighbors(rs, q.data(), nanoflann::SearchParams());
  return rs.found;
}

std::vector<float> NearestDistances(const std::vector<Eigen::Vector3f>& query,
                                    const KdTree3f& reference, float max_distance_m,
                                    int num_threads) {
  std::vector<float> d(query.size(), std::numeric_limits<float>::infinity());
  if (reference.size() == 0) return d;
  ParallelFor(
      query.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          uint32_t idx;
          float dsq;
          if (reference.Nearest(query[i], &idx, &dsq)) {
            const float dist = std::sqrt(dsq);
            d[i] = (max_distance_m > 0 && dist > max_distance_m)
                       ? std::numeric_limits<float>::infinity()
                       : dist;
          }
        }
      },
      num_threads);
  return d;
}

}  // namespace mapkeep
