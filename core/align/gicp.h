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
  /// Robust kernel (Geman-McClure on each pair's Mahalanobis distance), its scale in voxels of
  /// the stage: a pair one voxel off the other cloud's plane weighs a quarter, three voxels (the
  /// correspondence distance) 1/100. 0 = plain least squares. Surface that changed between the
  /// clouds (a car re-parked 0.3-1 m away, a moved container, a new fence) lies within the
  /// correspondence distance and pulls a least-squares pose off by centimetres; GICP's own
  /// covariances do not weigh those pairs down. The scale is the stage's resolution, so it needs
  /// no tuning per sensor. Measured (heldout_bench, same sessions, without -> with): held-out
  /// worlds 101-105 translation error RMS 0.025 -> 0.006 m (median 0.023 -> 0.005, max 0.044 ->
  /// 0.013), development 1-5 0.029 -> 0.011 m; real Velodyne pair 0.157 -> 0.116 deg.
  double robust_kernel_voxels = 1.0;
  /// ... on the stages whose voxel is at most this; coarser stages run plain least squares. They
  /// pull a guess metres off in (3 deg of heading puts a session's far half 2-3 m from its map),
  /// and there every pair of a wall counts while the matched ground, which a kernel keeps, says
  /// nothing about the heading. Held-out town 103, hdl64e, session 3 (no BEV match, so its
  /// 1 m / 3 deg guess is the only path): with the kernel on every stage both the labelled and
  /// the unlabelled run were refused (structure inlier ratio 14% / 12%), from the true pose
  /// both were placed 0.016 m off; with the coarse stages plain the labelled run is placed
  /// 0.016 m off and the unlabelled one is still refused (9%; without any kernel it was placed
  /// and the labelled one refused): this session sits at the edge of GICP's basin either way.
  /// The finer stages start within a few centimetres and remove what the coarse ones were
  /// pulled by.
  float robust_kernel_max_voxel_m = 0.25f;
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
