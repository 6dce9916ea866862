#pragma once
// DBSCAN (Ester et al. 1996) on a uniform grid of eps-sized cells: a point's eps-neighbours can
// only lie in its own cell and the 26 around it, so each range query touches 27 cells.
// ProbPer-LiLo V.C.1 clusters the persistence candidates with it.
//
// Definitions (the usual ones, sklearn's convention for min_points):
// - N(p) = { q : |q - p| <= eps } (p itself included);
// - p is a core point when |N(p)| >= min_points;
// - clusters are the connected components of core points under "within eps";
// - a non-core point within eps of some core point is a border point and joins the cluster of
//   its NEAREST core point (DBSCAN leaves this choice open; nearest makes it deterministic);
// - everything else is noise (label -1).
// Cluster ids are 0..num_clusters-1, numbered by the smallest core point index they hold, so the
// output depends only on the input order. Thread safety: pure function.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "core/common/status.h"

namespace mapkeep::persistence {

struct DbscanParams {
  float eps_m = 0.5f;   // neighbourhood radius, metres (> 0)
  int min_points = 8;   // |N(p)| >= min_points makes p core (p counted), >= 1
};

struct DbscanResult {
  std::vector<int32_t> labels;   // per point: cluster id, or -1 for noise
  std::vector<uint8_t> is_core;  // per point: 1 for core points
  int num_clusters = 0;
  size_t num_noise = 0;
};

/// Errors: eps_m not finite/positive, min_points < 1, non-finite coordinates (named by index).
Result<DbscanResult> Dbscan(const std::vector<Eigen::Vector3f>& points, const DbscanParams& params);

}  // namespace mapkeep::persistence
