#include "tests/align/align_test_util.h"

#include <cmath>
#include <fstream>

#include <gtest/gtest.h>

#include "core/common/voxel_hash.h"
#include "core/io/cloud_io.h"
#include "core/sim/simulator.h"
#include "tests/common/test_support.h"

namespace mapkeep::align::testing {

using mapkeep::testing::DataPath;

VelodynePair LoadVelodynePair() {
  VelodynePair p;
  auto t = io::ReadCloud(DataPath("real/velodyne_pair/target.pcd"));
  auto s = io::ReadCloud(DataPath("real/velodyne_pair/source.pcd"));
  EXPECT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  if (t.ok()) p.target = std::move(t).value();
  if (s.ok()) p.source = std::move(s).value();
  std::ifstream f(DataPath("real/velodyne_pair/T_target_source.txt"));
  double m[16];
  for (double& v : m) f >> v;
  EXPECT_TRUE(f.good() || f.eof());
  auto T = FromRowMajor16(m, "T_target_source.txt");
  EXPECT_TRUE(T.ok()) << T.status().ToString();
  if (T.ok()) p.T_target_source = *T;
  return p;
}

OusterData LoadOuster() {
  OusterData d;
  auto m = io::ReadCloud(DataPath("real/ouster_os1_128/map.ply"));
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  if (m.ok()) d.map = std::move(m).value();
  auto poses = io::ReadKittiPoses(DataPath("real/ouster_os1_128/poses.txt"));
  EXPECT_TRUE(poses.ok()) << poses.status().ToString();
  if (poses.ok()) d.T_map_scan = *poses;
  for (int i = 0; i < 3; ++i) {
    auto s = io::ReadCloud(DataPath("real/ouster_os1_128/scan_00000" + std::to_string(i) + ".pcd"));
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    if (!s.ok()) continue;
    PointCloud scan;
    for (const auto& p : s->points)
      if (p.norm() > 1.0f) scan.points.push_back(p);
    d.scans.push_back(std::move(scan));
  }
  return d;
}

SimPair MakeSimPair(uint64_t seed, double shift_max_m, bool other_site) {
  SimPair out;
  sim::WorldParams wp;
  wp.preset = sim::SitePreset::kBlock;
  wp.seed = seed;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  EXPECT_TRUE(world.ok()) << world.status().ToString();
  if (!world.ok()) return out;
  sim::LidarParams lidar;
  lidar.beams = 16;
  lidar.azimuth_resolution_deg = 0.8;
  lidar.max_range_m = 60.0;
  // The map: a pass of epoch 0 (map frame).
  sim::SessionParams mp;
  mp.epoch = 0;
  mp.seed = seed * 7 + 1;
  mp.num_scans = 24;
  mp.scan_spacing_m = 5.0;
  mp.route_start_m = 0.0;
  auto map_session = sim::SimulateSession(*world, mp, lidar);
  EXPECT_TRUE(map_session.ok()) << map_session.status().ToString();
  if (!map_session.ok()) return out;
  out.map = VoxelDownsample(sim::SessionCloudMap(*map_session), 0.1f);
  // The session: epoch 1, part of the same route, in its own frame.
  sim::World other;
  const sim::World* session_world = &*world;
  if (other_site) {
    auto w2 = sim::GenerateWorld(sim::DifferentSiteParams(wp));
    EXPECT_TRUE(w2.ok()) << w2.status().ToString();
    if (!w2.ok()) return out;
    other = std::move(w2).value();
    session_world = &other;
  }
  sim::SessionParams sp;
  sp.epoch = 1;
  sp.seed = seed * 7 + 2;
  sp.num_scans = 10;
  sp.scan_spacing_m = 4.0;
  sp.route_start_m = 20.0;
  sp.session_frame_at_start = false;
  sp.session_yaw_max_deg = 180.0;
  sp.session_shift_max_m = shift_max_m;
  auto session = sim::SimulateSession(*session_world, sp, lidar);
  EXPECT_TRUE(session.ok()) << session.status().ToString();
  if (!session.ok()) return out;
  PointCloud acc;
  for (size_t i = 0; i < session->scans.size(); ++i) {
    const Eigen::Isometry3f T = session->T_session_scan[i].cast<float>();
    for (const auto& p : session->scans[i].points) acc.points.push_back(T * p);
  }
  out.session = VoxelDownsample(acc, 0.1f);
  if (other_site) {
    // A session frame near the session itself (as a robot's odometry frame would be).
    Eigen::Vector3f mean = Eigen::Vector3f::Zero();
    for (const auto& p : out.session.points) mean += p;
    mean /= static_cast<float>(std::max<size_t>(1, out.session.size()));
    mean.z() = 0.0f;
    for (auto& p : out.session.points) p -= mean;
  }
  out.T_map_session = session->T_map_session;
  return out;
}

Isometry3d Perturbation(double trans_m, double dir_deg, double yaw_deg) {
  const double a = dir_deg * M_PI / 180.0;
  return MakeTransform(trans_m * std::cos(a), trans_m * std::sin(a), 0.0, yaw_deg * M_PI / 180.0);
}

}  // namespace mapkeep::align::testing
