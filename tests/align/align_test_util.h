#pragma once
// Shared helpers of the align tests: the real recordings and small simulated sites.

#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/transform.h"

namespace mapkeep::align::testing {

/// tests/data/real/velodyne_pair: target, source and T_target_source (4x4 text).
struct VelodynePair {
  PointCloud target, source;
  Isometry3d T_target_source = Isometry3d::Identity();
};
VelodynePair LoadVelodynePair();

/// tests/data/real/ouster_os1_128: map (map frame), scans (sensor frame, returns closer than
/// 1 m removed) and T_map_scan per scan.
struct OusterData {
  PointCloud map;
  std::vector<PointCloud> scans;
  std::vector<Isometry3d> T_map_scan;
};
OusterData LoadOuster();

/// A small simulated pair: a map (accumulated epoch-0 session, map frame) and a session
/// (another pass, accumulated in its own session frame) with the true T_map_session.
struct SimPair {
  PointCloud map;
  PointCloud session;
  Isometry3d T_map_session = Isometry3d::Identity();
};
/// `other_site`: the session is recorded on a different site (no overlap).
SimPair MakeSimPair(uint64_t seed, double shift_max_m, bool other_site = false);

/// Rigid perturbation: translation of `trans_m` in direction `dir_deg` (xy) plus yaw `yaw_deg`.
Isometry3d Perturbation(double trans_m, double dir_deg, double yaw_deg);

}  // namespace mapkeep::align::testing
