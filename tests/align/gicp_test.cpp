#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "core/align/gicp.h"
#include "tests/align/align_test_util.h"
#include "tests/common/test_support.h"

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

// max_source_points keeps every k-th source point of a stage: the finest stage's source is
// capped (half of the 0.1 m stage's 16k points) and the pose stays within a few millimetres /
// hundredths of a degree of the uncapped run (measured 1 mm / 0.032 deg).
TEST(Gicp, SourceCapThinsTheStageAndKeepsThePose) {
  const auto pair = testing::LoadVelodynePair();
  const Isometry3d guess = pair.T_target_source * testing::Perturbation(0.8, 40.0, 4.0);
  auto full = RunGicp(pair.source.points, pair.target.points, guess);
  ASSERT_TRUE(full.ok()) << full.status().ToString();
  GicpParams p;
  p.max_source_points = 8000;
  auto capped = RunGicp(pair.source.points, pair.target.points, guess, p);
  ASSERT_TRUE(capped.ok()) << capped.status().ToString();
  std::printf("gicp cap: %zu -> %zu source points, %.4f m %.4f deg apart\n", full->source_points,
              capped->source_points, TranslationError(full->T_target_source, capped->T_target_source),
              RotationErrorDeg(full->T_target_source, capped->T_target_source));
  ASSERT_GT(full->source_points, 12000u);
  EXPECT_LE(capped->source_points, 8000u);
  EXPECT_GT(capped->source_points, 6000u);
  EXPECT_EQ(full->target_points, capped->target_points);
  EXPECT_LT(TranslationError(full->T_target_source, capped->T_target_source), 0.02);
  EXPECT_LT(RotationErrorDeg(full->T_target_source, capped->T_target_source), 0.05);
}

// The same pair 300 m from the origin gives the same relative pose: PCL rotates about the target
// frame's origin, and without RunGicp's re-centring the rotation/translation coupling stops the
// optimiser early (change_bench campus s12: 0.15 deg of roll/pitch left).
TEST(Gicp, FarFromTheOriginGivesTheSamePose) {
  const auto pair = testing::LoadVelodynePair();
  const Isometry3d guess = pair.T_target_source * testing::Perturbation(0.8, 40.0, 4.0);
  auto near = RunGicp(pair.source.points, pair.target.points, guess);
  ASSERT_TRUE(near.ok()) << near.status().ToString();
  Isometry3d S = Isometry3d::Identity();
  S.translation() = Eigen::Vector3d(300.0, -200.0, 20.0);
  std::vector<Eigen::Vector3f> source = pair.source.points, target = pair.target.points;
  const Eigen::Isometry3f Sf = S.cast<float>();
  for (auto& p : source) p = Sf * p;
  for (auto& p : target) p = Sf * p;
  auto far = RunGicp(source, target, S * guess * S.inverse());
  ASSERT_TRUE(far.ok()) << far.status().ToString();
  const Isometry3d far_back = S.inverse() * far->T_target_source * S;
  std::printf("gicp far: %.4f m %.4f deg from the near result (near: %.4f deg from the reference)\n",
              TranslationError(far_back, near->T_target_source),
              RotationErrorDeg(far_back, near->T_target_source),
              RotationErrorDeg(near->T_target_source, pair.T_target_source));
  EXPECT_LT(TranslationError(far_back, near->T_target_source), 0.01);
  EXPECT_LT(RotationErrorDeg(far_back, near->T_target_source), 0.02);
  EXPECT_NEAR(far->inlier_ratio, near->inlier_ratio, 0.01);
}

// A street (ground, two facades, four walls across it) whose row of seven parked cars was
// re-parked 0.3 m further along (+x) between the two clouds: within the correspondence
// distance, the cars' end faces pull a least-squares pose along the row (measured 0.039 m /
// 0.041 deg). The robust kernel (GicpParams::robust_kernel_voxels) weighs those pairs down and
// the static surface alone fixes the pose (0.001 m / 0.001 deg).
TEST(Gicp, RobustKernelIsNotPulledByAReParkedRow) {
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  auto scene = [&](float cars_dx) {
    std::vector<Eigen::Vector3f> pts;
    for (float x = -20; x <= 20; x += 0.2f)
      for (float y = -12; y <= 12; y += 0.2f) pts.emplace_back(x, y, 0.0f);
    mapkeep::testing::AddBox(pts, {-20, 10, 0}, {20, 10.3f, 4}, 0.1f);    // facades along the street
    mapkeep::testing::AddBox(pts, {-20, -10.3f, 0}, {20, -10, 4}, 0.1f);
    for (float x : {-18.0f, -6.0f, 6.0f, 18.0f})  // walls across it (house ends, a side street's corners)
      mapkeep::testing::AddBox(pts, {x, -9, 0}, {x + 0.3f, -3, 4}, 0.1f);
    for (int k = 0; k < 7; ++k)  // the row of cars, 4.2 x 1.8 x 1.5 m, 5.5 m apart
      mapkeep::testing::AddBox(pts, {-16.0f + 5.5f * k + cars_dx, 3.5f, 0}, {-11.8f + 5.5f * k + cars_dx, 5.3f, 1.5f}, 0.1f);
    for (auto& p : pts) p += Eigen::Vector3f(noise(rng), noise(rng), noise(rng));
    return pts;
  };
  const std::vector<Eigen::Vector3f> target = scene(0.0f), source_map = scene(0.3f);
  const Isometry3d T_true = testing::Perturbation(1.5, 30.0, 3.0);  // target <- source
  std::vector<Eigen::Vector3f> source = source_map;
  const Eigen::Isometry3f to_source = T_true.inverse().cast<float>();
  for (auto& p : source) p = to_source * p;
  const Isometry3d guess = T_true * testing::Perturbation(0.3, 100.0, 1.0);
  auto run = [&](double kernel) {
    GicpParams p;
    p.robust_kernel_voxels = kernel;
    auto r = RunGicp(source, target, guess, p);
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    return r.ok() ? r->T_target_source : Isometry3d::Identity();
  };
  const Isometry3d plain = run(0.0), robust = run(1.0);
  const double te_plain = TranslationError(plain, T_true), te_robust = TranslationError(robust, T_true);
  std::printf("re-parked row: least squares %.4f m %.4f deg, robust kernel %.4f m %.4f deg\n", te_plain,
              RotationErrorDeg(plain, T_true), te_robust, RotationErrorDeg(robust, T_true));
  EXPECT_GT(te_plain, 0.01);  // the scene does pull a least-squares pose
  EXPECT_LT(te_robust, 0.005);
  EXPECT_LT(te_robust, 0.25 * te_plain);
  EXPECT_LT(RotationErrorDeg(robust, T_true), 0.02);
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
  GicpParams p;
  p.robust_kernel_voxels = -1.0;
  auto d = RunGicp(ok, ok, Isometry3d::Identity(), p);
  ASSERT_FALSE(d.ok());
  EXPECT_NE(d.status().message().find("robust_kernel_voxels"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::align
