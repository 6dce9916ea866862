// Generalized-ICP through PCL (Segal et al. 2009), multi-resolution. The only TU of mapkeep that
// includes pcl/registration headers (see docs BUILD-NOTES: ~20 s per TU).

#include "core/align/gicp.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <memory>
#include <string>

#include <Eigen/Eigenvalues>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>

#include "core/common/cloud.h"
#include "core/common/kdtree.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::align {
namespace {

constexpr size_t kMinPoints = 30;

// Exposes the iteration count PCL keeps protected.
class CountingGicp : public pcl::GeneralizedIterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ> {
 public:
  int iterations() const { return nr_iterations_; }
};

std::vector<Eigen::Vector3f> Downsample(const std::vector<Eigen::Vector3f>& pts, float voxel_m) {
  if (voxel_m <= 0.0f) return pts;
  PointCloud cloud;
  cloud.points = pts;
  return VoxelDownsample(cloud, voxel_m).points;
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
                            const std::vector<Eigen::Vector3f>& tgt,
                            const Eigen::Isometry3d& T_target_source, double inlier_distance_m,
                            int num_threads) {
  RegistrationQuality q;
  q.source_points = src.size();
  q.target_points = tgt.size();
  if (src.empty() || tgt.empty()) return q;
  KdTree3f tree(tgt);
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

using Covariances = CountingGicp::MatricesVector;

/// GICP's per-point covariances as PCL computes them (k nearest neighbours, the point itself
/// included; eigenvalues replaced by 1, 1, kGicpEpsilon), but in parallel on our KD-tree and
/// with coordinates relative to the query point (PCL 1.13 sums float products of absolute
/// coordinates, which loses precision far from the origin) and not on one thread: on the 10 M
/// map of align_bench they were most of the 0.1 m stage's time (PCL: ~5 s of 7.9 s).
std::shared_ptr<Covariances> ComputeCovariances(const std::vector<Eigen::Vector3f>& pts, int k,
                                                int num_threads) {
  constexpr double kGicpEpsilon = 0.001;  // PCL's gicp_epsilon_ default
  auto out = std::make_shared<Covariances>(pts.size());
  const KdTree3f tree(pts);
  ParallelFor(pts.size(), [&](size_t begin, size_t end) {
    std::vector<uint32_t> idx(static_cast<size_t>(k));
    std::vector<float> d2(static_cast<size_t>(k));
    for (size_t i = begin; i < end; ++i) {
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
      (*out)[i] = Eigen::Matrix3d::Identity() - (1.0 - kGicpEpsilon) * normal * normal.transpose();
    }
  }, num_threads);
  return out;
}

pcl::PointCloud<pcl::PointXYZ>::Ptr ToPcl(const std::vector<Eigen::Vector3f>& pts) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr out(new pcl::PointCloud<pcl::PointXYZ>);
  out->resize(pts.size());
  for (size_t i = 0; i < pts.size(); ++i) (*out)[i] = pcl::PointXYZ(pts[i].x(), pts[i].y(), pts[i].z());
  out->width = static_cast<uint32_t>(pts.size());
  out->height = 1;
  out->is_dense = true;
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
  return Measure(Downsample(source, voxel_m), Downsample(target, voxel_m), T_target_source,
                 inlier_distance_m, num_threads);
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

  std::vector<float> schedule = params.voxel_schedule_m;
  if (schedule.empty()) schedule.push_back(0.0f);

  GicpResult result;
  // PCL rotates about the target frame's origin: with the clouds ~100 m from it, rotation and
  // translation are so coupled that BFGS stops a tenth of a degree short (roll/pitch 0.12-0.18
  // deg on change_bench campus s12, left there by every later stage). The target is shifted so
  // that the origin is the guessed source centroid, and the shift undone at the end.
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& p : source) centre += T_target_source_guess * p.cast<double>();
  centre /= static_cast<double>(source.size());
  const Eigen::Vector3f centre_f = centre.cast<float>();
  Eigen::Matrix4d T0 = T_target_source_guess.matrix();
  T0.block<3, 1>(0, 3) -= centre;
  Eigen::Matrix4f T = T0.cast<float>();
  std::vector<Eigen::Vector3f> src_stage, tgt_stage;
  try {
    for (size_t s = 0; s < schedule.size(); ++s) {
      const float voxel = schedule[s];
      src_stage = Thin(Downsample(source, voxel), params.max_source_points);
      tgt_stage = Downsample(target, voxel);
      for (auto& p : tgt_stage) p -= centre_f;
      if (src_stage.size() < kMinPoints || tgt_stage.size() < kMinPoints) {
        if (s + 1 < schedule.size()) continue;  // too coarse for this cloud: skip the stage
        return Status::InvalidArgument("GICP: fewer than 30 points after " +
                                       std::to_string(voxel) + " m downsampling");
      }
      CountingGicp gicp;
      gicp.setInputSource(ToPcl(src_stage));
      gicp.setInputTarget(ToPcl(tgt_stage));
      const int k = std::max(5, params.k_correspondences);
      gicp.setSourceCovariances(ComputeCovariances(src_stage, k, params.num_threads));
      gicp.setTargetCovariances(ComputeCovariances(tgt_stage, k, params.num_threads));
      gicp.setMaxCorrespondenceDistance(
          std::max(params.max_correspondence_m, 3.0 * static_cast<double>(voxel)));
      gicp.setMaximumIterations(params.max_iterations);
      gicp.setTransformationEpsilon(params.transformation_epsilon);
      gicp.setRotationEpsilon(params.rotation_epsilon);
      gicp.setMaximumOptimizerIterations(20);
      gicp.setCorrespondenceRandomness(std::max(5, params.k_correspondences));
      pcl::PointCloud<pcl::PointXYZ> aligned;
      gicp.align(aligned, T);
      result.iterations += gicp.iterations();
      result.converged = gicp.hasConverged();
      const Eigen::Matrix4f T_new = gicp.getFinalTransformation();
      if (!T_new.allFinite()) return Status::Internal("GICP produced a non-finite transform");
      T = T_new;
      result.fitness = gicp.getFitnessScore(std::max(params.max_correspondence_m,
                                                     3.0 * static_cast<double>(voxel)));
    }
  } catch (const std::exception& e) {
    return Status::Internal(std::string("GICP (PCL) failed: ") + e.what());
  } catch (...) {
    return Status::Internal("GICP (PCL) failed with an unknown exception");
  }

  Eigen::Matrix4d Td = T.cast<double>();
  Td.block<3, 1>(0, 3) += centre;
  // Re-orthonormalise the float rotation.
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(Td.block<3, 3>(0, 0), Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d R = svd.matrixU() * svd.matrixV().transpose();
  if (R.determinant() < 0) {
    Eigen::Matrix3d U = svd.matrixU();
    U.col(2) *= -1.0;
    R = U * svd.matrixV().transpose();
  }
  result.T_target_source.linear() = R;
  result.T_target_source.translation() = Td.block<3, 1>(0, 3);
  result.source_points = src_stage.size();
  result.target_points = tgt_stage.size();
  if (!params.measure_quality) return result;
  // Inlier ratio / RMSE on the finest stage's clouds with our KD-tree.
  const RegistrationQuality q =
      Measure(src_stage, tgt_stage, Eigen::Translation3d(-centre) * result.T_target_source,
              params.inlier_distance_m, params.num_threads);
  result.inlier_ratio = q.inlier_ratio;
  result.rmse_m = q.rmse_m;
  return result;
}

}  // namespace mapkeep::align
