#include <gtest/gtest.h>

#include <cstdio>

#include "core/align/gicp.h"
#include "tests/align/align_test_util.h"

namespace mapkeep::align {
namespace {

// GICP from a small perturbation of the true pose recovers T_target_source of the real
// Velodyne pair (fast_gicp's sample data).
TEST(Gicp, RecoversVelodyneRelativePose) {
  const auto pair = testing::LoadVelodynePair();
  ASSERT_GT(pair.source.size(), 60000u);
  const Isometry3d guess = pair.T_target_source * testing::Perturbation(0.8, 40.0, 4.0);
  auto r = RunGicp(pair.source.points, pair.target.points, guess);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const double te = TranslationError(r->T_target_source, pair.T_target_source);
  const double re = RotationErrorDeg(r->T_target_source, pair.T_target_source);
  std::printf("gicp: err %.3f m %.3f deg, inliers %.2f rmse %.3f iters %d\n", te, re,
              r->inlier_ratio, r->rmse_m, r->iterations);
  EXPECT_LT(te, 0.05);
  EXPECT_LT(re, 0.3);
  EXPECT_GT(r->inlier_ratio, 0.7);
  EXPECT_GT(r->iterations, 0);
  EXPECT_LT(r->rmse_m, 0.3);
}

TEST(Gicp, RejectsTinyAndNonFiniteClouds) {
  std::vector<Eigen::Vector3f> tiny(20, Eigen::Vector3f::Zero()), ok(100);
  for (size_t i = 0; i < ok.size(); ++i) ok[i] = {float(i % 10), float(i / 10), 0.1f * (i % 3)};
  auto a = RunGicp(tiny, ok, Isometry3d::Identity());
  ASSERT_FALSE(a.ok());
  EXPECT_EQ(a.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(a.status().message().find("source has 20 points"), std::string::npos);
  auto b = RunGicp(ok, tiny, Isometry3d::Identity());
  ASSERT_FALSE(b.ok());
  EXPECT_NE(b.status().message().find("target has 20 points"), std::string::npos);
  auto bad = ok;
  bad[5].x() = std::numeric_limits<float>::quiet_NaN();
  auto c = RunGicp(bad, ok, Isometry3d::Identity());
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.status().message().find("NaN"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::align
