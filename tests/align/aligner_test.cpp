#include <gtest/gtest.h>

#include <cstdio>

#include "core/align/aligner.h"
#include "tests/align/align_test_util.h"

namespace mapkeep::align {
namespace {

void Print(const char* what, const AlignResult& r, double te, double re) {
  std::printf("%s: path %s accepted %d err %.3f m %.3f deg | overlap %.2f inliers %.2f struct %.2f rmse %.3f "
              "matches %d ransac %d tried %d coarse %.2fs fine %.2fs %s\n",
              what, r.path.c_str(), r.accepted, te, re, r.overlap, r.inlier_ratio, r.structure_inlier_ratio, r.rmse_m,
              r.coarse_matches, r.coarse_inliers, r.hypotheses_tried, r.coarse_time_s,
              r.fine_time_s, r.rejection_reason.c_str());
}

// Real Velodyne pair: recovered within 5 cm / 0.3 deg from initial errors up to 5 m and 30 deg.
TEST(AlignSession, VelodynePairFromLargeInitialErrors) {
  const auto pair = testing::LoadVelodynePair();
  const struct { double t, dir, yaw; } cases[] = {
      {0.5, 0.0, 2.0}, {2.0, 45.0, 10.0}, {5.0, 120.0, -30.0}, {5.0, -60.0, 30.0}};
  for (const auto& c : cases) {
    const Isometry3d guess = pair.T_target_source * testing::Perturbation(c.t, c.dir, c.yaw);
    auto r = AlignSession(pair.target, pair.source, AlignParams{}, guess);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const double te = TranslationError(r->T_map_session, pair.T_target_source);
    const double re = RotationErrorDeg(r->T_map_session, pair.T_target_source);
    Print("velodyne", *r, te, re);
    EXPECT_TRUE(r->accepted) << r->rejection_reason;
    EXPECT_LT(te, 0.05) << "perturbation " << c.t << " m " << c.yaw << " deg";
    EXPECT_LT(re, 0.3) << "perturbation " << c.t << " m " << c.yaw << " deg";
  }
}

// Real Ouster map + scans: each scan placed within 10 cm / 0.5 deg of its given pose from
// initial errors up to 3 m and 20 deg.
TEST(AlignSession, OusterScansOnRealMap) {
  const auto d = testing::LoadOuster();
  ASSERT_EQ(d.scans.size(), 3u);
  ASSERT_EQ(d.T_map_scan.size(), 3u);
  const struct { double t, dir, yaw; } cases[] = {{3.0, 30.0, 20.0}, {2.0, 250.0, -15.0}, {3.0, 135.0, -20.0}};
  for (size_t i = 0; i < d.scans.size(); ++i) {
    const auto& c = cases[i];
    const Isometry3d guess = d.T_map_scan[i] * testing::Perturbation(c.t, c.dir, c.yaw);
    AlignParams p;
    p.fine.voxel_schedule_m = {1.0f, 0.5f, 0.25f};  // 10 cm / 0.5 deg needs no finer stage
    auto r = AlignSession(d.map, d.scans[i], p, guess);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const double te = TranslationError(r->T_map_session, d.T_map_scan[i]);
    const double re = RotationErrorDeg(r->T_map_session, d.T_map_scan[i]);
    Print("ouster", *r, te, re);
    EXPECT_TRUE(r->accepted) << r->rejection_reason;
    EXPECT_LT(te, 0.10) << "scan " << i;
    EXPECT_LT(re, 0.5) << "scan " << i;
  }
}

// Simulated sessions, no initial guess, any yaw, up to 20 m shift: < 0.2 m, < 1 deg.
TEST(AlignSession, SimulatedSessionsWithoutGuess) {
  int ok = 0, n = 0;
  for (uint64_t seed = 1; seed <= 8; ++seed) {
    const auto pair = testing::MakeSimPair(seed, 20.0);
    ASSERT_GT(pair.session.size(), 1000u);
    AlignParams p;
    p.fine.voxel_schedule_m = {1.0f, 0.5f, 0.25f};  // enough for 0.2 m / 1 deg, and fast
    auto r = AlignSession(pair.map, pair.session, p);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const double te = TranslationError(r->T_map_session, pair.T_map_session);
    const double re = RotationErrorDeg(r->T_map_session, pair.T_map_session);
    Print("sim", *r, te, re);
    ++n;
    if (r->accepted && te < 0.2 && re < 1.0) ++ok;
    EXPECT_FALSE(r->accepted && (te > 0.5 || re > 2.0)) << "false accept, seed " << seed;
  }
  std::printf("sim success %d / %d\n", ok, n);
  EXPECT_GE(ok, n - 1);  // the 50-seed run (>= 95%) is in tests/bench
}

// A session of another site (no overlap) is rejected with a reason.
TEST(AlignSession, OtherSiteIsRejected) {
  for (uint64_t seed = 1; seed <= 10; ++seed) {
    const auto pair = testing::MakeSimPair(seed, 20.0, /*other_site=*/true);
    AlignParams p;
    p.fine.voxel_schedule_m = {1.0f, 0.5f, 0.25f};
    auto r = AlignSession(pair.map, pair.session, p);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    Print("other-site", *r, 0, 0);
    EXPECT_FALSE(r->accepted) << "seed " << seed << " accepted a session of another site";
    EXPECT_FALSE(r->rejection_reason.empty());
    EXPECT_FALSE(GateStatus(*r).ok());
  }
}

// The gate's reason names the failed threshold ("overlap 12% below 30%").
TEST(AlignSession, GateReasonNamesThreshold) {
  const auto pair = testing::LoadVelodynePair();
  AlignParams p;
  p.gate.min_overlap = 1.01;  // impossible
  p.coarse_if_guess_fails = false;
  auto r = AlignSession(pair.target, pair.source, p, pair.T_target_source);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->accepted);
  EXPECT_NE(r->rejection_reason.find("below 101%"), std::string::npos) << r->rejection_reason;
  EXPECT_NE(r->rejection_reason.find("overlap"), std::string::npos) << r->rejection_reason;
  const Status s = GateStatus(*r);
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition);
}

// Scans + poses: the accumulated session is aligned; per-scan poses = T_map_session * given.
TEST(AlignSession, ScanSessionComposesPoses) {
  const auto d = testing::LoadOuster();
  ASSERT_EQ(d.scans.size(), 3u);
  // Session frame = scan 0's frame: T_session_scan = T_scan0_map * T_map_scan.
  std::vector<Isometry3d> T_session_scan;
  for (const auto& T : d.T_map_scan) T_session_scan.push_back(d.T_map_scan[0].inverse() * T);
  const Isometry3d guess = d.T_map_scan[0] * testing::Perturbation(1.0, 10.0, 5.0);
  AlignParams p;
  p.fine.voxel_schedule_m = {1.0f, 0.5f, 0.25f};
  auto r = AlignScanSession(d.map, d.scans, T_session_scan, p, guess);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_TRUE(r->alignment.accepted) << r->alignment.rejection_reason;
  ASSERT_EQ(r->T_map_scan.size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_LT(TranslationError(r->T_map_scan[i], d.T_map_scan[i]), 0.10) << i;
    EXPECT_LT(RotationErrorDeg(r->T_map_scan[i], d.T_map_scan[i]), 0.5) << i;
    EXPECT_LT(TranslationError(r->T_map_scan[i], r->alignment.T_map_session * T_session_scan[i]), 1e-9);
  }
  auto bad = AlignScanSession(d.map, d.scans, {T_session_scan[0]}, AlignParams{});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("3 scans but 1 poses"), std::string::npos);
}

// GICP stages finer than the prefilter run on the clouds as given: on the real Velodyne pair,
// prefiltered at 0.3 m, the 0.1 m stage then lands where an unprefiltered alignment does
// (measured 0.016 deg / 2 mm apart; 0.159 deg from the pair's reference pose, unprefiltered
// 0.156), while on the 0.3 m clouds it stays 0.255 deg off (before GICP's robust kernel; with
// it 0.116 and 0.228). The gate's measures stay on the prefiltered clouds.
TEST(AlignSession, StagesBelowPrefilterRunAtFullResolution) {
  const auto pair = testing::LoadVelodynePair();
  const Isometry3d guess = pair.T_target_source * testing::Perturbation(0.5, 30.0, 2.0);
  auto align = [&](float prefilter_m, bool full_resolution, int max_source_points) {
    AlignParams p;
    p.prefilter_voxel_m = prefilter_m;
    p.full_resolution_fine = full_resolution;
    p.full_resolution_max_source_points = max_source_points;
    p.coarse_if_guess_fails = false;
    auto r = AlignSession(pair.target, pair.source, p, guess);
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    return r.ok() ? *r : AlignResult{};
  };
  const AlignResult reference = align(0.0f, true, 0);  // no prefilter: every stage on the input
  const AlignResult off = align(0.3f, false, 0);
  const AlignResult on = align(0.3f, true, 0);
  const AlignResult capped = align(0.3f, true, 8000);  // the 0.1 m source has ~16k points
  for (const auto* r : {&reference, &off, &on, &capped}) {
    Print("velodyne full-res", *r, TranslationError(r->T_map_session, pair.T_target_source),
          RotationErrorDeg(r->T_map_session, pair.T_target_source));
    EXPECT_TRUE(r->accepted) << r->rejection_reason;
  }
  EXPECT_LT(RotationErrorDeg(on.T_map_session, reference.T_map_session), 0.03);
  EXPECT_LT(TranslationError(on.T_map_session, reference.T_map_session), 0.01);
  EXPECT_GT(RotationErrorDeg(off.T_map_session, reference.T_map_session), 0.05);
  EXPECT_LT(RotationErrorDeg(on.T_map_session, pair.T_target_source) + 0.04,
            RotationErrorDeg(off.T_map_session, pair.T_target_source));
  std::printf("full-res vs reference %.4f m %.4f deg, capped vs full-res %.4f m %.4f deg\n",
              TranslationError(on.T_map_session, reference.T_map_session),
              RotationErrorDeg(on.T_map_session, reference.T_map_session),
              TranslationError(capped.T_map_session, on.T_map_session),
              RotationErrorDeg(capped.T_map_session, on.T_map_session));
  // Capping the source at half keeps the result near the uncapped one (measured 0.017 deg /
  // 2 mm; a third: 0.042 deg / 8 mm).
  EXPECT_LT(RotationErrorDeg(capped.T_map_session, on.T_map_session), 0.05);
  EXPECT_LT(TranslationError(capped.T_map_session, on.T_map_session), 0.02);
  // Gate measures on the 0.3 m clouds either way (the pose moved by a tenth of a degree; with
  // GICP's robust kernel the structure ratios are 0.854 / 0.874, without it 0.86 / 0.87). On the
  // full-resolution clouds the ratio is 0.96 (reference).
  EXPECT_NEAR(on.inlier_ratio, off.inlier_ratio, 0.02);
  EXPECT_NEAR(on.structure_inlier_ratio, off.structure_inlier_ratio, 0.03);
  EXPECT_NEAR(on.rmse_m, off.rmse_m, 0.005);
  // Not the full-resolution clouds' (whole-session ratio: the overlap ratio also moves with the
  // overlap selection, which differs between the two).
  EXPECT_LT(on.session_inlier_ratio, reference.session_inlier_ratio - 0.05);
}

TEST(AlignSession, RejectsUnusableInput) {
  PointCloud small(10), big(100);
  for (size_t i = 0; i < 100; ++i) big.points[i] = {float(i), 0.f, 0.f};
  auto r = AlignSession(big, small);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("session map has 10 points"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::align
