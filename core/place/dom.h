#pragma once
// Dynamic octree mapping (DOM), seed 002 section II.A, eq. 1-6.
//
// A local occupancy map tied to the robot: leaves of a fixed edge (the octree's lowest level;
// stored in a flat voxel hash, which is what an octree's leaf level amounts to without the
// inner nodes we never query) hold clamped log-odds L(n). Each scan adds L(hit) to the leaf of
// every return and L(miss) to the leaves its ray passes through (eq. 2-3, P(n) = 0.5). Each
// motion step multiplies every log-odds by a factor N in (0, 1) that shrinks with the
// odometry uncertainty of the step (eq. 4): occupied beliefs decrease towards 0.5 and free
// beliefs increase towards 0.5 (eq. 6). Leaves that leave the window around the robot are
// dropped. The bird's-eye view of occupied leaves is the local image used for place
// recognition (the paper: 64 x 64 pixels over 50 m x 50 m).
//
// Frames: the map is kept in the odometry frame ("odom"); BEV images are in the gravity-aligned
// robot frame (yaw of T_odom_robot only), x forward = image column, y left = image row up.

#include <cstdint>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/cloud.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::place {

struct DomParams {
  float leaf_size_m = 0.5f;        // octree leaf edge
  float half_extent_m = 25.0f;     // window half-size (50 m x 50 m as in the paper)
  float max_range_m = 60.0f;       // returns beyond are ignored
  float log_odds_hit = 0.85f;      // L(n|z_t) for a return in the leaf
  float log_odds_miss = -0.4f;     // L(n|z_t) for a ray passing through
  float log_odds_min = -2.0f;      // clamping (OctoMap-style) keeps the map adaptable
  float log_odds_max = 3.5f;
  int free_space_stride = 4;       // trace every k-th ray for free space (hits: all)
  // Motion model of eq. 4: N = exp(-0.5 * (sigma / leaf)^2) with sigma the odometry
  // uncertainty of the step at the leaf: sigma_t * |dt| + sigma_r * |dyaw| * lever arm.
  float odom_sigma_per_m = 0.02f;    // metres of uncertainty per metre travelled
  float odom_sigma_per_rad = 0.02f;  // radians of uncertainty per radian turned
  // BEV projection of occupied leaves.
  int image_size_px = 64;
  float occupied_log_odds = 0.4f;  // leaves with L above are occupied (P > 0.6)
  float z_min_m = -1.2f;           // height band relative to the sensor that is projected
  float z_max_m = 2.5f;
};

/// Row-major image_size x image_size floats in [0, 1]: per pixel the share of the height band
/// occupied (number of occupied leaves in the column / leaves in the band).
struct BevImage {
  int size = 0;
  float resolution_m = 0.0f;
  std::vector<float> pixels;
  float at(int row, int col) const { return pixels[static_cast<size_t>(row) * size + col]; }
};

class DynamicOctreeMap {
 public:
  explicit DynamicOctreeMap(const DomParams& params = {});

  /// Integrates one scan: points in the sensor frame, T_odom_sensor its pose (eq. 2).
  void Integrate(const std::vector<Eigen::Vector3f>& points_sensor,
                 const Eigen::Isometry3d& T_odom_sensor);
  /// Motion update for the step T_prev_curr of the robot (eq. 4), then drops leaves outside
  /// the window around `T_odom_robot`.
  void MotionUpdate(const Eigen::Isometry3d& T_prev_curr, const Eigen::Isometry3d& T_odom_robot);
  /// BEV of occupied leaves around the robot (gravity-aligned robot frame).
  BevImage Project(const Eigen::Isometry3d& T_odom_robot) const;

  size_t num_leaves() const { return keys_.size(); }
  /// Log-odds of the leaf containing p (0 = unknown).
  float LogOdds(const Eigen::Vector3f& p_odom) const;
  const DomParams& params() const { return params_; }

 private:
  uint32_t LeafIndex(const VoxelKey& key);
  void Add(const VoxelKey& key, float delta);
  void Compact(const Eigen::Vector3d& center);

  DomParams params_;
  float inv_leaf_;
  VoxelMap index_;
  std::vector<VoxelKey> keys_;
  std::vector<float> log_odds_;
};

/// The same BEV for an already-built map (e.g. the prior map from the store): every map point
/// in the band counts as an occupied leaf. T_map_robot gives the centre and axes.
BevImage ProjectPoints(const std::vector<Eigen::Vector3f>& points_map,
                       const Eigen::Isometry3d& T_map_robot, const DomParams& params);

/// Gravity-aligned version of a pose: keeps translation and yaw, drops roll and pitch.
Eigen::Isometry3d YawOnly(const Eigen::Isometry3d& T);

}  // namespace mapkeep::place
