#pragma once
// A synthetic site for place-recognition tests: a ground plane and random box buildings,
// sampled as points, plus "scans" cut from it around robot poses (no occlusion).

#include <random>
#include <vector>

#include <Eigen/Geometry>

#include "core/common/cloud.h"

namespace mapkeep::testing {

inline PointCloud SyntheticSite(double size_m, uint32_t seed, int boxes = 60) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> pos(0.0f, static_cast<float>(size_m));
  std::uniform_real_distribution<float> dim(2.0f, 12.0f), hgt(2.0f, 8.0f), yaw(0.0f, 3.14159f);
  PointCloud c;
  for (float x = 0; x < size_m; x += 0.5f)
    for (float y = 0; y < size_m; y += 0.5f) c.points.emplace_back(x, y, 0.0f);
  for (int b = 0; b < boxes; ++b) {
    const float cx = pos(rng), cy = pos(rng), w = dim(rng), d = dim(rng) * 0.6f, h = hgt(rng), a = yaw(rng);
    const Eigen::Matrix2f R = Eigen::Rotation2Df(a).toRotationMatrix();
    // Four walls.
    for (float z = 0.25f; z < h; z += 0.4f)
      for (float s = -0.5f; s <= 0.5f; s += 0.4f / std::max(w, d)) {
        const Eigen::Vector2f q[4] = {{s * w, -d / 2}, {s * w, d / 2}, {-w / 2, s * d}, {w / 2, s * d}};
        for (const auto& v : q) {
          const Eigen::Vector2f p = R * v + Eigen::Vector2f(cx, cy);
          c.points.emplace_back(p.x(), p.y(), z);
        }
      }
  }
  return c;
}

/// Points of `site` within `range` of the sensor at T_site_sensor, in the sensor frame.
inline PointCloud CutScan(const PointCloud& site, const Eigen::Isometry3d& T_site_sensor, float range) {
  PointCloud s;
  const Eigen::Isometry3d T_sensor_site = T_site_sensor.inverse();
  const Eigen::Vector3d c = T_site_sensor.translation();
  for (size_t i = 0; i < site.size(); i += 2) {
    const Eigen::Vector3d p = site.points[i].cast<double>();
    if ((p - c).head<2>().norm() > range) continue;
    s.points.push_back((T_sensor_site * p).cast<float>());
  }
  return s;
}

}  // namespace mapkeep::testing
