#include "tests/bench/baselines.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <unordered_set>

#include <pcl/octree/octree_pointcloud_changedetector.h>
#include <pcl/point_types.h>

#include "core/common/kdtree.h"

namespace mapkeep::bench {
namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

PointCloud Positions(const PointCloud& c) {
  PointCloud out;
  out.points = c.points;
  return out;
}

// Builds the output map from the prior minus `drop` plus session points where `add` != 0.
void Assemble(const PointCloud& prior, const std::vector<uint8_t>& drop, const PointCloud& session,
              const std::vector<uint8_t>& add, BaselineOutput* out) {
  out->map.points.reserve(prior.size() + session.size());
  for (size_t i = 0; i < prior.size(); ++i) {
    if (drop[i]) out->removed.points.push_back(prior.points[i]);
    else out->map.points.push_back(prior.points[i]);
  }
  for (size_t i = 0; i < session.size(); ++i)
    if (add[i]) {
      out->added.points.push_back(session.points[i]);
      out->map.points.push_back(session.points[i]);
    }
}

pcl::PointCloud<pcl::PointXYZ>::Ptr ToPcl(const PointCloud& c) {
  auto p = pcl::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  p->resize(c.size());
  for (size_t i = 0; i < c.size(); ++i) (*p)[i] = pcl::PointXYZ(c.points[i].x(), c.points[i].y(), c.points[i].z());
  return p;
}

// Indices of `b`'s points in octree leaves that `a` does not occupy.
std::vector<int> NewInSecond(const pcl::PointCloud<pcl::PointXYZ>::Ptr& a,
                             const pcl::PointCloud<pcl::PointXYZ>::Ptr& b, float resolution_m) {
  pcl::octree::OctreePointCloudChangeDetector<pcl::PointXYZ> octree(resolution_m);
  octree.setInputCloud(a);
  octree.addPointsFromInputCloud();
  octree.switchBuffers();
  octree.setInputCloud(b);
  octree.addPointsFromInputCloud();
  std::vector<int> idx;
  octree.getPointIndicesFromNewVoxels(idx);
  return idx;
}

}  // namespace

bool ObservedRegion::Contains(const Eigen::Vector3f& p) const {
  for (const auto& s : sensor_positions)
    if ((s.head<2>() - p.head<2>()).squaredNorm() <= range_m * range_m) return true;
  return false;
}

std::vector<uint8_t> ObservedMask(const std::vector<Eigen::Vector3f>& cloud,
                                  const ObservedRegion& region) {
  std::vector<Eigen::Vector3f> flat(region.sensor_positions.size());
  for (size_t i = 0; i < flat.size(); ++i)
    flat[i] = Eigen::Vector3f(region.sensor_positions[i].x(), region.sensor_positions[i].y(), 0.f);
  std::vector<uint8_t> mask(cloud.size(), 0);
  if (flat.empty()) return mask;
  const KdTree3f tree(flat);
  ParallelFor(cloud.size(), [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i)
      mask[i] = tree.AnyWithin(Eigen::Vector3f(cloud[i].x(), cloud[i].y(), 0.f), region.range_m);
  });
  return mask;
}

BaselineOutput UnionBaseline(const PointCloud& prior, const PointCloud& session) {
  const double t0 = Now();
  BaselineOutput out;
  out.name = "union";
  out.map = Positions(prior);
  out.map.points.insert(out.map.points.end(), session.points.begin(), session.points.end());
  out.added = Positions(session);
  out.seconds = Now() - t0;
  return out;
}

BaselineOutput ReplaceBaseline(const PointCloud& prior, const PointCloud& session) {
  const double t0 = Now();
  BaselineOutput out;
  out.name = "replace";
  out.map = Positions(session);
  out.removed = Positions(prior);
  out.added = Positions(session);
  out.seconds = Now() - t0;
  return out;
}

BaselineOutput SetDifferenceBaseline(const PointCloud& prior, const PointCloud& session,
                                     const ObservedRegion& region,
                                     const SetDifferenceParams& params) {
  const double t0 = Now();
  BaselineOutput out;
  out.name = "set difference (LT-mapper-like)";
  const std::vector<uint8_t> observed = ObservedMask(prior.points, region);
  std::vector<uint8_t> drop(prior.size(), 0), add(session.size(), 0);
  {
    const KdTree3f tree_s(session.points);
    ParallelFor(prior.size(), [&](size_t b, size_t e) {
      for (size_t i = b; i < e; ++i)
        drop[i] = observed[i] && !tree_s.AnyWithin(prior.points[i], params.radius_m);
    }, params.num_threads);
  }
  {
    const KdTree3f tree_p(prior.points);
    ParallelFor(session.size(), [&](size_t b, size_t e) {
      for (size_t i = b; i < e; ++i) add[i] = !tree_p.AnyWithin(session.points[i], params.radius_m);
    }, params.num_threads);
  }
  Assemble(prior, drop, session, add, &out);
  out.seconds = Now() - t0;
  return out;
}

BaselineOutput OctreeChangeBaseline(const PointCloud& prior, const PointCloud& session,
                                    const ObservedRegion& region, float resolution_m) {
  const double t0 = Now();
  BaselineOutput out;
  out.name = "PCL octree change detector";
  const auto p = ToPcl(prior), s = ToPcl(session);
  std::vector<uint8_t> drop(prior.size(), 0), add(session.size(), 0);
  for (int i : NewInSecond(p, s, resolution_m)) add[static_cast<size_t>(i)] = 1;
  const std::vector<uint8_t> observed = ObservedMask(prior.points, region);
  for (int i : NewInSecond(s, p, resolution_m))
    if (observed[static_cast<size_t>(i)]) drop[static_cast<size_t>(i)] = 1;
  Assemble(prior, drop, session, add, &out);
  out.seconds = Now() - t0;
  return out;
}

BaselineOutput RayCarvingBaseline(const PointCloud& prior, const PointCloud& session,
                                  const std::vector<Eigen::Vector3f>& session_origins,
                                  const RayCarvingParams& params) {
  const double t0 = Now();
  BaselineOutput out;
  out.name = "ray carving";
  const float v = params.voxel_m;
  auto key = [v](const Eigen::Vector3f& p) {
    const int64_t x = static_cast<int64_t>(std::floor(p.x() / v)) & 0x1FFFFF;
    const int64_t y = static_cast<int64_t>(std::floor(p.y() / v)) & 0x1FFFFF;
    const int64_t z = static_cast<int64_t>(std::floor(p.z() / v)) & 0x1FFFFF;
    return static_cast<uint64_t>(x | (y << 21) | (z << 42));
  };
  std::unordered_set<uint64_t> occupied, free_space;
  occupied.reserve(session.size());
  for (const auto& p : session.points) occupied.insert(key(p));
  const size_t stride = static_cast<size_t>(std::max(1, params.ray_stride));
  for (size_t i = 0; i < session.size() && i < session_origins.size(); i += stride) {
    const Eigen::Vector3f o = session_origins[i], d = session.points[i] - o;
    const float len = d.norm() - params.end_margin_m;
    if (len <= 0.f) continue;
    const Eigen::Vector3f u = d / d.norm();
    for (float t = 0.5f * v; t < len; t += 0.5f * v) free_space.insert(key(o + t * u));
  }
  std::vector<uint8_t> drop(prior.size(), 0), add(session.size(), 1);
  for (size_t i = 0; i < prior.size(); ++i) {
    const uint64_t k = key(prior.points[i]);
    drop[i] = free_space.count(k) && !occupied.count(k);
  }
  Assemble(prior, drop, session, add, &out);
  out.seconds = Now() - t0;
  return out;
}

}  // namespace mapkeep::bench
