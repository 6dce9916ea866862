// End to end on the simulator: sessions that start anywhere on a block site, with the session
// frame turned by any yaw and no initial guess, are located by place recognition and verified
// by the alignment's gate; a session of another site is refused.

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/place/locate.h"
#include "core/sim/simulator.h"
#include "tests/place/block_site.h"

namespace mapkeep::place {
namespace {

struct Site {
  sim::World world;
  PointCloud map;
  PlaceDatabase db;
};

Site MakeSite(uint64_t seed) {
  testing::BlockSite b = testing::MakeBlockSite(seed);
  Site s{std::move(b.world), std::move(b.map), {}};
  s.db = PlaceDatabase::Build(s.map, PlaceDbParams{});
  return s;
}

TEST(LocateSim, SessionsStartingAnywhereAreLocatedWithoutGuess) {
  const Site site = MakeSite(3);
  ASSERT_GT(site.db.places().size(), 20u);
  int ok = 0, accepted_wrong = 0;
  const int trials = 4;
  for (int t = 0; t < trials; ++t) {
    auto session = sim::SimulateSession(site.world, testing::NoGuessSession(100 + t, 7.0 + 37.0 * t, (t % 2) == 1),
                                        testing::SessionLidar());
    ASSERT_TRUE(session.ok());
    auto r = LocateAndVerify(site.map, site.db, session->scans, session->T_session_scan);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    for (const auto& c : r->candidates) {
      if (!c.refined && c.screen_score < 0.3) continue;  // print the plausible ones only
      std::printf("trial %d cand score %.3f kf %d: acc %d inl %.3f rmse %.3f ovl %.3f | cand err %.2f m %.1f deg | fine err %.2f m %.1f deg %s\n", t,
                  c.candidate.score, c.candidate.matched_keyframes, c.alignment.accepted, c.alignment.inlier_ratio, c.alignment.rmse_m,
                  c.alignment.overlap, TranslationError(c.candidate.T_map_session, session->T_map_session),
                  RotationErrorDeg(c.candidate.T_map_session, session->T_map_session),
                  TranslationError(c.alignment.T_map_session, session->T_map_session),
                  RotationErrorDeg(c.alignment.T_map_session, session->T_map_session), c.alignment.rejection_reason.c_str());
    }
    if (!r->accepted()) continue;
    const auto& a = *r->alignment();
    const double dt = TranslationError(a.T_map_session, session->T_map_session);
    const double dr = RotationErrorDeg(a.T_map_session, session->T_map_session);
    if (dt < 0.2 && dr < 1.0) ++ok;
    else ++accepted_wrong;
  }
  EXPECT_EQ(accepted_wrong, 0);
  EXPECT_GE(ok, trials - 1);
}

TEST(LocateSim, SessionOfAnotherSiteIsRefused) {
  const Site site = MakeSite(5);
  auto other = sim::GenerateWorld(sim::DifferentSiteParams(site.world.params));
  ASSERT_TRUE(other.ok());
  sim::SessionParams sp;
  sp.epoch = 0;
  sp.num_scans = 12;
  sp.scan_spacing_m = 1.5;
  sp.session_frame_at_start = true;
  sim::LidarParams lidar;
  lidar.azimuth_resolution_deg = 0.8;
  auto session = sim::SimulateSession(*other, sp, lidar);
  ASSERT_TRUE(session.ok());
  auto r = LocateAndVerify(site.map, site.db, session->scans, session->T_session_scan);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->accepted());
  for (const auto& c : r->candidates)
    if (c.tried) {
      EXPECT_FALSE(c.alignment.rejection_reason.empty());
    }
}

}  // namespace
}  // namespace mapkeep::place
