#pragma once
// Baselines for the lifelong-map benchmarks (issue 3), implemented honestly with their real
// algorithm and reasonable parameters. They live in tests/bench, never in the product.
//
// Every baseline takes the prior map and the session map, both in the map frame, and returns
// the updated (lifelong) map plus what it removed from the prior and added from the session.

#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"

namespace mapkeep::bench {

struct BaselineOutput {
  std::string name;
  PointCloud map;       // the updated map
  PointCloud removed;   // prior points dropped
  PointCloud added;     // session points added
  double seconds = 0.0;
};

/// Union: prior + session (nothing is ever removed; every transient object accumulates).
BaselineOutput UnionBaseline(const PointCloud& prior, const PointCloud& session);

/// Replacement: the session alone (everything the session did not see is lost).
BaselineOutput ReplaceBaseline(const PointCloud& prior, const PointCloud& session);

/// The session's observed region, approximated as LT-mapper's query region: every point within
/// `range_m` (horizontal distance) of a sensor position of the session.
struct ObservedRegion {
  std::vector<Eigen::Vector3f> sensor_positions;
  float range_m = 30.0f;
  bool Contains(const Eigen::Vector3f& p) const;  // brute force: use ObservedMask for clouds
};
/// Per point of `cloud`: 1 inside the region.
std::vector<uint8_t> ObservedMask(const std::vector<Eigen::Vector3f>& cloud,
                                  const ObservedRegion& region);

struct SetDifferenceParams {
  float radius_m = 0.25f;  // "no point within r" in both directions
  int num_threads = 0;
};
/// Point-wise KD-tree set difference like LT-mapper's change detection: prior points inside
/// the observed region with no session point within r are removed; session points with no
/// prior point within r are added. map = prior - removed + added.
BaselineOutput SetDifferenceBaseline(const PointCloud& prior, const PointCloud& session,
                                     const ObservedRegion& region,
                                     const SetDifferenceParams& params = {});

/// PCL's OctreePointCloudChangeDetector (double-buffered octree, resolution_m leaves), run
/// both ways: session points in leaves the prior does not occupy are added; prior points in
/// leaves the session does not occupy, inside the observed region, are removed.
BaselineOutput OctreeChangeBaseline(const PointCloud& prior, const PointCloud& session,
                                    const ObservedRegion& region, float resolution_m = 0.2f);

struct RayCarvingParams {
  float voxel_m = 0.25f;         // free-space grid
  float end_margin_m = 0.5f;     // a ray carves up to this short of its return (noise, grazing)
  int ray_stride = 2;            // every n-th session return casts a ray (speed)
};
/// Ray carving (free-space removal, OctoMap / Removert-like in spirit): every session ray marks
/// the voxels it crosses before its return free; prior points in free voxels that hold no
/// session return are removed; every session point is added. `session_origins` is the sensor
/// position (map frame) of each session point.
BaselineOutput RayCarvingBaseline(const PointCloud& prior, const PointCloud& session,
                                  const std::vector<Eigen::Vector3f>& session_origins,
                                  const RayCarvingParams& params = {});

}  // namespace mapkeep::bench
