// The real recordings of tests/data/real end to end without labels (issue 21): the Ouster scans
// as a session of scans against their site's map, from a guess 1 m / 5 deg off, and the two
// Velodyne scans as prior and one-scan session without any guess. The alignment must stay where
// it was (no regression from label-free objects, the overlap gate or the prior-behind rule) and
// nothing static may be lost.
#include <cstdio>

#include <gtest/gtest.h>

#include "core/common/kdtree.h"
#include "core/io/cloud_io.h"
#include "core/pipeline/process.h"
#include "tests/common/test_support.h"

namespace mapkeep::pipeline {
namespace {

// Share of `pts` within r of the lifelong map.
double KeptShare(const std::vector<Eigen::Vector3f>& pts, const PointCloud& map, float r) {
  KdTree3f tree(map.points);
  size_t n = 0;
  for (const auto& p : pts) n += tree.AnyWithin(p, r);
  return pts.empty() ? 0.0 : static_cast<double>(n) / pts.size();
}

TEST(RealSession, OusterScansWithoutLabelsAgainstTheirMap) {
  auto map = io::ReadCloud(testing::DataPath("real/ouster_os1_128/map.ply"));
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  auto poses = io::ReadKittiPoses(testing::DataPath("real/ouster_os1_128/poses.txt"));
  ASSERT_TRUE(poses.ok()) << poses.status().ToString();
  // The session's frame is the first scan's: T_session_scan = T_map_scan0^-1 T_map_scan.
  const Isometry3d T_map_session = (*poses)[0];
  MapInput session;
  session.source = "ouster";
  session.single_map = false;
  std::vector<Eigen::Vector3f> truth_map;  // the scans in the map frame by their given poses
  for (uint32_t i = 0; i < 3; ++i) {
    char name[64];
    std::snprintf(name, sizeof(name), "real/ouster_os1_128/scan_%06u.pcd", i);
    auto s = io::ReadCloud(testing::DataPath(name));
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    const Isometry3d T_session_scan = T_map_session.inverse() * (*poses)[i];
    session.T_frame_scan.push_back(T_session_scan);
    session.scan_times_s.push_back(0.1 * i);
    for (const auto& p : s->points) {
      if (!(p.norm() > 1.0f)) continue;
      session.cloud.points.push_back((T_session_scan * p.cast<double>()).cast<float>());
      session.cloud.scan_index.push_back(i);
      truth_map.push_back(((*poses)[i] * p.cast<double>()).cast<float>());
    }
  }
  session.initial_guess = T_map_session * MakeTransform(0.7, 0.7, 0.0, 5.0 * M_PI / 180.0);
  ProcessParams params;
  auto out = RunProcess(MapInputFromCloud(*map, "ouster map"), session, params);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  const auto& a = out->report.alignment;
  const double te = TranslationError(out->report.T_map_session, T_map_session);
  const double re = RotationErrorDeg(out->report.T_map_session, T_map_session);
  std::printf("ouster: %s, %.3f m / %.3f deg from the given poses; inliers %.2f (session %.2f), "
              "structure %.2f; kept %.4f of the scans\n", a.path.c_str(), te, re, a.inlier_ratio,
              a.session_inlier_ratio, a.structure_inlier_ratio, KeptShare(truth_map, out->lifelong_map, 0.2f));
  EXPECT_TRUE(a.accepted) << a.rejection_reason;
  EXPECT_LT(te, 0.1);
  EXPECT_LT(re, 0.5);
  // About 99% of each scan lies within 0.2 m of the map (tests/data/README): a static site seen
  // three times in 0.2 s, so nearly all of it must be kept.
  EXPECT_GT(KeptShare(truth_map, out->lifelong_map, 0.2f), 0.97);
}

TEST(RealSession, VelodynePairWithoutGuessOrLabels) {
  auto target = io::ReadCloud(testing::DataPath("real/velodyne_pair/target.pcd"));
  auto source = io::ReadCloud(testing::DataPath("real/velodyne_pair/source.pcd"));
  ASSERT_TRUE(target.ok() && source.ok());
  MapInput session;
  session.source = "velodyne source";
  session.single_map = false;
  session.T_frame_scan.push_back(Isometry3d::Identity());
  session.scan_times_s.push_back(0.0);
  for (const auto& p : source->points)
    if (p.norm() > 1.0f) {
      session.cloud.points.push_back(p);
      session.cloud.scan_index.push_back(0);
    }
  ProcessParams params;
  auto out = RunProcess(MapInputFromCloud(*target, "velodyne target"), session, params);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  EXPECT_TRUE(out->report.alignment.accepted) << out->report.alignment.rejection_reason;
  std::vector<Eigen::Vector3f> moved;
  for (const auto& p : session.cloud.points) moved.push_back((out->report.T_map_session * p.cast<double>()).cast<float>());
  std::printf("velodyne: %s, kept %.4f of the session\n", out->report.alignment.path.c_str(),
              KeptShare(moved, out->lifelong_map, 0.2f));
  EXPECT_GT(KeptShare(moved, out->lifelong_map, 0.2f), 0.95);
}

}  // namespace
}  // namespace mapkeep::pipeline
