#include <gtest/gtest.h>

#include <random>

#include "core/align/ransac.h"

namespace mapkeep::align {
namespace {

double YawDeg(const Eigen::Isometry2d& T) {
  return std::atan2(T.linear()(1, 0), T.linear()(0, 0)) * 180.0 / M_PI;
}

// A known rigid motion is recovered from correspondences of which 60% are outliers.
TEST(Rigid2dRansac, RecoversKnownMotionWithOutliers) {
  for (uint32_t seed : {1u, 2u, 3u}) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-50, 50), yaw(-M_PI, M_PI);
    std::normal_distribution<double> noise(0.0, 0.1);
    Eigen::Isometry2d T = Eigen::Isometry2d::Identity();
    T.linear() = Eigen::Rotation2Dd(yaw(rng)).toRotationMatrix();
    T.translation() = Eigen::Vector2d(u(rng), u(rng));
    std::vector<Correspondence2d> c;
    std::vector<bool> is_inlier;
    for (int i = 0; i < 250; ++i) {
      Correspondence2d k;
      k.source = {u(rng), u(rng)};
      const bool inl = i % 5 < 2;  // 40% inliers
      k.target = inl ? Eigen::Vector2d(T * k.source + Eigen::Vector2d(noise(rng), noise(rng)))
                     : Eigen::Vector2d(u(rng) * 2, u(rng) * 2);
      c.push_back(k);
      is_inlier.push_back(inl);
    }
    Rigid2dRansacParams p;
    p.inlier_threshold_m = 0.5;
    p.seed = seed;
    auto r = EstimateRigid2dRansac(c, p);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ASSERT_FALSE(r->hypotheses.empty());
    const auto& h = r->hypotheses.front();
    EXPECT_LT((h.T_target_source.translation() - T.translation()).norm(), 0.1);
    EXPECT_LT(std::abs(std::remainder(YawDeg(h.T_target_source) - YawDeg(T), 360.0)), 0.2);
    size_t true_pos = 0;
    for (int i : h.inliers) true_pos += is_inlier[static_cast<size_t>(i)];
    EXPECT_GE(true_pos, 95u);                     // nearly all 100 inliers found
    EXPECT_LE(h.inliers.size() - true_pos, 3u);   // almost no outlier accepted
  }
}

// Without replacement: with 6 correspondences there are 15 pairs; the search stops there.
TEST(Rigid2dRansac, SamplesEachPairAtMostOnce) {
  std::vector<Correspondence2d> c(6);
  for (int i = 0; i < 6; ++i) {
    c[i].source = {i * 3.0, (i % 2) * 5.0};
    c[i].target = c[i].source + Eigen::Vector2d(1, 2);
  }
  Rigid2dRansacParams p;
  p.min_inliers = 3;
  auto r = EstimateRigid2dRansac(c, p);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->iterations, 15);
  ASSERT_FALSE(r->hypotheses.empty());
  EXPECT_EQ(r->hypotheses[0].inliers.size(), 6u);
  EXPECT_LT((r->hypotheses[0].T_target_source.translation() - Eigen::Vector2d(1, 2)).norm(), 1e-9);
}

TEST(Rigid2dRansac, RejectsTooFewCorrespondences) {
  auto r = EstimateRigid2dRansac(std::vector<Correspondence2d>(1));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("at least 2"), std::string::npos);
}

TEST(Rigid2dRansac, FitMatchesClosedForm) {
  Eigen::Isometry2d T = Eigen::Isometry2d::Identity();
  T.linear() = Eigen::Rotation2Dd(2.5).toRotationMatrix();
  T.translation() = Eigen::Vector2d(-3, 4);
  std::vector<Correspondence2d> c;
  for (int i = 0; i < 10; ++i) {
    Correspondence2d k;
    k.source = {std::cos(i) * 10, std::sin(2 * i) * 7};
    k.target = T * k.source;
    c.push_back(k);
  }
  const Eigen::Isometry2d F = FitRigid2d(c);
  EXPECT_LT((F.matrix() - T.matrix()).norm(), 1e-9);
}

}  // namespace
}  // namespace mapkeep::align
