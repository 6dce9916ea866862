// Pieces of LocateAndVerify on a synthetic site with known transforms: the map crop around a
// candidate and the screening search that corrects a candidate by up to a grid place.

#include "core/place/locate.h"

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "tests/place/synthetic_scene.h"

namespace mapkeep::place {
namespace {

TEST(Locate, CropKeepsExactlyTheFootprintAtTheCandidate) {
  const PointCloud site = testing::SyntheticSite(100.0, 4, 30);
  const Eigen::AlignedBox3f box(Eigen::Vector3f(-10, -5, -2), Eigen::Vector3f(10, 5, 5));
  const Eigen::Isometry3d T = MakeTransform(50, 40, 0, M_PI / 2);  // footprint becomes 10 x 20
  const PointCloud crop = CropMapAround(site, box, T, 2.0f);
  size_t inside = 0;
  for (const auto& p : site.points)
    inside += (std::abs(p.x() - 50) <= 7.0f && std::abs(p.y() - 40) <= 12.0f) ? 1 : 0;
  EXPECT_GT(crop.size(), 1000u);
  // Boundary points may fall either way by float rounding only.
  EXPECT_NEAR(static_cast<double>(crop.size()), static_cast<double>(inside), 0.01 * inside);
  for (const auto& p : crop.points) {
    EXPECT_LE(std::abs(p.x() - 50), 7.01f);
    EXPECT_LE(std::abs(p.y() - 40), 12.01f);
  }
}

TEST(Locate, ScreeningCorrectsAGridPlaceOffsetAndScoresTheRightPlaceHigher) {
  const PointCloud site = testing::SyntheticSite(120.0, 7, 70);
  // The "session": the site around (60, 60) seen in a session frame turned by 70 deg.
  const Eigen::Isometry3d T_map_session = MakeTransform(60, 60, 0, 70.0 * M_PI / 180.0);
  PointCloud session = testing::CutScan(site, T_map_session, 30.0f);
  const Eigen::AlignedBox3f box = session.Bounds();
  LocateVerifyParams params;
  // A candidate 2.1 m and 3 deg off (what a 4 m place grid and 6 deg sectors leave).
  const Eigen::Isometry3d T_off = MakeTransform(1.5, -1.5, 0, 3.0 * M_PI / 180.0) * T_map_session;
  double share = 0;
  const Eigen::Isometry3d T_fixed =
      ScreenCandidate(CropMapAround(site, box, T_off, 10.0f), session, T_off, Eigen::Vector2d::Zero(), params, &share);
  EXPECT_LT(TranslationError(T_fixed, T_map_session), 0.6);
  EXPECT_LT(RotationErrorDeg(T_fixed, T_map_session), 1.6);
  EXPECT_GT(share, 0.8);
  // The same session placed elsewhere on the site (another place) scores low.
  const Eigen::Isometry3d T_wrong = MakeTransform(-35, -30, 0, 0) * T_map_session;
  double wrong_share = 1;
  ScreenCandidate(CropMapAround(site, box, T_wrong, 10.0f), session, T_wrong, Eigen::Vector2d::Zero(), params,
                  &wrong_share);
  EXPECT_LT(wrong_share, params.screen_min_share);
}

}  // namespace
}  // namespace mapkeep::place
