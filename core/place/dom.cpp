#include "core/place/dom.h"

#include <algorithm>
#include <cmath>

namespace mapkeep::place {

Eigen::Isometry3d YawOnly(const Eigen::Isometry3d& T) {
  const double yaw = std::atan2(T.linear()(1, 0), T.linear()(0, 0));
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  out.translation() = T.translation();
  return out;
}

DynamicOctreeMap::DynamicOctreeMap(const DomParams& params)
    : params_(params), inv_leaf_(1.0f / params.leaf_size_m) {
  index_.Reserve(1 << 16);
}

uint32_t DynamicOctreeMap::LeafIndex(const VoxelKey& key) {
  const uint32_t next = static_cast<uint32_t>(keys_.size());
  const uint32_t idx = index_.Insert(key, next);
  if (idx == next) {
    keys_.push_back(key);
    log_odds_.push_back(0.0f);
  }
  return idx;
}

void DynamicOctreeMap::Add(const VoxelKey& key, float delta) {
  float& l = log_odds_[LeafIndex(key)];
  l = std::clamp(l + delta, params_.log_odds_min, params_.log_odds_max);
}

float DynamicOctreeMap::LogOdds(const Eigen::Vector3f& p_odom) const {
  const uint32_t idx = index_.Find(ToVoxelKey(p_odom, inv_leaf_));
  return idx == VoxelMap::kEmpty ? 0.0f : log_odds_[idx];
}

void DynamicOctreeMap::Integrate(const std::vector<Eigen::Vector3f>& points_sensor,
                                 const Eigen::Isometry3d& T_odom_sensor) {
  const Eigen::Matrix3f R = T_odom_sensor.linear().cast<float>();
  const Eigen::Vector3f t = T_odom_sensor.translation().cast<float>();
  const float max_r2 = params_.max_range_m * params_.max_range_m;
  const VoxelKey origin_key = ToVoxelKey(t, inv_leaf_);
  std::vector<VoxelKey> hits;
  hits.reserve(points_sensor.size());
  size_t ray = 0;
  for (const auto& ps : points_sensor) {
    const float r2 = ps.squaredNorm();
    if (!(r2 <= max_r2) || r2 < 1e-4f) continue;
    const Eigen::Vector3f p = R * ps + t;
    const VoxelKey end = ToVoxelKey(p, inv_leaf_);
    hits.push_back(end);
    if (params_.free_space_stride <= 0 || (ray++ % static_cast<size_t>(params_.free_space_stride)) != 0)
      continue;
    // 3-D DDA (Amanatides & Woo) from the sensor to the leaf before the hit.
    const Eigen::Vector3f o = t * inv_leaf_;
    const Eigen::Vector3f d = (p - t) * inv_leaf_;
    int key[3] = {origin_key.x, origin_key.y, origin_key.z};
    const int end_key[3] = {end.x, end.y, end.z};
    int step[3];
    float t_max[3], t_delta[3];
    for (int a = 0; a < 3; ++a) {
      if (d[a] > 0) {
        step[a] = 1;
        t_max[a] = (std::floor(o[a]) + 1.0f - o[a]) / d[a];
        t_delta[a] = 1.0f / d[a];
      } else if (d[a] < 0) {
        step[a] = -1;
        t_max[a] = (o[a] - std::floor(o[a])) / -d[a];
        t_delta[a] = -1.0f / d[a];
      } else {
        step[a] = 0;
        t_max[a] = 1e30f;
        t_delta[a] = 1e30f;
      }
    }
    for (int guard = 0; guard < 4096; ++guard) {
      if (key[0] == end_key[0] && key[1] == end_key[1] && key[2] == end_key[2]) break;
      Add({key[0], key[1], key[2]}, params_.log_odds_miss);
      const int a = (t_max[0] < t_max[1]) ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
      if (t_max[a] > 1.0f) break;
      key[a] += step[a];
      t_max[a] += t_delta[a];
    }
  }
  // Hits after free space so that a leaf both passed and hit in one scan ends occupied.
  for (const auto& k : hits) Add(k, params_.log_odds_hit);
}

void DynamicOctreeMap::MotionUpdate(const Eigen::Isometry3d& T_prev_curr,
                                    const Eigen::Isometry3d& T_odom_robot) {
  const double dt = T_prev_curr.translation().norm();
  const double dyaw = std::abs(std::atan2(T_prev_curr.linear()(1, 0), T_prev_curr.linear()(0, 0)));
  const Eigen::Vector3d c = T_odom_robot.translation();
  const double leaf = params_.leaf_size_m;
  for (size_t i = 0; i < keys_.size(); ++i) {
    const Eigen::Vector3d p((keys_[i].x + 0.5) * leaf, (keys_[i].y + 0.5) * leaf, (keys_[i].z + 0.5) * leaf);
    const double lever = (p - c).head<2>().norm();
    const double sigma = params_.odom_sigma_per_m * dt + params_.odom_sigma_per_rad * dyaw * lever;
    const double s = sigma / leaf;
    log_odds_[i] *= static_cast<float>(std::exp(-0.5 * s * s));  // eq. 4, N in (0, 1]
  }
  Compact(c);
}

void DynamicOctreeMap::Compact(const Eigen::Vector3d& center) {
  const double lim = params_.half_extent_m * 1.5 + params_.leaf_size_m;
  const double leaf = params_.leaf_size_m;
  size_t w = 0;
  for (size_t i = 0; i < keys_.size(); ++i) {
    const double x = (keys_[i].x + 0.5) * leaf - center.x();
    const double y = (keys_[i].y + 0.5) * leaf - center.y();
    const bool keep = std::abs(x) <= lim && std::abs(y) <= lim && std::abs(log_odds_[i]) > 1e-3f;
    if (keep) {
      keys_[w] = keys_[i];
      log_odds_[w] = log_odds_[i];
      ++w;
    }
  }
  if (w == keys_.size()) return;
  keys_.resize(w);
  log_odds_.resize(w);
  index_.Clear();
  for (size_t i = 0; i < w; ++i) index_.Insert(keys_[i], static_cast<uint32_t>(i));
}

namespace {

// Accumulates occupied leaf centres (odom or map frame) into a robot-centred BEV.
class BevAccumulator {
 public:
  BevAccumulator(const Eigen::Isometry3d& T_frame_robot, const DomParams& p)
      : T_robot_frame_(YawOnly(T_frame_robot).inverse()), p_(p) {
    img_.size = p.image_size_px;
    img_.resolution_m = 2.0f * p.half_extent_m / static_cast<float>(p.image_size_px);
    img_.pixels.assign(static_cast<size_t>(img_.size) * img_.size, 0.0f);
    band_leaves_ = std::max(1.0f, (p.z_max_m - p.z_min_m) / p.leaf_size_m);
  }
  void Add(const Eigen::Vector3d& leaf_center_frame) {
    const Eigen::Vector3d q = T_robot_frame_ * leaf_center_frame;
    if (q.z() < p_.z_min_m || q.z() > p_.z_max_m) return;
    const int col = static_cast<int>(std::floor((q.x() + p_.half_extent_m) / img_.resolution_m));
    const int row = static_cast<int>(std::floor((p_.half_extent_m - q.y()) / img_.resolution_m));
    if (col < 0 || row < 0 || col >= img_.size || row >= img_.size) return;
    float& v = img_.pixels[static_cast<size_t>(row) * img_.size + col];
    // Each leaf adds its share of the column, scaled by how many leaves fit in a pixel's area.
    const float leaves_per_px = std::max(1.0f, (img_.resolution_m * img_.resolution_m) /
                                                   (p_.leaf_size_m * p_.leaf_size_m));
    v = std::min(1.0f, v + 1.0f / (band_leaves_ * leaves_per_px) * 4.0f);
  }
  BevImage Take() { return std::move(img_); }

 private:
  Eigen::Isometry3d T_robot_frame_;
  DomParams p_;
  BevImage img_;
  float band_leaves_;
};

}  // namespace

BevImage DynamicOctreeMap::Project(const Eigen::Isometry3d& T_odom_robot) const {
  BevAccumulator acc(T_odom_robot, params_);
  const double leaf = params_.leaf_size_m;
  for (size_t i = 0; i < keys_.size(); ++i) {
    if (log_odds_[i] <= params_.occupied_log_odds) continue;
    acc.Add(Eigen::Vector3d((keys_[i].x + 0.5) * leaf, (keys_[i].y + 0.5) * leaf, (keys_[i].z + 0.5) * leaf));
  }
  return acc.Take();
}

BevImage ProjectPoints(const std::vector<Eigen::Vector3f>& points_map,
                       const Eigen::Isometry3d& T_map_robot, const DomParams& params) {
  // Voxelize the points in the window into leaves, then project the occupied leaves.
  const float inv = 1.0f / params.leaf_size_m;
  const Eigen::Vector3f c = T_map_robot.translation().cast<float>();
  const float lim = params.half_extent_m * 1.42f;
  VoxelMap leaves(4096);
  BevAccumulator acc(T_map_robot, params);
  const double leaf = params.leaf_size_m;
  uint32_t n = 0;
  for (const auto& p : points_map) {
    if (std::abs(p.x() - c.x()) > lim || std::abs(p.y() - c.y()) > lim) continue;
    const float dz = p.z() - c.z();
    if (dz < params.z_min_m - 1.0f || dz > params.z_max_m + 1.0f) continue;
    const VoxelKey k = ToVoxelKey(p, inv);
    if (leaves.Insert(k, n) == n) {
      ++n;
      acc.Add(Eigen::Vector3d((k.x + 0.5) * leaf, (k.y + 0.5) * leaf, (k.z + 0.5) * leaf));
    }
  }
  return acc.Take();
}

}  // namespace mapkeep::place
