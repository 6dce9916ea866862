// TUM / KITTI trajectories as session poses, and the SC-LIO-SAM / LT-mapper saver layout opened
// as a session.

#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include "core/io/trajectory.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"

namespace mapkeep::io {
namespace {

using testing::TempDir;

Isometry3d Pose(double x, double y, double z, double yaw) { return MakeTransform(x, y, z, yaw); }

void WriteTum(const std::string& path, const std::vector<double>& t,
              const std::vector<Isometry3d>& T) {
  std::ofstream f(path);
  f << "# timestamp tx ty tz qx qy qz qw\n";
  char buf[256];
  for (size_t i = 0; i < t.size(); ++i) {
    const Eigen::Quaterniond q(T[i].linear());
    std::snprintf(buf, sizeof(buf), "%.9f %.9f %.9f %.9f %.12f %.12f %.12f %.12f\n", t[i],
                  T[i].translation().x(), T[i].translation().y(), T[i].translation().z(), q.x(),
                  q.y(), q.z(), q.w());
    f << buf;
  }
}

PointCloud Scan(int i) {
  PointCloud c;
  for (int k = 0; k < 10 + i; ++k) {
    c.points.emplace_back(static_cast<float>(k), static_cast<float>(i), 1.0f);
    c.intensity.push_back(static_cast<float>(k));
  }
  return c;
}

TEST(Trajectory, TumAndKittiImportAsSessionPoses) {
  TempDir dir;
  std::filesystem::create_directories(dir.File("scans"));
  std::vector<Isometry3d> poses;
  std::vector<double> times;
  for (int i = 0; i < 4; ++i) {
    ASSERT_TRUE(WritePcd(dir.File("scans/" + std::to_string(100 + i) + ".pcd"), Scan(i)).ok());
    poses.push_back(Pose(1.0 * i, -0.5 * i, 0.1, 0.3 * i));
    times.push_back(1700000000.25 + 0.1 * i);
  }
  WriteTum(dir.File("traj_tum.txt"), times, poses);
  ASSERT_TRUE(WriteKittiPoses(dir.File("traj_kitti.txt"), poses).ok());
  for (const char* file : {"traj_tum.txt", "traj_kitti.txt"}) {
    ImportScansParams p;
    p.scans_dir = dir.File("scans");
    p.poses_path = dir.File(file);
    const std::string out = dir.File(std::string("s_") + file);
    auto n = ImportScansWithPoses(p, out);
    ASSERT_TRUE(n.ok()) << n.status().ToString();
    EXPECT_EQ(*n, 4u);
    auto s = OpenSession(out);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    ASSERT_EQ(s->num_scans(), 4u);
    for (size_t i = 0; i < 4; ++i) {
      EXPECT_LT((s->T_session_scan[i].matrix() - poses[i].matrix()).cwiseAbs().maxCoeff(), 1e-8)
          << file << " " << i;
      auto c = LoadScan(*s, i);
      ASSERT_TRUE(c.ok());
      EXPECT_EQ(c->size(), Scan(static_cast<int>(i)).size());
    }
    if (std::string(file) == "traj_tum.txt") {
      ASSERT_EQ(s->scan_times_s.size(), 4u);
      EXPECT_NEAR(s->scan_times_s[3], 0.3, 1e-6);  // float64 resolution at 1.7e9 s is 2.4e-7 s
      EXPECT_EQ(s->meta.started_at.substr(0, 19), "2023-11-14T22:13:20");
    } else {
      EXPECT_TRUE(s->scan_times_s.empty());
    }
  }
}

TEST(Trajectory, ErrorsNameFileAndLine) {
  TempDir dir;
  std::ofstream(dir.File("bad.txt")) << "0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0.5 0.5\n";
  auto r = ReadTrajectory(dir.File("bad.txt"));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("bad.txt:2"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("norm"), std::string::npos);
  std::ofstream(dir.File("seven.txt")) << "0 1 2 3 0 0 0\n";
  r = ReadTrajectory(dir.File("seven.txt"));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("seven.txt:1: 7 numbers"), std::string::npos)
      << r.status().message();
  std::ofstream(dir.File("back.txt")) << "1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n";
  r = ReadTrajectory(dir.File("back.txt"));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("backwards"), std::string::npos);
  // Pose count != scan count.
  std::filesystem::create_directories(dir.File("scans"));
  ASSERT_TRUE(WriteKittiBin(dir.File("scans/0.bin"), Scan(0)).ok());
  ASSERT_TRUE(WriteKittiBin(dir.File("scans/1.bin"), Scan(1)).ok());
  std::ofstream(dir.File("one.txt")) << "0 0 0 0 0 0 0 1\n";
  ImportScansParams p;
  p.scans_dir = dir.File("scans");
  p.poses_path = dir.File("one.txt");
  auto n = ImportScansWithPoses(p, dir.File("out"));
  ASSERT_FALSE(n.ok());
  EXPECT_NE(n.status().message().find("1 poses"), std::string::npos) << n.status().message();
  EXPECT_NE(n.status().message().find("2 scans"), std::string::npos);
}

TEST(Trajectory, ScLioSamSaverLayoutOpensAsASession) {
  TempDir dir;
  const std::string d = dir.File("sc_lio_sam");
  std::filesystem::create_directories(d + "/Scans");
  std::vector<Isometry3d> poses;
  std::ofstream times(d + "/times.txt");
  for (int i = 0; i < 3; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "%06d.pcd", i);
    ASSERT_TRUE(WritePcd(d + "/Scans/" + name, Scan(i)).ok());
    poses.push_back(Pose(2.0 * i, 0, 0, 0.1 * i));
    times << std::to_string(1650000000.5 + 0.2 * i) << "\n";
  }
  times.close();
  ASSERT_TRUE(WriteKittiPoses(d + "/optimized_poses.txt", poses).ok());
  auto s = OpenSession(d);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  ASSERT_EQ(s->num_scans(), 3u);
  EXPECT_EQ(s->meta.robot, "sc_lio_sam");
  EXPECT_NEAR(s->scan_times_s[2], 0.4, 1e-6);
  EXPECT_EQ(s->meta.started_at.substr(0, 10), "2022-04-15");
  for (size_t i = 0; i < 3; ++i) EXPECT_TRUE(s->T_session_scan[i].isApprox(poses[i], 1e-9));
  auto all = AccumulateSession(*s);
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all->size(), 10u + 11u + 12u);
  // As a mapkeep session directory (what `upload` sends): the same session.
  ASSERT_TRUE(CopyAsSessionDirectory(*s, dir.File("copy")).ok());
  auto c = OpenSession(dir.File("copy"));
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_TRUE(std::filesystem::exists(dir.File("copy/session.json")));
  ASSERT_EQ(c->num_scans(), 3u);
  EXPECT_EQ(c->meta.started_at, s->meta.started_at);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_TRUE(c->T_session_scan[i].isApprox(poses[i], 1e-9));
    EXPECT_NEAR(c->scan_times_s[i], s->scan_times_s[i], 1e-9);
  }
  auto all_copy = AccumulateSession(*c);
  ASSERT_TRUE(all_copy.ok());
  EXPECT_EQ(all_copy->points, all->points);
  // Counts that disagree are named.
  std::ofstream(d + "/optimized_poses.txt", std::ios::app) << "1 0 0 0 0 1 0 0 0 0 1 0\n";
  auto bad = OpenSession(d);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("optimized_poses.txt has 4 poses, Scans/ has 3"),
            std::string::npos)
      << bad.status().message();
}

}  // namespace
}  // namespace mapkeep::io
