#pragma once
// RANSAC for a rigid 2-D motion at known scale (x, y, yaw) from point correspondences, as
// LLMF's Algorithm 1 uses on BEV images, but with the homography restricted to what a LiDAR
// map can undergo: both images have the same metric resolution, so the scale is known and a
// minimal sample is 2 correspondences (instead of 4 for a homography).
//
// Sampling is unbiased and without replacement (seed 001, Algorithm 1): every iteration draws
// a pair of distinct correspondences uniformly, and no pair is drawn twice; when every pair
// has been tried the search stops. A sample is discarded before estimation when the two
// source points and the two target points are not the same distance apart (rigid, known
// scale).

#include <cstdint>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/status.h"

namespace mapkeep::align {

struct Correspondence2d {
  Eigen::Vector2d source = Eigen::Vector2d::Zero();
  Eigen::Vector2d target = Eigen::Vector2d::Zero();
};

struct Rigid2dRansacParams {
  int max_iterations = 5000;
  double inlier_threshold_m = 0.75;     // |T * source - target| below this is an inlier
  int min_inliers = 6;                  // hypotheses with fewer inliers are dropped
  int top_k = 4;                        // distinct hypotheses returned, best first
  double distinct_translation_m = 2.0;  // hypotheses closer than this and
  double distinct_yaw_deg = 10.0;       // this are the same hypothesis
  double min_pair_separation_m = 1.0;   // sample points closer than this are degenerate
  uint64_t seed = 42;
};

struct Rigid2dHypothesis {
  Eigen::Isometry2d T_target_source = Eigen::Isometry2d::Identity();  // least-squares on inliers
  std::vector<int> inliers;  // indices into the correspondences
  double rmse_m = 0.0;       // over the inliers
};

struct Rigid2dRansacResult {
  std::vector<Rigid2dHypothesis> hypotheses;  // best (most inliers) first; may be empty
  int iterations = 0;                         // samples drawn
};

/// Least-squares rigid 2-D transform (Kabsch/Umeyama without scale) mapping source onto target
/// over `indices` (all when empty). Needs >= 2 correspondences.
Eigen::Isometry2d FitRigid2d(const std::vector<Correspondence2d>& c,
                             const std::vector<int>& indices = {});

/// Fails with InvalidArgument on fewer than 2 correspondences or bad parameters. Finding no
/// hypothesis is not an error (empty list).
Result<Rigid2dRansacResult> EstimateRigid2dRansac(const std::vector<Correspondence2d>& c,
                                                  const Rigid2dRansacParams& params = {});

}  // namespace mapkeep::align
