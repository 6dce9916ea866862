#pragma once
// Fine registration: Generalized-ICP (Segal et al. 2009), multi-resolution, Gauss-Newton on
// mapkeep's KD-trees, every pass over the points in parallel. Contract shared by alignment,
// evaluation and the pipeline. Owned by the alignment module (issue 5).

#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/status.h"

namespace mapkeep::align {

struct GicpParams {
  double max_correspondence_m = 0.5;   // final stage correspondence distance
  int max_iterations = 50;             // per resolution stage
  double transformation_epsilon = 1e-6;
  /// Convergence: no rotation-matrix entry moved by more than this in one iteration (and no
  /// translation by transformation_epsilon, metres), PCL's GICP rule. PCL's default 2e-3
  /// stops early enough to leave ~0.5 deg errors on real scans.
  double rotation_epsilon = 1e-5;
  /// Multi-resolution schedule: voxel sizes (m) from coarse to fine; each stage's
  /// correspondence distance is max(max_correspondence_m, 3 * voxel). Empty = single stage on
  /// the input as given.
  /// Measured on the real Velodyne pair: ending at 0.25 m leaves ~0.5 deg, at 0.1 m ~0.16 deg.
  std::vector<float> voxel_schedule_m = {1.0f, 0.5f, 0.25f, 0.1f};
  int k_correspondences = 20;          // neighbours for the covariances
  double inlier_distance_m = 0.3;      // for inlier_ratio / rmse in the result
  /// Source points per stage after its voxel filter: above this, every k-th point is kept
  /// (k = ceil(n / max_source_points), deterministic). 0 = all. The alignment sets it for the
  /// stages it runs on the un-prefiltered clouds (AlignParams::full_resolution_max_source_points).
  int max_source_points = 0;
  /// Measure inlier_ratio / rmse_m of the result (a KD-tree over the finest stage's target);
  /// false leaves them 0 for a caller that measures on other clouds anyway.
  bool measure_quality = true;
  int num_threads = 0;                 // 0 = hardware concurrency
};

struct GicpResult {
  Eigen::Isometry3d T_target_source = Eigen::Isometry3d::Identity();
  bool converged = false;
  int iterations = 0;            // total over stages
  double fitness = 0.0;          // mean squared distance of the finest stage's pairs (m^2)
  double inlier_ratio = 0.0;     // share of source points within inlier_distance_m of target
  double rmse_m = 0.0;           // RMSE over those inliers
  size_t source_points = 0;      // after the finest stage's downsampling
  size_t target_points = 0;
};

/// Inlier ratio / RMSE of `source` moved by T_target_source against `target`, both
/// voxel-filtered at `voxel_m` first (0 = as given): what RunGicp reports for its finest stage.
struct RegistrationQuality {
  double inlier_ratio = 0.0;     // share of source points within inlier_distance_m of target
  double rmse_m = 0.0;           // RMSE over those inliers
  size_t source_points = 0;      // after the voxel filter
  size_t target_points = 0;
};
RegistrationQuality MeasureRegistration(const std::vector<Eigen::Vector3f>& source,
                                        const std::vector<Eigen::Vector3f>& target,
                                        const Eigen::Isometry3d& T_target_source, float voxel_m,
                                        double inlier_distance_m, int num_threads = 0);

/// Registers source onto target starting from `T_target_source_guess`. Fails with
/// InvalidArgument when either cloud has fewer than 30 points. Solved about the guessed source
/// centroid (rotations about a far-away origin left 0.15 deg of roll/pitch on change_bench
/// campus s12 with PCL's GICP, clouds ~110 m from the map origin; re-centred: 0.001 deg), with
/// PCL's covariance definition (k nearest neighbours, eigenvalues 1, 1, 0.001). Replaced PCL's
/// GICP (issue 22): same error on the real Velodyne pair, a third of the time.
Result<GicpResult> RunGicp(const std::vector<Eigen::Vector3f>& source,
                           const std::vector<Eigen::Vector3f>& target,
                           const Eigen::Isometry3d& T_target_source_guess,
                           const GicpParams& params = {});

}  // namespace mapkeep::align
