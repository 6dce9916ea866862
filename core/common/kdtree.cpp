#include "core/common/kdtree.h"

#include <cmath>
#include <limits>
#include <mutex>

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

// The nearest point closer than an initial bound. nanoflann offers a leaf's points with a
// distance below worstDist() (read once per leaf); replacing only on a strictly smaller distance
// keeps the first of equal ones, as its KNNResultSet with k = 1 does. Its traversal order does
// not depend on the bound, and a node holding the nearest point is never pruned (its distance
// bound is <= the nearest distance <= worstDist()), so the answer is Nearest's whenever that
// lies within the bound.
struct NearestResultSet {
  float worst;
  uint32_t index = 0;
  bool found = false;
  void init() {}
  size_t size() const { return found ? 1 : 0; }
  bool full() const { return true; }
  bool addPoint(float dist, uint32_t i) {
    if (dist < worst) {
      worst = dist;
      index = i;
      found = true;
    }
    return true;
  }
  float worstDist() const { return worst; }
};

}  // namespace

struct KdTree3f::Impl {
  PointsAdaptor adaptor;
  std::unique_ptr<Tree> tree;
  // points[tree->vAcc[i]], gathered on the first InBox (only the MME of core/eval asks for
  // it; every other tree would pay 12 bytes a point for nothing). call_once: InBox is const and
  // called from many threads.
  std::vector<Eigen::Vector3f> leaf_points;
  std::unique_ptr<std::once_flag> leaf_once = std::make_unique<std::once_flag>();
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
  // SkipInitialBuildIndex: nanoflann's constructor would otherwise build the index itself
  // (until issue 22 it did, and the buildIndex() below then built the same tree a second time).
  impl_->tree = std::make_unique<Tree>(
      3, impl_->adaptor,
      nanoflann::KDTreeSingleIndexAdaptorParams(
          static_cast<size_t>(leaf_size), nanoflann::KDTreeSingleIndexAdaptorFlags::SkipInitialBuildIndex));
  impl_->leaf_points.clear();
  impl_->leaf_once = std::make_unique<std::once_flag>();
  if (points.empty()) return;
  impl_->tree->buildIndex();
}

size_t KdTree3f::size() const { return impl_->adaptor.kdtree_get_point_count(); }

namespace {

// divlow is the largest coordinate (on divfeat) of child1's points and divhigh the smallest of
// child2's (divideTree sets them from the children's exact bounding boxes), so a subtree is
// skipped only when none of its points can lie in the box.
void InBoxLevel(const Tree& tree, const std::vector<Eigen::Vector3f>& leaf_points, const Tree::Node* node,
                const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, std::vector<uint32_t>& out) {
  if (node->child1 == nullptr && node->child2 == nullptr) {
    for (Tree::Offset i = node->node_type.lr.left; i < node->node_type.lr.right; ++i) {
      const Eigen::Vector3f& p = leaf_points[i];
      if (lo.x() <= p.x() && p.x() <= hi.x() && lo.y() <= p.y() && p.y() <= hi.y() && lo.z() <= p.z() &&
          p.z() <= hi.z())
        out.push_back(tree.vAcc[i]);
    }
    return;
  }
  const int f = node->node_type.sub.divfeat;
  if (lo[f] <= node->node_type.sub.divlow) InBoxLevel(tree, leaf_points, node->child1, lo, hi, out);
  if (hi[f] >= node->node_type.sub.divhigh) InBoxLevel(tree, leaf_points, node->child2, lo, hi, out);
}

void LeafRangesLevel(const Tree::Node* node, std::vector<std::pair<uint32_t, uint32_t>>& out) {
  if (node->child1 == nullptr && node->child2 == nullptr) {
    out.emplace_back(static_cast<uint32_t>(node->node_type.lr.left), static_cast<uint32_t>(node->node_type.lr.right));
    return;
  }
  LeafRangesLevel(node->child1, out);
  LeafRangesLevel(node->child2, out);
}

}  // namespace

size_t KdTree3f::InBox(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi, std::vector<uint32_t>& out) const {
  if (size() == 0) return 0;
  std::call_once(*impl_->leaf_once, [this] {
    const auto& vacc = impl_->tree->vAcc;
    const std::vector<Eigen::Vector3f>& points = *impl_->adaptor.pts;
    impl_->leaf_points.resize(vacc.size());
    for (size_t i = 0; i < vacc.size(); ++i) impl_->leaf_points[i] = points[vacc[i]];
  });
  const size_t before = out.size();
  InBoxLevel(*impl_->tree, impl_->leaf_points, impl_->tree->root_node, lo, hi, out);
  return out.size() - before;
}

std::vector<std::pair<uint32_t, uint32_t>> KdTree3f::LeafRanges() const {
  std::vector<std::pair<uint32_t, uint32_t>> out;
  if (size() == 0) return out;
  LeafRangesLevel(impl_->tree->root_node, out);
  return out;
}

std::span<const uint32_t> KdTree3f::LeafOrder() const {
  if (!impl_->tree || size() == 0) return {};
  return std::span<const uint32_t>(impl_->tree->vAcc.data(), impl_->tree->vAcc.size());
}

bool KdTree3f::Nearest(const Eigen::Vector3f& q, uint32_t* index, float* dist_sq) const {
  if (size() == 0) return false;
  return Knn(q, 1, index, dist_sq) == 1;
}

bool KdTree3f::NearestWithin(const Eigen::Vector3f& q, float max_dist_sq, uint32_t* index, float* dist_sq) const {
  if (size() == 0 || !(max_dist_sq >= 0)) return false;
  // Strictly below the next float up: a point at exactly max_dist_sq is found, as in
  // `Nearest(...) && d2 <= max_dist_sq`.
  NearestResultSet rs{std::nextafter(max_dist_sq, std::numeric_limits<float>::infinity())};
  impl_->tree->findNeighbors(rs, q.data(), nanoflann::SearchParams());
  if (!rs.found) return false;
  *index = rs.index;
  *dist_sq = rs.worst;
  return true;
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
  const float bound_sq = max_distance_m * 1.001f * (max_distance_m * 1.001f);
  ParallelFor(
      query.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          uint32_t idx;
          float dsq;
          // Bounded a little above max_distance_m: the check below (on the square root, as
          // always) decides, so the answers are those of an unbounded search.
          const bool found = max_distance_m > 0
                                 ? reference.NearestWithin(query[i], bound_sq, &idx, &dsq)
                                 : reference.Nearest(query[i], &idx, &dsq);
          if (found) {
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
