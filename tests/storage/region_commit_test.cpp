// Region-scoped commits (issue 22): MapStore::ReadRegion reads only the tiles of a box and
// CommitRegion rewrites only the tiles it owns, with per-tile optimistic concurrency.
#include <gtest/gtest.h>

#include <map>
#include <random>

#include "storage/map_store.h"
#include "tests/common/test_support.h"
#include "tests/storage/store_backends.h"

namespace mapkeep::storage {
namespace {

using mapkeep::testing::TempDir;

// Every test runs on SQLite and on PostgreSQL (store_backends.h).
class RegionCommit : public BackendTest {};

constexpr double kTile = 10.0;

PointCloud TileCloud(TileKey k, uint32_t seed, size_t n = 100) {
  std::mt19937 rng(seed * 7919u + static_cast<uint32_t>(k.ix * 31 + k.iy));
  std::uniform_real_distribution<float> u(0.01f, 9.99f);
  PointCloud c(n);
  for (size_t i = 0; i < n; ++i)
    c.points[i] = Eigen::Vector3f(static_cast<float>(k.ix * kTile) + u(rng), static_cast<float>(k.iy * kTile) + u(rng), u(rng));
  return c;
}

// A 10 x 4 tile map in a fresh store.
struct Site {
  TempDir tmp;
  std::unique_ptr<MapStore> store;
  Site() {
    auto s = MapStore::Open(tmp.File("store"), BackendOptions(tmp.File("store")));
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    store = std::move(*s);
    PointCloud all;
    for (int x = 0; x < 10; ++x)
      for (int y = 0; y < 4; ++y) all.Append(TileCloud({x, y}, 1));
    auto c = store->ImportMap("site", all, kTile, {});
    EXPECT_TRUE(c.ok()) << c.status().ToString();
  }
  std::map<TileKey, std::string> Manifest(uint32_t v) {
    std::map<TileKey, std::string> m;
    auto rows = store->GetManifest("site", v);
    EXPECT_TRUE(rows.ok());
    for (const auto& e : *rows) m[e.key] = e.blob;
    return m;
  }
};

// The region's cloud with tile `k` replaced by new content.
PointCloud Replaced(const RegionRead& r, TileKey k, uint32_t seed) {
  PointCloud out;
  std::vector<uint8_t> keep(r.cloud.size());
  for (size_t i = 0; i < keep.size(); ++i) keep[i] = !(MapStore::TileOf(r.cloud.points[i].x(), r.cloud.points[i].y(), kTile) == k);
  out = r.cloud.Filter(keep);
  out.Append(TileCloud(k, seed));
  return out;
}

TEST_P(RegionCommit, ReadsOnlyTheTilesOfTheBox) {
  Site s;
  const TileReadCounters before = s.store->tile_reads();
  auto r = s.store->ReadRegion("site", 0, BBox2d{1.0, 1.0, 19.0, 9.0});  // tiles x 0..1, y 0
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const TileReadCounters after = s.store->tile_reads();
  EXPECT_EQ(r->tiles.size(), 2u);
  EXPECT_EQ(after.tiles - before.tiles, 2u);
  EXPECT_EQ(after.bytes - before.bytes, r->bytes);
  EXPECT_EQ(r->cloud.size(), 200u);  // whole tiles, not cropped to the box
  EXPECT_FALSE(r->whole_map);
  EXPECT_TRUE(r->Owns({1, 0}));
  EXPECT_FALSE(r->Owns({2, 0}));
}

TEST_P(RegionCommit, DisjointRegionsBothCommitAndUntouchedTilesKeepTheirBlobs) {
  Site s;
  const auto v1 = s.Manifest(1);
  auto a = s.store->ReadRegion("site", 1, BBox2d{0.5, 0.5, 25.0, 35.0});   // x 0..2
  auto b = s.store->ReadRegion("site", 1, BBox2d{60.5, 0.5, 85.0, 35.0});  // x 6..8
  ASSERT_TRUE(a.ok() && b.ok());
  auto cb = s.store->CommitRegion("site", *b, Replaced(*b, {7, 1}, 9), {});
  ASSERT_TRUE(cb.ok()) << cb.status().ToString();
  EXPECT_EQ(cb->tiles_changed, 1u);
  // a read version 1; the head is 2 now, but none of a's tiles moved on.
  auto ca = s.store->CommitRegion("site", *a, Replaced(*a, {1, 2}, 9), {});
  ASSERT_TRUE(ca.ok()) << ca.status().ToString();
  EXPECT_EQ(ca->version, 3u);
  const auto v3 = s.Manifest(3);
  ASSERT_EQ(v3.size(), v1.size());
  for (const auto& [k, blob] : v1) {
    if (k == TileKey{7, 1} || k == TileKey{1, 2}) EXPECT_NE(v3.at(k), blob);
    else EXPECT_EQ(v3.at(k), blob) << k.ix << "," << k.iy;
  }
  auto head = s.store->GetVersion("site", 0);
  ASSERT_TRUE(head.ok());
  EXPECT_EQ(head->num_points, 40u * 100u);
  EXPECT_EQ(head->num_tiles, 40u);
  auto fsck = s.store->Fsck();
  ASSERT_TRUE(fsck.ok());
  EXPECT_TRUE(fsck->ok());
}

TEST_P(RegionCommit, ATileReadThatMovedOnIsAConflict) {
  Site s;
  auto a = s.store->ReadRegion("site", 1, BBox2d{0.5, 0.5, 25.0, 35.0});
  auto b = s.store->ReadRegion("site", 1, BBox2d{20.5, 0.5, 45.0, 35.0});  // shares x = 2
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE(s.store->CommitRegion("site", *b, Replaced(*b, {2, 0}, 9), {}).ok());
  auto ca = s.store->CommitRegion("site", *a, Replaced(*a, {0, 0}, 9), {});
  ASSERT_FALSE(ca.ok());
  EXPECT_EQ(ca.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(ca.status().message().find("(2,0)"), std::string::npos) << ca.status().message();
  // A tile appearing in the read range is a conflict as well.
  auto c = s.store->ReadRegion("site", 0, BBox2d{0.5, 40.5, 5.0, 45.0});  // tile (0,4): absent
  ASSERT_TRUE(c.ok());
  EXPECT_TRUE(c->tiles.empty());
  auto c2 = s.store->ReadRegion("site", 0, BBox2d{0.5, 40.5, 5.0, 45.0});
  ASSERT_TRUE(s.store->CommitRegion("site", *c, TileCloud({0, 4}, 3), {}).ok());
  auto cc = s.store->CommitRegion("site", *c2, TileCloud({0, 4}, 4), {});
  EXPECT_EQ(cc.status().code(), StatusCode::kFailedPrecondition);
}

TEST_P(RegionCommit, PointsOutsideTheRegionReadAreRefused) {
  Site s;
  auto a = s.store->ReadRegion("site", 1, BBox2d{0.5, 0.5, 15.0, 15.0});
  ASSERT_TRUE(a.ok());
  PointCloud cloud = a->cloud;
  cloud.Append(TileCloud({5, 0}, 2, 1));
  auto c = s.store->CommitRegion("site", *a, cloud, {});
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(c.status().message().find("outside the region read"), std::string::npos) << c.status().message();
  auto head = s.store->Head("site");
  ASSERT_TRUE(head.ok());
  EXPECT_EQ(*head, 1u);
}

TEST_P(RegionCommit, AnOwnedTileWithoutPointsIsDeletedAndTheDeltaLogIsKept) {
  Site s;
  auto a = s.store->ReadRegion("site", 1, BBox2d{0.5, 0.5, 15.0, 5.0});  // (0,0), (1,0)
  ASSERT_TRUE(a.ok());
  std::vector<uint8_t> keep(a->cloud.size());
  for (size_t i = 0; i < keep.size(); ++i) keep[i] = a->cloud.points[i].x() < 10.0f;
  PointCloud removed = a->cloud.Filter(std::vector<uint8_t>(keep.begin(), keep.end()));
  for (auto& k : keep) k = !k;
  removed = a->cloud.Filter(keep);
  for (auto& k : keep) k = !k;
  auto c = s.store->CommitRegion("site", *a, a->cloud.Filter(keep), {}, removed, {});
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->tiles_changed, 1u);
  auto m = s.Manifest(2);
  EXPECT_EQ(m.count({1, 0}), 0u);
  EXPECT_EQ(m.size(), 39u);
  auto d = s.store->ReadDeltaRemoved("site", 2);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->size(), 100u);
  auto diff = s.store->Diff("site", 1, 2, false);
  ASSERT_TRUE(diff.ok());
  EXPECT_EQ(diff->tiles.removed.size(), 1u);
  EXPECT_EQ(diff->points_removed, 100u);
}

MAPKEEP_INSTANTIATE_BACKENDS(RegionCommit);

}  // namespace
}  // namespace mapkeep::storage
