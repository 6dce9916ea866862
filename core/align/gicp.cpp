// Generalized-ICP through PCL (Segal et al. 2009), multi-resolution. The only TU of mapkeep that
// includes pcl/registration headers (see docs BUILD-NOTES: ~20 s per TU).

#include "core/align/gicp.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <string>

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
  Eigen::Matrix4f T = T_target_source_guess.matrix().cast<float>();
  std::vector<Eigen::Vector3f> src_stage, tgt_stage;
  try {
    for (size_t s = 0; s < schedule.size(); ++s) {
      const float voxel = schedule[s];
      src_stage = Downsample(source, voxel);
      tgt_stage = Downsample(target, voxel);
      if (src_stage.size() < kMinPoints || tgt_stage.size() < kMinPoints) {
        if (s + 1 < schedule.size()) continue;  // too coarse for this cloud: skip the stage
        return Status::InvalidArgument("GICP: fewer than 30 points after " +
                                       std::to_string(voxel) + " m downsampling");
      }
      CountingGicp gicp;
      gicp.setInputSource(ToPcl(src_stage));
      gicp.setInputTarget(ToPcl(tgt_stage));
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

  // Inlier ratio / RMSE on the finest stage's clouds with our KD-tree.
  KdTree3f tree(tgt_stage);
  std::vector<Eigen::Vector3f> moved(src_stage.size());
  const Eigen::Isometry3f Tf = result.T_target_source.cast<float>();
  for (size_t i = 0; i < src_stage.size(); ++i) moved[i] = Tf * src_stage[i];
  const float inlier_m = static_cast<float>(params.inlier_distance_m);
  const std::vector<float> d = NearestDistances(moved, tree, inlier_m, params.num_threads);
  size_t inliers = 0;
  double sum_sq = 0.0;
  for (float v : d) {
    if (std::isfinite(v) && v <= inlier_m) {
      ++inliers;
      sum_sq += static_cast<double>(v) * v;
    }
  }
  result.inlier_ratio = moved.empty() ? 0.0 : static_cast<double>(inliers) / moved.size();
  result.rmse_m = inliers ? std::sqrt(sum_sq / inliers) : 0.0;
  return result;
}

}  // namespace mapkeep::align
