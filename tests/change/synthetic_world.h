#pragma once
// A tiny ray-cast world for change-detection tests: a ground plane z = 0 and axis-aligned
// boxes, scanned by an ideal spinning LiDAR (no noise unless asked). Returns are labelled with
// the box's label (ground: road).

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"
#include "core/common/semantic.h"

namespace mapkeep::testworld {

struct Box {
  Eigen::Vector3f lo, hi;
  uint16_t label = semantic::kBuilding;
  int id = 0;
};

struct World {
  float ground_half_extent_m = 40.0f;
  std::vector<Box> boxes;
};

struct Lidar {
  int azimuth_steps = 720;
  int elevation_steps = 32;
  float elevation_min_deg = -25.0f, elevation_max_deg = 15.0f;
  float max_range_m = 40.0f;
  float noise_m = 0.0f;
};

// Ray-box slab test; returns t of entry (> 0) or +inf.
inline float HitBox(const Eigen::Vector3f& o, const Eigen::Vector3f& d, const Box& b) {
  float t0 = 0.0f, t1 = std::numeric_limits<float>::infinity();
  for (int i = 0; i < 3; ++i) {
    if (std::abs(d[i]) < 1e-9f) {
      if (o[i] < b.lo[i] || o[i] > b.hi[i]) return std::numeric_limits<float>::infinity();
      continue;
    }
    float ta = (b.lo[i] - o[i]) / d[i], tb = (b.hi[i] - o[i]) / d[i];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
    if (t0 > t1) return std::numeric_limits<float>::infinity();
  }
  return t0 > 1e-4f ? t0 : std::numeric_limits<float>::infinity();
}

/// One scan from `origin` in the world frame; points get label, instance (= box id + 1, ground
/// 0) and scan_index.
inline PointCloud Scan(const World& w, const Eigen::Vector3f& origin, const Lidar& l,
                       uint32_t scan_index, uint32_t seed = 1) {
  PointCloud c;
  c.AddFields(Field::kLabel | Field::kInstance | Field::kScanIndex);
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, l.noise_m > 0 ? l.noise_m : 1.0f);
  for (int a = 0; a < l.azimuth_steps; ++a) {
    const float az = 2.0f * float(M_PI) * (a + 0.5f * (scan_index % 2)) / l.azimuth_steps;
    for (int e = 0; e < l.elevation_steps; ++e) {
      const float el = (l.elevation_min_deg + (l.elevation_max_deg - l.elevation_min_deg) * e /
                                                  std::max(1, l.elevation_steps - 1)) * float(M_PI) / 180.0f;
      const Eigen::Vector3f d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
      float best = std::numeric_limits<float>::infinity();
      uint16_t label = semantic::kRoad;
      uint32_t inst = 0;
      if (d.z() < 0) {
        const float t = -origin.z() / d.z();
        const Eigen::Vector3f p = origin + t * d;
        if (std::abs(p.x()) <= w.ground_half_extent_m && std::abs(p.y()) <= w.ground_half_extent_m) best = t;
      }
      for (const Box& b : w.boxes) {
        const float t = HitBox(origin, d, b);
        if (t < best) best = t, label = b.label, inst = static_cast<uint32_t>(b.id + 1);
      }
      if (!(best <= l.max_range_m)) continue;
      if (l.noise_m > 0) best += noise(rng);
      c.points.push_back(origin + best * d);
      c.label.push_back(label);
      c.instance.push_back(inst);
      c.scan_index.push_back(scan_index);
    }
  }
  return c;
}

/// Scans from every origin, accumulated (scan_index = origin index).
inline PointCloud ScanAll(const World& w, const std::vector<Eigen::Vector3f>& origins, const Lidar& l) {
  PointCloud all;
  all.AddFields(Field::kLabel | Field::kInstance | Field::kScanIndex);
  for (size_t i = 0; i < origins.size(); ++i) all.Append(Scan(w, origins[i], l, static_cast<uint32_t>(i)));
  return all;
}

inline bool InBox(const Eigen::Vector3f& p, const Box& b, float margin = 0.02f) {
  return (p.array() >= b.lo.array() - margin).all() && (p.array() <= b.hi.array() + margin).all();
}

}  // namespace mapkeep::testworld
