// The evaluation on real recordings (tests/data/real): three Ouster scans put into the map
// frame by their poses must agree with the map they were built into.
#include <cstdio>

#include <gtest/gtest.h>

#include "core/eval/metrics.h"
#include "core/io/cloud_io.h"
#include "tests/common/test_support.h"

namespace mapkeep::eval {
namespace {

TEST(RealData, OusterScansAgreeWithTheirMap) {
  auto map = io::ReadCloud(testing::DataPath("real/ouster_os1_128/map.ply"));
  ASSERT_TRUE(map.ok()) << map.status().ToString();
  auto poses = io::ReadKittiPoses(testing::DataPath("real/ouster_os1_128/poses.txt"));
  ASSERT_TRUE(poses.ok()) << poses.status().ToString();
  std::vector<Eigen::Vector3f> scans;
  for (size_t i = 0; i < 3; ++i) {
    char name[64];
    std::snprintf(name, sizeof(name), "real/ouster_os1_128/scan_%06zu.pcd", i);
    auto s = io::ReadCloud(testing::DataPath(name));
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    for (const auto& p : s->points)
      if (p.norm() > 1.0f) scans.push_back(((*poses)[i] * p.cast<double>()).cast<float>());
  }
  MapQualityParams params;
  params.register_to_gt = false;
  params.compute_mme = false;
  auto r = EvaluateMapQuality(scans, map->points, params);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_GT(r->per_tau[0].com, 0.95);
  EXPECT_LT(r->per_tau[0].ac_m, 0.08);
  EXPECT_GT(r->per_tau[0].coverage, 0.95);
  EXPECT_LT(r->chamfer_m, 0.15);
  // The same scans displaced by 0.5 m are clearly worse: the metrics see misalignment.
  for (auto& p : scans) p.x() += 0.5f;
  auto shifted = EvaluateMapQuality(scans, map->points, params);
  ASSERT_TRUE(shifted.ok());
  EXPECT_LT(shifted->per_tau[0].com, r->per_tau[0].com - 0.2);
  EXPECT_GT(shifted->chamfer_m, r->chamfer_m + 0.1);
}

}  // namespace
}  // namespace mapkeep::eval
