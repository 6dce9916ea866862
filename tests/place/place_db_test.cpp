#include "core/place/place_db.h"

#include <cstring>
#include <limits>

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "tests/place/synthetic_scene.h"

namespace mapkeep::place {
namespace {

TEST(PlaceDatabase, SerializeRoundTripAndCorruption) {
  const PointCloud site = testing::SyntheticSite(80.0, 2, 30);
  PlaceDbParams p;
  p.grid_spacing_m = 8.0f;
  const PlaceDatabase db = PlaceDatabase::Build(site, p);
  ASSERT_GT(db.places().size(), 10u);
  const auto bytes = db.Serialize();
  auto back = PlaceDatabase::Deserialize(bytes);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ(back->places().size(), db.places().size());
  EXPECT_EQ(back->places()[3].descriptor.spectrum, db.places()[3].descriptor.spectrum);
  auto truncated = std::vector<uint8_t>(bytes.begin(), bytes.begin() + bytes.size() / 2);
  EXPECT_FALSE(PlaceDatabase::Deserialize(truncated).ok());
  auto garbage = bytes;
  garbage[0] ^= 0x5A;
  EXPECT_FALSE(PlaceDatabase::Deserialize(garbage).ok());
  EXPECT_FALSE(PlaceDatabase::Deserialize({}).ok());
  // Found by fuzz_place_db: a place at +inf made the grid index overflow (UB). The header is
  // 44 bytes, then each place starts with its x (double).
  auto inf_place = bytes;
  const double inf = std::numeric_limits<double>::infinity();
  std::memcpy(inf_place.data() + 44, &inf, sizeof(inf));
  auto r = PlaceDatabase::Deserialize(inf_place);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("not finite"), std::string::npos);
  // A far-away (but finite) place makes the grid huge: refused too.
  auto far_place = bytes;
  const double far = 5e6;
  std::memcpy(far_place.data() + 44, &far, sizeof(far));      // x
  std::memcpy(far_place.data() + 52, &far, sizeof(far));      // y
  EXPECT_FALSE(PlaceDatabase::Deserialize(far_place).ok());
}

TEST(PlaceDatabase, PlacesAvoidBuildings) {
  const PointCloud site = testing::SyntheticSite(80.0, 4, 30);
  PlaceDbParams p;
  const PlaceDatabase db = PlaceDatabase::Build(site, p);
  // No place lies in a wall: within 0.3 m of every place the column is free from 0.5 to 2.1 m.
  for (const auto& pl : db.places()) {
    int blocked = 0;
    for (const auto& q : site.points)
      if ((q.head<2>().cast<double>() - pl.position_map.head<2>()).cwiseAbs().maxCoeff() < 0.3 &&
          q.z() > 0.5f && q.z() < 2.1f)
        ++blocked;
    EXPECT_EQ(blocked, 0);
  }
}

TEST(LocateSession, FindsStartOfARotatedShiftedSession) {
  const PointCloud site = testing::SyntheticSite(140.0, 21, 90);
  PlaceDbParams p;
  const PlaceDatabase db = PlaceDatabase::Build(site, p);
  int successes = 0;
  const int trials = 4;
  for (int t = 0; t < trials; ++t) {
    // True session frame: turned by an arbitrary yaw and shifted.
    const Eigen::Isometry3d T_map_session = MakeTransform(40.0 + 10 * t, 30.0 + 7 * t, 0.0, 0.9 + 1.4 * t);
    std::vector<PointCloud> scans;
    std::vector<Eigen::Isometry3d> poses;
    for (int i = 0; i < 16; ++i) {
      const Eigen::Isometry3d T_session_scan = MakeTransform(1.5 * i, 0.2 * i, 1.8, 0.02 * i);
      poses.push_back(T_session_scan);
      scans.push_back(testing::CutScan(site, T_map_session * T_session_scan, 30.0f));
    }
    KeyframeParams kp;
    const auto kfs = BuildKeyframes(scans, poses, kp);
    ASSERT_GE(kfs.size(), 4u);
    const auto cands = LocateSession(db, kfs);
    ASSERT_FALSE(cands.empty());
    const double dt = TranslationError(cands[0].T_map_session, T_map_session);
    const double dr = RotationErrorDeg(cands[0].T_map_session, T_map_session);
    if (dt < 4.0 && dr < 6.0) ++successes;
  }
  EXPECT_GE(successes, trials - 1);
}

}  // namespace
}  // namespace mapkeep::place
