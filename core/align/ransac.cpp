#include "core/align/ransac.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <unordered_set>

namespace mapkeep::align {

Eigen::Isometry2d FitRigid2d(const std::vector<Correspondence2d>& c,
                             const std::vector<int>& indices) {
  const size_t n = indices.empty() ? c.size() : indices.size();
  auto at = [&](size_t k) -> const Correspondence2d& {
    return indices.empty() ? c[k] : c[static_cast<size_t>(indices[k])];
  };
  Eigen::Vector2d ms = Eigen::Vector2d::Zero(), mt = Eigen::Vector2d::Zero();
  for (size_t k = 0; k < n; ++k) {
    ms += at(k).source;
    mt += at(k).target;
  }
  Eigen::Isometry2d T = Eigen::Isometry2d::Identity();
  if (n == 0) return T;
  ms /= static_cast<double>(n);
  mt /= static_cast<double>(n);
  // Closed-form 2-D Procrustes: yaw = atan2(sum cross, sum dot) of the centred pairs.
  double sdot = 0, scross = 0;
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector2d a = at(k).source - ms, b = at(k).target - mt;
    sdot += a.dot(b);
    scross += a.x() * b.y() - a.y() * b.x();
  }
  const double yaw = std::atan2(scross, sdot);
  T.linear() = Eigen::Rotation2Dd(yaw).toRotationMatrix();
  T.translation() = mt - T.linear() * ms;
  return T;
}

namespace {

double YawOf2d(const Eigen::Isometry2d& T) { return std::atan2(T.linear()(1, 0), T.linear()(0, 0)); }

void Score(const std::vector<Correspondence2d>& c, const Eigen::Isometry2d& T, double thr_sq,
           std::vector<int>* inliers, double* rmse) {
  inliers->clear();
  double s = 0;
  for (size_t i = 0; i < c.size(); ++i) {
    const double e = (T * c[i].source - c[i].target).squaredNorm();
    if (e <= thr_sq) {
      inliers->push_back(static_cast<int>(i));
      s += e;
    }
  }
  *rmse = inliers->empty() ? 0.0 : std::sqrt(s / inliers->size());
}

}  // namespace

Result<Rigid2dRansacResult> EstimateRigid2dRansac(const std::vector<Correspondence2d>& c,
                                                  const Rigid2dRansacParams& p) {
  if (c.size() < 2)
    return Status::InvalidArgument("RANSAC: " + std::to_string(c.size()) +
                                   " correspondences, at least 2 are needed");
  if (p.max_iterations <= 0 || !(p.inlier_threshold_m > 0) || p.top_k <= 0)
    return Status::InvalidArgument("RANSAC: max_iterations, inlier_threshold_m, top_k must be > 0");
  Rigid2dRansacResult result;
  const size_t n = c.size();
  const uint64_t total_pairs = static_cast<uint64_t>(n) * (n - 1) / 2;
  const double thr = p.inlier_threshold_m, thr_sq = thr * thr;
  const double min_sep_sq = p.min_pair_separation_m * p.min_pair_separation_m;
  std::mt19937_64 rng(p.seed);
  std::uniform_int_distribution<size_t> pick(0, n - 1);
  std::unordered_set<uint64_t> tried;
  std::vector<Rigid2dHypothesis> pool;  // candidate hypotheses (each refined)
  std::vector<int> inliers;
  const uint64_t budget = std::min<uint64_t>(static_cast<uint64_t>(p.max_iterations), total_pairs);
  while (static_cast<uint64_t>(result.iterations) < budget) {
    // Unbiased sampling without replacement: a uniformly drawn unordered pair never drawn before.
    size_t a = pick(rng), b = pick(rng);
    if (a == b) continue;
    if (a > b) std::swap(a, b);
    const uint64_t key = static_cast<uint64_t>(a) * n + b;
    if (!tried.insert(key).second) continue;
    ++result.iterations;
    const Eigen::Vector2d ds = c[b].source - c[a].source, dt = c[b].target - c[a].target;
    if (ds.squaredNorm() < min_sep_sq || dt.squaredNorm() < min_sep_sq) continue;
    // Known scale: the pair must be equally long in both images (within 2 thresholds).
    if (std::abs(ds.norm() - dt.norm()) > 2.0 * thr) continue;
    const Eigen::Isometry2d T = FitRigid2d(c, {static_cast<int>(a), static_cast<int>(b)});
    double rmse = 0;
    Score(c, T, thr_sq, &inliers, &rmse);
    if (static_cast<int>(inliers.size()) < std::max(p.min_inliers, 2)) continue;
    // Merge with an equivalent hypothesis or add.
    const double yaw = YawOf2d(T);
    bool merged = false;
    for (auto& h : pool) {
      const double dyaw = std::remainder(yaw - YawOf2d(h.T_target_source), 2 * M_PI);
      if ((h.T_target_source.translation() - T.translation()).norm() < p.distinct_translation_m &&
          std::abs(dyaw) * 180.0 / M_PI < p.distinct_yaw_deg) {
        if (inliers.size() > h.inliers.size()) {
          h.T_target_source = T;
          h.inliers = inliers;
          h.rmse_m = rmse;
        }
        merged = true;
        break;
      }
    }
    if (!merged) pool.push_back({T, inliers, rmse});
  }
  // Least-squares refinement on the inliers (two rounds: refit, rescore).
  for (auto& h : pool) {
    for (int round = 0; round < 2; ++round) {
      const Eigen::Isometry2d T = FitRigid2d(c, h.inliers);
      double rmse = 0;
      Score(c, T, thr_sq, &inliers, &rmse);
      if (inliers.size() < h.inliers.size()) break;
      h.T_target_source = T;
      h.inliers = inliers;
      h.rmse_m = rmse;
    }
  }
  std::sort(pool.begin(), pool.end(), [](const Rigid2dHypothesis& x, const Rigid2dHypothesis& y) {
    if (x.inliers.size() != y.inliers.size()) return x.inliers.size() > y.inliers.size();
    return x.rmse_m < y.rmse_m;
  });
  // Drop duplicates created by refinement, keep top_k.
  for (auto& h : pool) {
    bool dup = false;
    for (const auto& k : result.hypotheses) {
      const double dyaw = std::remainder(YawOf2d(h.T_target_source) - YawOf2d(k.T_target_source), 2 * M_PI);
      if ((h.T_target_source.translation() - k.T_target_source.translation()).norm() <
              p.distinct_translation_m &&
          std::abs(dyaw) * 180.0 / M_PI < p.distinct_yaw_deg) {
        dup = true;
        break;
      }
    }
    if (!dup) result.hypotheses.push_back(std::move(h));
    if (static_cast<int>(result.hypotheses.size()) >= p.top_k) break;
  }
  return result;
}

}  // namespace mapkeep::align
