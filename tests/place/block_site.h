#pragma once
// A simulated block site for the end-to-end locate tests (tests/place and tests/pipeline): the
// world and a lifelong map of it, i.e. a whole loop of epoch 0 with only the points whose
// ground-truth state is static (what mapkeep keeps), at 0.1 m.

#include <gtest/gtest.h>

#include "core/common/voxel_hash.h"
#include "core/sim/simulator.h"

namespace mapkeep::testing {

struct BlockSite {
  sim::World world;
  PointCloud map;
};

inline BlockSite MakeBlockSite(uint64_t seed) {
  sim::WorldParams wp;
  wp.preset = sim::SitePreset::kBlock;
  wp.seed = seed;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  EXPECT_TRUE(world.ok()) << world.status().ToString();
  BlockSite s{std::move(*world), {}};
  sim::SessionParams sp;
  sp.epoch = 0;
  sp.seed = seed * 7 + 1;
  sp.route_start_m = 0;
  sp.scan_spacing_m = 3.0;
  double route = 0;
  for (size_t i = 0; i < s.world.route_xy_m.size(); ++i)
    route += (s.world.route_xy_m[(i + 1) % s.world.route_xy_m.size()] - s.world.route_xy_m[i]).norm();
  sp.num_scans = static_cast<int>(route / sp.scan_spacing_m) + 1;
  sim::LidarParams lidar;
  lidar.beams = 32;
  lidar.azimuth_resolution_deg = 0.8;
  auto prior = sim::SimulateSession(s.world, sp, lidar);
  EXPECT_TRUE(prior.ok());
  std::vector<uint8_t> states;
  const PointCloud all = sim::SessionCloudMap(*prior, &states);
  for (auto& st : states) st = st == 0 ? 1 : 0;
  s.map = VoxelDownsample(all.Filter(states), 0.1f);
  return s;
}

/// A 14-scan session of epoch 1 from route_start_m, in a frame turned by any yaw and shifted up
/// to 20 m, without an initial guess (what place recognition has to solve).
inline sim::SessionParams NoGuessSession(uint64_t seed, double route_start_m, bool reverse = false) {
  sim::SessionParams sp;
  sp.epoch = 1;
  sp.seed = seed;
  sp.route_start_m = route_start_m;
  sp.reverse = reverse;
  sp.num_scans = 14;
  sp.scan_spacing_m = 1.5;
  sp.session_yaw_max_deg = 180.0;
  sp.session_shift_max_m = 20.0;
  sp.write_initial_guess = false;
  return sp;
}

/// The LiDAR of those sessions (default 32 beams, 0.8 degrees in azimuth).
inline sim::LidarParams SessionLidar() {
  sim::LidarParams lidar;
  lidar.azimuth_resolution_deg = 0.8;
  return lidar;
}

}  // namespace mapkeep::testing
