#pragma once
// Fine registration: Generalized-ICP (PCL underneath, hidden in one .cpp so that only one TU
// pays for pcl/registration/gicp.h). Contract shared by alignment, evaluation and the
// pipeline. Owned by the alignment module (issue 5).

#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/status.h"

namespace mapkeep::align {

struct GicpParams {
  double max_correspondence_m = 0.5;   // final stage correspondence distance
  int max_iterations = 50;             // per resolution stage
  double transformation_epsilon = 1e-6;
  /// Convergence on the rotation change (PCL's GICP default, 2e-3 rad = 0.11 deg, stops early
  /// enough to leave ~0.5 deg errors on real scans).
  double rotation_epsilon = 1e-5;
  /// Multi-resolution schedule: voxel sizes (m) from coarse to fine; each stage's
  /// correspondence distance is max(max_correspondence_m, 3 * voxel). Empty = single stage on
  /// the input as given.
  /// Measured on the real Velodyne pair: ending at 0.25 m leaves ~0.5 deg, at 0.1 m ~0.16 deg.
  std::vector<float> voxel_schedule_m = {1.0f, 0.5f, 0.25f, 0.1f};
  int k_correspondences = 20;          // neighbours for the covariances
  double inlier_distance_m = 0.3;      // for inlier_ratio / rmse in the result
  int num_threads = 0;                 // 0 = hardware concurrency
};

struct GicpResult {
  Eigen::Isometry3d T_target_source = Eigen::Isometry3d::Identity();
  bool converged = false;
  int iterations = 0;            // total over stages
  double fitness = 0.0;          // PCL fitness score (mean squared correspondence distance)
  double inlier_ratio = 0.0;     // share of source points within inlier_distance_m of target
  double rmse_m = 0.0;           // RMSE over those inliers
  size_t source_points = 0;      // after the finest stage's downsampling
  size_t target_points = 0;
};

/// Registers source onto target starting from `T_target_source_guess`. Fails with
/// InvalidArgument when either cloud has fewer than 30 points (PCL GICP crashes below ~20).
Result<GicpResult> RunGicp(const std::vector<Eigen::Vector3f>& source,
                           const std::vector<Eigen::Vector3f>& target,
                           const Eigen::Isometry3d& T_target_source_guess,
                           const GicpParams& params = {});

}  // namespace mapkeep::align
