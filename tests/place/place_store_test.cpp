// storage::LoadOrBuildPlaceDb: the place database a map version keeps as its attachment.
#include "storage/place_db.h"

#include <gtest/gtest.h>

#include "tests/common/test_support.h"
#include "tests/place/synthetic_scene.h"

namespace mapkeep::storage {
namespace {

TEST(PlaceDbAttachment, BuiltOnceStoredThenReadAndRebuiltWhenCorrupt) {
  mapkeep::testing::TempDir tmp;
  auto store = MapStore::Open(tmp.path());
  ASSERT_TRUE(store.ok()) << store.status().ToString();
  const PointCloud site = mapkeep::testing::SyntheticSite(80.0, 3, 30);
  auto commit = (*store)->ImportMap("site", site, 25.0, VersionMeta{});
  ASSERT_TRUE(commit.ok()) << commit.status().ToString();
  auto map = (*store)->ReadVersion("site", 1);
  ASSERT_TRUE(map.ok());
  place::PlaceDbParams p;
  p.grid_spacing_m = 8.0f;

  EXPECT_FALSE((*store)->GetAttachment("site", 1, kPlaceDbAttachment).ok());
  int progress_calls = 0;
  const VersionPlaceDb built = LoadOrBuildPlaceDb(**store, "site", 1, *map, p, [&](double) { ++progress_calls; });
  ASSERT_GT(built.db.places().size(), 10u);
  EXPECT_NE(built.source.find("built and stored"), std::string::npos) << built.source;
  EXPECT_GT(progress_calls, 0);
  auto bytes = (*store)->GetAttachment("site", 1, kPlaceDbAttachment);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(*bytes, built.db.Serialize());

  // The second caller reads it (an empty cloud proves nothing is rebuilt).
  const VersionPlaceDb read = LoadOrBuildPlaceDb(**store, "site", 1, PointCloud{}, p);
  EXPECT_NE(read.source.find("store attachment"), std::string::npos) << read.source;
  ASSERT_EQ(read.db.places().size(), built.db.places().size());
  EXPECT_EQ(read.db.places()[5].descriptor.spectrum, built.db.places()[5].descriptor.spectrum);

  // A corrupted attachment is rebuilt from the points and replaced.
  auto garbage = *bytes;
  garbage[0] ^= 0x5A;
  ASSERT_TRUE((*store)->PutAttachment("site", 1, kPlaceDbAttachment, garbage).ok());
  const VersionPlaceDb rebuilt = LoadOrBuildPlaceDb(**store, "site", 1, *map, p);
  EXPECT_NE(rebuilt.source.find("built and stored"), std::string::npos) << rebuilt.source;
  EXPECT_EQ(rebuilt.db.places().size(), built.db.places().size());
  EXPECT_EQ(*(*store)->GetAttachment("site", 1, kPlaceDbAttachment), built.db.Serialize());

  // Points without any place (here none at all): an empty database, nothing stored.
  ASSERT_TRUE((*store)->ImportMap("other", site, 25.0, VersionMeta{}).ok());
  const VersionPlaceDb none = LoadOrBuildPlaceDb(**store, "other", 1, PointCloud{}, p);
  EXPECT_TRUE(none.db.places().empty());
  EXPECT_NE(none.source.find("nothing stored"), std::string::npos) << none.source;
  EXPECT_FALSE((*store)->GetAttachment("other", 1, kPlaceDbAttachment).ok());
}

}  // namespace
}  // namespace mapkeep::storage
