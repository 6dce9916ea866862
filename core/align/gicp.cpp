// Generalized-ICP (Segal et al. 2009), multi-resolution, solved by Gauss-Newton in parallel (it
// replaced PCL's GICP, whose BFGS ran single-threaded and rebuilt a KD-tree per stage: issue 22).

#include "core/align/gicp.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <thread>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "core/common/cloud.h"
#include "core/common/kdtree.h"
#include "core/common/parallel.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::align {
namespace {

constexpr size_t kMinPoints = 30;

// The points ordered by the 4 m cell they lie in (x, then y, then z): a voxel filter returns
// them in hash order, and a KD-tree built and searched over spatially scattered memory was most
// of the registration time on a 10 M-point map (the same finding as core/eval's trees).
// The keys are unique (the index breaks ties), so sorting chunks on threads and merging them
// gives exactly the one-thread order.
std::vector<Eigen::Vector3f> SpatiallyOrdered(std::vector<Eigen::Vector3f> pts, int num_threads) {
  constexpr float kCell = 4.0f;
  using Key = std::pair<std::array<int32_t, 3>, uint32_t>;
  std::vector<Key> keys(pts.size());
  ParallelFor(pts.size(), [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i)
      keys[i] = {{static_cast<int32_t>(std::floor(pts[i].x() / kCell)), static_cast<int32_t>(std::floor(pts[i].y() / kCell)),
                  static_cast<int32_t>(std::floor(pts[i].z() / kCell))},
                 static_cast<uint32_t>(i)};
  }, num_threads);
  const size_t threads = num_threads > 0 ? static_cast<size_t>(num_threads)
                                         : std::max(1u, std::thread::hardware_concurrency());
  const size_t chunks = std::max<size_t>(1, std::min(threads, keys.size() / 65536));
  const size_t len = (keys.size() + chunks - 1) / chunks;
  ParallelFor(chunks, [&](size_t b, size_t e) {
    for (size_t c = b; c < e; ++c)
      std::sort(keys.begin() + std::min(keys.size(), c * len), keys.begin() + std::min(keys.size(), (c + 1) * len));
  }, static_cast<int>(chunks), 1);
  for (size_t c = 1; c < chunks; ++c)
    std::inplace_merge(keys.begin(), keys.begin() + std::min(keys.size(), c * len),
                       keys.begin() + std::min(keys.size(), (c + 1) * len));
  std::vector<Eigen::Vector3f> out(pts.size());
  for (size_t i = 0; i < keys.size(); ++i) out[i] = pts[keys[i].second];
  return out;
}

// Every k-th point (k = ceil(n / max_points)) when there are more than max_points (> 0).
std::vector<Eigen::Vector3f> Thin(std::vector<Eigen::Vector3f> pts, int max_points) {
  if (max_points <= 0 || pts.size() <= static_cast<size_t>(max_points)) return pts;
  const size_t cap = static_cast<size_t>(max_points);
  const size_t k = (pts.size() + cap - 1) / cap;
  size_t n = 0;
  for (size_t i = 0; i < pts.size(); i += k) pts[n++] = pts[i];
  pts.resize(n);
  return pts;
}

RegistrationQuality Measure(const std::vector<Eigen::Vector3f>& src,
                            const std::vector<Eigen::Vector3f>& tgt, const KdTree3f& tree,
                            const Eigen::Isometry3d& T_target_source, double inlier_distance_m,
                            int num_threads) {
  RegistrationQuality q;
  q.source_points = src.size();
  q.target_points = tgt.size();
  if (src.empty() || tgt.empty()) return q;
  std::vector<Eigen::Vector3f> moved(src.size());
  const Eigen::Isometry3f Tf = T_target_source.cast<float>();
  for (size_t i = 0; i < src.size(); ++i) moved[i] = Tf * src[i];
  const float inlier_m = static_cast<float>(inlier_distance_m);
  const std::vector<float> d = NearestDistances(moved, tree, inlier_m, num_threads);
  size_t inliers = 0;
  double sum_sq = 0.0;
  for (float v : d) {
    if (std::isfinite(v) && v <= inlier_m) {
      ++inliers;
      sum_sq += static_cast<double>(v) * v;
    }
  }
  q.inlier_ratio = static_cast<double>(inliers) / moved.size();
  q.rmse_m = inliers ? std::sqrt(sum_sq / inliers) : 0.0;
  return q;
}

using Covariances = std::vector<Eigen::Matrix3d>;

constexpr double kGicpEpsilon = 0.001;  // PCL's gicp_epsilon_ default

/// GICP's per-point covariances as PCL computes them (k nearest neighbours, the point itself
/// included; eigenvalues replaced by 1, 1, kGicpEpsilon), but in parallel on our KD-tree and
/// with coordinates relative to the query point (PCL 1.13 sums float products of absolute
/// coordinates, which loses precision far from the origin) and not on one thread: on the 10 M
/// map of align_bench they were most of the 0.1 m stage's time (PCL: ~5 s of 7.9 s). On the
/// caller's KD-tree of `pts` (the target's also serves the correspondence search).
/// Fills out[i] for every i of `which` (covariances are computed where a pair needs them: at
/// the 0.1 m stage a third of the target's points are ever matched).
void ComputeCovariances(const std::vector<Eigen::Vector3f>& pts, const KdTree3f& tree, int k,
                        const std::vector<uint32_t>& which, int num_threads, Covariances& out) {
  ParallelFor(which.size(), [&](size_t begin, size_t end) {
    std::vector<uint32_t> idx(static_cast<size_t>(k));
    std::vector<float> d2(static_cast<size_t>(k));
    for (size_t w = begin; w < end; ++w) {
      const uint32_t i = which[w];
      const size_t n = tree.Knn(pts[i], static_cast<size_t>(k), idx.data(), d2.data());
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      for (size_t j = 0; j < n; ++j) {
        const Eigen::Vector3d d = (pts[idx[j]] - pts[i]).cast<double>();
        mean += d;
        cov += d * d.transpose();
      }
      if (n > 0) {
        mean /= static_cast<double>(n);
        cov = cov / static_cast<double>(n) - mean * mean.transpose();
      }
      // U diag(1, 1, eps) U^T = I - (1 - eps) n n^T, n the direction of least variance.
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
      eig.computeDirect(cov);
      const Eigen::Vector3d normal = eig.eigenvectors().col(0);
      out[i] = Eigen::Matrix3d::Identity() - (1.0 - kGicpEpsilon) * normal * normal.transpose();
    }
  }, num_threads);
}

/// Covariances of one cloud computed on first use (same values as computing them all).
class LazyCovariances {
 public:
  LazyCovariances(const std::vector<Eigen::Vector3f>& pts, const KdTree3f& tree, int k, int num_threads)
      : pts_(pts), tree_(tree), k_(k), num_threads_(num_threads), cov_(pts.size()), have_(pts.size(), 0) {}
  /// Makes every covariance of `indices` available (indices may repeat).
  void Require(const std::vector<uint32_t>& indices) {
    std::vector<uint32_t> missing;
    for (uint32_t i : indices)
      if (!have_[i]) {
        have_[i] = 1;
        missing.push_back(i);
      }
    if (!missing.empty()) ComputeCovariances(pts_, tree_, k_, missing, num_threads_, cov_);
  }
  const Eigen::Matrix3d& operator[](size_t i) const { return cov_[i]; }

 private:
  const std::vector<Eigen::Vector3f>& pts_;
  const KdTree3f& tree_;
  int k_, num_threads_;
  Covariances cov_;
  std::vector<uint8_t> have_;
};

struct StageResult {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  int iterations = 0;
  bool converged = false;
  double fitness = 0.0;
};

Eigen::Matrix3d Skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

// Sums of one block of correspondences. Blocks have a fixed size and are summed in order, so the
// result does not depend on the number of threads.
struct Linearisation {
  Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> g = Eigen::Matrix<double, 6, 1>::Zero();
  double cost = 0.0;
};
constexpr size_t kBlock = 4096;

/// One resolution stage of GICP (Segal et al. 2009) by Gauss-Newton, as small_gicp and
/// fast_gicp solve it: each iteration finds the nearest target point of every source point
/// within max_corr_m, fixes the combined covariances C_t + R C_s R^T of the pairs, and takes
/// Gauss-Newton steps on sum w r^T (C_t + R C_s R^T)^-1 r (r = q - T p, perturbation T exp(d),
/// d = (rotation, translation); w the robust kernel's weight of the pair at the current pose,
/// iteratively reweighted) until the step is below the convergence thresholds or
/// kInnerSteps were taken. Every pass over the points runs in parallel. Convergence as PCL's:
/// no rotation-matrix entry moved by rotation_epsilon and no translation by
/// transformation_epsilon in one iteration.
StageResult Optimise(const std::vector<Eigen::Vector3f>& src, LazyCovariances& src_cov,
                     const std::vector<Eigen::Vector3f>& tgt, const KdTree3f& tgt_tree,
                     LazyCovariances& tgt_cov, double max_corr_m, double kernel_scale_m,
                     const GicpParams& params, const Eigen::Isometry3d& T0) {
  // Steps per correspondence set: the cost is nearly quadratic once the pairs are fixed, so a
  // second step already moves little; a third is a guard for large rotations at coarse stages.
  constexpr int kInnerSteps = 3;
  StageResult out;
  out.T = T0;
  const size_t n = src.size();
  const size_t blocks = (n + kBlock - 1) / kBlock;
  const float max_sq = static_cast<float>(max_corr_m * max_corr_m);
  // Geman-McClure on the pair's Mahalanobis distance m = r^T (C_t + R C_s R^T)^-1 r: weight
  // (c2 / (c2 + m))^2. Two planes of PCL's covariances (normal variance kGicpEpsilon each) a
  // distance e apart along their common normal have m = e^2 / (2 kGicpEpsilon), so a pair
  // kernel_scale_m off the other's plane has m = c2 and weight 1/4.
  const double c2 = kernel_scale_m > 0 ? kernel_scale_m * kernel_scale_m / (2.0 * kGicpEpsilon) : 0.0;
  std::vector<uint32_t> corr(n);
  std::vector<Eigen::Matrix3d> info(n);  // (C_t + R C_s R^T)^-1 of the pair
  std::vector<Linearisation> parts(blocks);
  constexpr uint32_t kNone = std::numeric_limits<uint32_t>::max();
  auto linearise = [&](const Eigen::Isometry3d& T) {
    const Eigen::Matrix3d R = T.linear();
    ParallelFor(blocks, [&](size_t b, size_t e) {
      for (size_t blk = b; blk < e; ++blk) {
        Linearisation L;
        for (size_t i = blk * kBlock; i < std::min(n, (blk + 1) * kBlock); ++i) {
          if (corr[i] == kNone) continue;
          const Eigen::Vector3d p = src[i].cast<double>();
          const Eigen::Vector3d r = tgt[corr[i]].cast<double>() - T * p;
          Eigen::Matrix<double, 3, 6> J;
          J.leftCols<3>() = R * Skew(p);
          J.rightCols<3>() = -R;
          const double m = r.dot(info[i] * r);
          const double w = c2 > 0 ? (c2 / (c2 + m)) * (c2 / (c2 + m)) : 1.0;
          const Eigen::Matrix<double, 6, 3> JtM = w * (J.transpose() * info[i]);
          L.H.noalias() += JtM * J;
          L.g.noalias() += JtM * r;
          L.cost += w * m;
        }
        parts[blk] = L;
      }
    }, params.num_threads, /*min_per_thread=*/1);
    Linearisation sum;
    for (const auto& L : parts) {
      sum.H += L.H;
      sum.g += L.g;
      sum.cost += L.cost;
    }
    return sum;
  };
  auto small = [&](const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
    return (a.linear() - b.linear()).cwiseAbs().maxCoeff() < params.rotation_epsilon &&
           (a.translation() - b.translation()).cwiseAbs().maxCoeff() < params.transformation_epsilon;
  };
  for (int it = 0; it < params.max_iterations; ++it) {
    const Eigen::Isometry3d T_prev = out.T;
    const Eigen::Isometry3f Tf = out.T.cast<float>();
    const Eigen::Matrix3d R = out.T.linear();
    ParallelFor(n, [&](size_t b, size_t e) {
      for (size_t i = b; i < e; ++i) {
        uint32_t j;
        float d2;
        corr[i] = tgt_tree.NearestWithin(Tf * src[i], max_sq, &j, &d2) ? j : kNone;
      }
    }, params.num_threads);
    std::vector<uint32_t> matched_src, matched_tgt;
    for (size_t i = 0; i < n; ++i)
      if (corr[i] != kNone) {
        matched_src.push_back(static_cast<uint32_t>(i));
        matched_tgt.push_back(corr[i]);
      }
    const size_t pairs = matched_src.size();
    src_cov.Require(matched_src);
    tgt_cov.Require(matched_tgt);
    ParallelFor(n, [&](size_t b, size_t e) {
      for (size_t i = b; i < e; ++i)
        if (corr[i] != kNone) info[i] = (tgt_cov[corr[i]] + R * src_cov[i] * R.transpose()).inverse();
    }, params.num_threads);
    ++out.iterations;
    if (pairs < 6) break;  // nothing to align on: not converged
    for (int step = 0; step < kInnerSteps; ++step) {
      const Linearisation L = linearise(out.T);
      const Eigen::Matrix<double, 6, 1> d = L.H.ldlt().solve(-L.g);
      if (!d.allFinite()) break;
      Eigen::Isometry3d T_new = out.T;
      const double angle = d.head<3>().norm();
      if (angle > 0) T_new.linear() = out.T.linear() * Eigen::AngleAxisd(angle, d.head<3>() / angle).toRotationMatrix();
      T_new.translation() = out.T.translation() + out.T.linear() * d.tail<3>();
      const bool tiny = small(T_new, out.T);
      out.T = T_new;
      if (tiny) break;
    }
    if (small(out.T, T_prev)) {
      out.converged = true;
      break;
    }
  }
  // Fitness: mean squared distance of the source points to their nearest target point, over
  // those within the stage's correspondence distance.
  const Eigen::Isometry3f Tf = out.T.cast<float>();
  std::vector<double> sq(blocks, 0.0);
  std::vector<size_t> cnt(blocks, 0);
  ParallelFor(blocks, [&](size_t b, size_t e) {
    for (size_t blk = b; blk < e; ++blk)
      for (size_t i = blk * kBlock; i < std::min(n, (blk + 1) * kBlock); ++i) {
        uint32_t j;
        float d2;
        if (tgt_tree.NearestWithin(Tf * src[i], max_sq, &j, &d2)) {
          sq[blk] += d2;
          ++cnt[blk];
        }
      }
  }, params.num_threads, /*min_per_thread=*/1);
  double sum = 0;
  size_t total = 0;
  for (size_t b = 0; b < blocks; ++b) {
    sum += sq[b];
    total += cnt[b];
  }
  out.fitness = total ? sum / static_cast<double>(total) : 0.0;
  return out;
}

bool AllFinite(const std::vector<Eigen::Vector3f>& pts) {
  for (const auto& p : pts)
    if (!p.allFinite()) return false;
  return true;
}

}  // namespace

RegistrationQuality MeasureRegistration(const std::vector<Eigen::Vector3f>& source,
                                        const std::vector<Eigen::Vector3f>& target,
                                        const Eigen::Isometry3d& T_target_source, float voxel_m,
                                        double inlier_distance_m, int num_threads) {
  const std::vector<Eigen::Vector3f> src = VoxelDownsamplePoints(source, voxel_m, num_threads),
                                     tgt = VoxelDownsamplePoints(target, voxel_m, num_threads);
  return Measure(src, tgt, KdTree3f(tgt), T_target_source, inlier_distance_m, num_threads);
}

Result<GicpResult> RunGicp(const std::vector<Eigen::Vector3f>& source,
                           const std::vector<Eigen::Vector3f>& target,
                           const Eigen::Isometry3d& T_target_source_guess,
                           const GicpParams& params) {
  if (source.size() < kMinPoints)
    return Status::InvalidArgument("GICP: source has " + std::to_string(source.size()) +
                                   " points, at least 30 are needed");
  if (target.size() < kMinPoints)
    return Status::InvalidArgument("GICP: target has " + std::to_string(target.size()) +
                                   " points, at least 30 are needed");
  if (!AllFinite(source) || !AllFinite(target))
    return Status::InvalidArgument("GICP: input contains NaN/Inf coordinates");
  if (!T_target_source_guess.matrix().allFinite())
    return Status::InvalidArgument("GICP: initial guess is not finite");
  if (params.max_correspondence_m <= 0 || params.max_iterations <= 0)
    return Status::InvalidArgument("GICP: max_correspondence_m and max_iterations must be > 0");
  if (!(params.robust_kernel_voxels >= 0) || !std::isfinite(params.robust_kernel_voxels))
    return Status::InvalidArgument("GICP: robust_kernel_voxels must be a finite number >= 0 (0 = off), got " +
                                   std::to_string(params.robust_kernel_voxels));

  std::vector<float> schedule = params.voxel_schedule_m;
  if (schedule.empty()) schedule.push_back(0.0f);

  GicpResult result;
  // Rotations are solved about the guessed source centroid: with the clouds ~100 m from the
  // target frame's origin, rotation and translation are so coupled that the optimiser stops a
  // tenth of a degree short (roll/pitch 0.12-0.18 deg on change_bench campus s12, with PCL's
  // GICP). The target is shifted so that the origin is that centroid, and the shift undone at
  // the end.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& p : source) centre += T_target_source_guess * p.cast<double>();
  centre /= static_cast<double>(source.size());
  const Eigen::Vector3f centre_f = centre.cast<float>();
  Eigen::Isometry3d T = T_target_source_guess;
  T.translation() -= centre;
  std::vector<Eigen::Vector3f> src_stage, tgt_stage;
  std::unique_ptr<KdTree3f> tgt_tree;  // of the last stage's target, kept for the quality measure
  for (size_t s = 0; s < schedule.size(); ++s) {
    const float voxel = schedule[s];
    src_stage = Thin(VoxelDownsamplePoints(source, voxel, params.num_threads), params.max_source_points);
    tgt_stage = SpatiallyOrdered(VoxelDownsamplePoints(target, voxel, params.num_threads), params.num_threads);
    for (auto& p : tgt_stage) p -= centre_f;
    if (src_stage.size() < kMinPoints || tgt_stage.size() < kMinPoints) {
      if (s + 1 < schedule.size()) continue;  // too coarse for this cloud: skip the stage
      return Status::InvalidArgument("GICP: fewer than 30 points after " + std::to_string(voxel) +
                                     " m downsampling");
    }
    const double max_corr = std::max(params.max_correspondence_m, 3.0 * static_cast<double>(voxel));
    const int k = std::max(5, params.k_correspondences);
    // One KD-tree per cloud and stage: the target's serves the covariances and every
    // correspondence search.
    // The two trees are built at once (nanoflann builds one on one thread).
    KdTree3f src_tree;
    {
      std::thread src_build;
      if (params.num_threads != 1) src_build = std::thread([&] { src_tree.Build(src_stage); });
      tgt_tree = std::make_unique<KdTree3f>(tgt_stage);
      if (src_build.joinable()) src_build.join();
      else src_tree.Build(src_stage);
    }
    LazyCovariances src_cov(src_stage, src_tree, k, params.num_threads);
    LazyCovariances tgt_cov(tgt_stage, *tgt_tree, k, params.num_threads);
    // The kernel's scale is the stage's resolution: one voxel (a stage without a voxel filter:
    // a third of its correspondence distance, which is 3 voxels at the coarse stages). Stages
    // coarser than robust_kernel_max_voxel_m run plain least squares.
    const double kernel_scale =
        voxel > params.robust_kernel_max_voxel_m
            ? 0.0
            : params.robust_kernel_voxels * (voxel > 0 ? static_cast<double>(voxel) : max_corr / 3.0);
    const StageResult st =
        Optimise(src_stage, src_cov, tgt_stage, *tgt_tree, tgt_cov, max_corr, kernel_scale, params, T);
    T = st.T;
    result.iterations += st.iterations;
    result.converged = st.converged;
    result.fitness = st.fitness;
  }

  Eigen::Isometry3d Td = T;
  Td.translation() += centre;
  result.T_target_source = Td;
  result.source_points = src_stage.size();
  result.target_points = tgt_stage.size();
  if (!params.measure_quality) return result;
  // Inlier ratio / RMSE on the finest stage's clouds with our KD-tree.
  const RegistrationQuality q =
      Measure(src_stage, tgt_stage, *tgt_tree, Eigen::Translation3d(-centre) * result.T_target_source,
              params.inlier_distance_m, params.num_threads);
  result.inlier_ratio = q.inlier_ratio;
  result.rmse_m = q.rmse_m;
  return result;
}

}  // namespace mapkeep::align
