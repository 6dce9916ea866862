#include "core/place/dom.h"

#include <gtest/gtest.h>

#include "core/common/transform.h"

namespace mapkeep::place {
namespace {

TEST(DynamicOctreeMap, HitOccupiedFreeAlongRay) {
  DomParams p;
  p.free_space_stride = 1;
  DynamicOctreeMap dom(p);
  std::vector<Eigen::Vector3f> scan = {{10.2f, 0.1f, 0.1f}};
  dom.Integrate(scan, Eigen::Isometry3d::Identity());
  EXPECT_NEAR(dom.LogOdds({10.2f, 0.1f, 0.1f}), p.log_odds_hit, 1e-6);
  for (float x = 0.6f; x < 9.5f; x += 0.5f) EXPECT_NEAR(dom.LogOdds({x, 0.1f, 0.1f}), p.log_odds_miss, 1e-6) << x;
  EXPECT_EQ(dom.LogOdds({20.f, 0.f, 0.f}), 0.0f);  // never observed
}

TEST(DynamicOctreeMap, LogOddsAreClamped) {
  DomParams p;
  p.free_space_stride = 1;
  DynamicOctreeMap dom(p);
  std::vector<Eigen::Vector3f> scan = {{5.1f, 0.1f, 0.1f}};
  for (int i = 0; i < 50; ++i) dom.Integrate(scan, Eigen::Isometry3d::Identity());
  EXPECT_FLOAT_EQ(dom.LogOdds({5.1f, 0.1f, 0.1f}), p.log_odds_max);
  EXPECT_FLOAT_EQ(dom.LogOdds({2.1f, 0.1f, 0.1f}), p.log_odds_min);
}

TEST(DynamicOctreeMap, MotionUpdateShrinksBeliefsTowardsHalf) {
  // Eq. 6: occupied stays occupied but less sure; free stays free but less sure.
  DomParams p;
  p.free_space_stride = 1;
  DynamicOctreeMap dom(p);
  std::vector<Eigen::Vector3f> scan = {{8.1f, 0.1f, 0.1f}};
  for (int i = 0; i < 3; ++i) dom.Integrate(scan, Eigen::Isometry3d::Identity());
  const float occ0 = dom.LogOdds({8.1f, 0.1f, 0.1f}), free0 = dom.LogOdds({4.1f, 0.1f, 0.1f});
  const Eigen::Isometry3d step = MakeTransform(2.0, 0.0, 0.0, 0.3);
  dom.MotionUpdate(step, step);
  const float occ1 = dom.LogOdds({8.1f, 0.1f, 0.1f}), free1 = dom.LogOdds({4.1f, 0.1f, 0.1f});
  EXPECT_GT(occ1, 0.0f);
  EXPECT_LT(occ1, occ0);
  EXPECT_LT(free1, 0.0f);
  EXPECT_GT(free1, free0);
  // A larger motion shrinks more.
  DynamicOctreeMap dom2(p);
  for (int i = 0; i < 3; ++i) dom2.Integrate(scan, Eigen::Isometry3d::Identity());
  const Eigen::Isometry3d big = MakeTransform(6.0, 0.0, 0.0, 1.0);
  dom2.MotionUpdate(big, Eigen::Isometry3d::Identity());
  EXPECT_LT(dom2.LogOdds({8.1f, 0.1f, 0.1f}), occ1);
}

TEST(DynamicOctreeMap, LeavesOutsideWindowAreDropped) {
  DomParams p;
  DynamicOctreeMap dom(p);
  std::vector<Eigen::Vector3f> scan = {{3.1f, 0.1f, 0.1f}};
  dom.Integrate(scan, Eigen::Isometry3d::Identity());
  ASSERT_GT(dom.num_leaves(), 0u);
  const Eigen::Isometry3d far = MakeTransform(500.0, 0.0, 0.0, 0.0);
  dom.MotionUpdate(Eigen::Isometry3d::Identity(), far);
  EXPECT_EQ(dom.num_leaves(), 0u);
}

TEST(DynamicOctreeMap, ProjectionIsInRobotFrame) {
  DomParams p;
  DynamicOctreeMap dom(p);
  // A wall 10 m ahead of a robot that faces +y in the odom frame.
  const Eigen::Isometry3d T_odom_robot = MakeTransform(0, 0, 0, M_PI / 2);
  std::vector<Eigen::Vector3f> wall;
  for (float s = -2; s <= 2; s += 0.1f)
    for (float z = 0; z < 2; z += 0.2f) wall.emplace_back(10.0f, s, z);  // robot frame
  dom.Integrate(wall, T_odom_robot);
  BevImage img = dom.Project(T_odom_robot);
  // Robot-frame x = 10 m (leaf centre 10.25 m) -> column (10.25 + 25) / res.
  const int col = static_cast<int>((10.25f + p.half_extent_m) / img.resolution_m);
  float on = 0, off = 0;
  for (int r = 0; r < img.size; ++r) {
    on += img.at(r, col);
    off += img.at(r, img.size - 1 - col);
  }
  EXPECT_GT(on, 0.5f);
  EXPECT_EQ(off, 0.0f);
}

}  // namespace
}  // namespace mapkeep::place
