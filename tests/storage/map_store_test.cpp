#include "storage/map_store.h"

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "storage/hash.h"
#include "tests/common/test_support.h"
#include "tests/storage/store_backends.h"

namespace mapkeep::storage {
namespace {

using mapkeep::testing::TempDir;
namespace fs = std::filesystem;

constexpr double kTile = 10.0;

// Points uniformly inside tile `k` (tile size kTile), seeded.
PointCloud TileCloud(TileKey k, uint32_t seed, size_t n = 200) {
  std::mt19937 rng(seed * 7919u + static_cast<uint32_t>(k.ix * 31 + k.iy));
  std::uniform_real_distribution<float> u(0.01f, 9.99f);
  PointCloud c(n);
  c.AddFields(Field::kLabel | Field::kChange);
  for (size_t i = 0; i < n; ++i) {
    c.points[i] = Eigen::Vector3f(static_cast<float>(k.ix * kTile) + u(rng),
                                  static_cast<float>(k.iy * kTile) + u(rng), u(rng));
    c.label[i] = 50;
    c.change[i] = static_cast<uint8_t>(ChangeClass::kCoExisting);
  }
  return c;
}

// A whole map of gx x gy tiles.
PointCloud GridCloud(int gx, int gy, uint32_t seed) {
  PointCloud all;
  for (int x = 0; x < gx; ++x) {
    for (int y = 0; y < gy; ++y) all.Append(TileCloud({x, y}, seed));
  }
  return all;
}

uint64_t CloudHash(const PointCloud& c) {
  return Hash64(c.points.data(), c.points.size() * sizeof(Eigen::Vector3f));
}

// Sorted copy (for order-independent comparison).
std::vector<std::array<float, 3>> Sorted(const PointCloud& c) {
  std::vector<std::array<float, 3>> v;
  for (const auto& p : c.points) v.push_back({p.x(), p.y(), p.z()});
  std::sort(v.begin(), v.end());
  return v;
}

// Opens the store on the current test's metadata backend (store_backends.h).
std::unique_ptr<MapStore> OpenStore(const std::string& dir, StoreOptions o = {}) {
  auto s = MapStore::Open(dir, BackendOptions(dir, o));
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  return s.ok() ? std::move(s).value() : nullptr;
}

// Every test runs on SQLite and on PostgreSQL.
class MapStoreTest : public BackendTest {};

VersionMeta Meta(const std::string& msg) {
  VersionMeta m;
  m.author = "test";
  m.message = msg;
  return m;
}

TEST_P(MapStoreTest, CreateListAndValidateMaps) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  ASSERT_TRUE(store);
  auto m = store->CreateMap("site-a", 0, "ENU", R"({"site":"A"})");
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(m->tile_size_m, 25.0);
  EXPECT_EQ(store->CreateMap("site-a", 10).status().code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(store->CreateMap("bad name/", 10).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(store->CreateMap("b", -0.0001).status().code(), StatusCode::kOk);
  EXPECT_EQ(store->CreateMap("c", 1e9).status().code(), StatusCode::kInvalidArgument);
  auto maps = store->ListMaps();
  ASSERT_TRUE(maps.ok());
  ASSERT_EQ(maps->size(), 2u);
  EXPECT_EQ((*maps)[1].metadata_json, R"({"site":"A"})");
  EXPECT_EQ(*store->Head("site-a"), 0u);
  EXPECT_EQ(store->GetMap("nope").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(store->ReadVersion("site-a", 0).status().code(), StatusCode::kNotFound);
  // Import into an existing map without versions re-uses it; with versions it is refused.
  EXPECT_TRUE(store->ImportMap("b", GridCloud(1, 1, 1), kTile, Meta("i")).ok());
  EXPECT_EQ(store->ImportMap("b", GridCloud(1, 1, 1), kTile, Meta("i")).status().code(),
            StatusCode::kAlreadyExists);
}

TEST_P(MapStoreTest, ImportReadBackAndRegionRead) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  PointCloud map = GridCloud(4, 3, 1);
  auto r = store->ImportMap("m", map, kTile, Meta("survey"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->version, 1u);
  EXPECT_EQ(r->tiles_changed, 12u);
  auto v = store->GetVersion("m", 1);
  ASSERT_TRUE(v.ok());
  EXPECT_EQ(v->num_points, map.size());
  EXPECT_EQ(v->num_tiles, 12u);
  EXPECT_EQ(v->points_added, map.size());
  EXPECT_EQ(v->class_counts[static_cast<int>(ChangeClass::kCoExisting)], map.size());
  auto all = store->ReadVersion("m", 0);
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(Sorted(*all), Sorted(map));
  EXPECT_TRUE(all->has_label());
  // Region read: brute force oracle, and only overlapping tiles are read.
  BBox2d box{12.5, 3.0, 27.0, 14.0};
  auto part = store->ReadVersion("m", 1, box);
  ASSERT_TRUE(part.ok());
  PointCloud expect;
  for (size_t i = 0; i < map.size(); ++i) {
    const auto& p = map.points[i];
    if (p.x() >= 12.5 && p.x() <= 27.0 && p.y() >= 3.0 && p.y() <= 14.0) {
      expect.points.push_back(p);
    }
  }
  EXPECT_EQ(Sorted(*part), Sorted(expect));
  auto manifest = store->GetManifest("m", 1, box);
  ASSERT_TRUE(manifest.ok());
  EXPECT_EQ(manifest->size(), 4u);  // tiles x 1..2, y 0..1
  auto tiles = store->ReadTiles("m", 1, {{0, 0}, {3, 2}, {9, 9}});
  ASSERT_TRUE(tiles.ok());
  ASSERT_EQ(tiles->size(), 2u);
  EXPECT_EQ(CloudHash((*tiles)[1].cloud), CloudHash(TileCloud({3, 2}, 1)));
}

TEST_P(MapStoreTest, CommitSharesUnchangedTilesAndChecksParent) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  ASSERT_TRUE(store->ImportMap("m", GridCloud(4, 4, 1), kTile, Meta("v1")).ok());
  VersionUpdate u;
  u.tiles[{1, 1}] = TileCloud({1, 1}, 2);
  u.tiles[{2, 2}] = PointCloud();  // delete
  u.tiles[{7, 7}] = TileCloud({7, 7}, 2);  // new tile
  u.delta_removed = TileCloud({1, 1}, 1);
  u.delta_removed.change.assign(u.delta_removed.size(), static_cast<uint8_t>(ChangeClass::kObsolete));
  u.delta_added = TileCloud({1, 1}, 2);
  u.delta_added.change.assign(u.delta_added.size(), static_cast<uint8_t>(ChangeClass::kEmerging));
  u.meta = Meta("change");
  auto r = store->CommitVersion("m", 1, u);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->version, 2u);
  EXPECT_EQ(r->tiles_changed, 3u);
  EXPECT_EQ(r->blobs_written, 4u);  // 2 tiles + 2 delta logs
  auto v2 = store->GetVersion("m", 2);
  ASSERT_TRUE(v2.ok());
  EXPECT_EQ(v2->parent, 1u);
  EXPECT_EQ(v2->num_tiles, 16u);
  EXPECT_EQ(v2->num_points, 16u * 200u);
  EXPECT_EQ(v2->class_counts[static_cast<int>(ChangeClass::kObsolete)], 200u);
  EXPECT_EQ(v2->class_counts[static_cast<int>(ChangeClass::kEmerging)], 200u);
  auto m1 = store->GetManifest("m", 1);
  auto m2 = store->GetManifest("m", 2);
  ASSERT_TRUE(m1.ok() && m2.ok());
  size_t shared = 0;
  for (const auto& a : *m1) {
    for (const auto& b : *m2) shared += (a.key == b.key && a.blob == b.blob);
  }
  EXPECT_EQ(shared, 14u);
  // Version 1 still reads as before.
  EXPECT_EQ(Sorted(*store->ReadVersion("m", 1)), Sorted(GridCloud(4, 4, 1)));
  // Stale parent.
  auto stale = store->CommitVersion("m", 1, u);
  EXPECT_EQ(stale.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(stale.status().message().find("head moved"), std::string::npos);
  // A point outside its tile is rejected with a message naming the tiles.
  VersionUpdate bad;
  bad.tiles[{0, 0}] = TileCloud({1, 0}, 3);
  auto br = store->CommitVersion("m", 2, bad);
  EXPECT_EQ(br.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(br.status().message().find("outside"), std::string::npos);
  EXPECT_EQ(*store->Head("m"), 2u);
  // CommitCloud writes only the tiles that differ.
  PointCloud whole = *store->ReadVersion("m", 2);
  PointCloud changed = TileCloud({0, 3}, 9);
  PointCloud next;
  for (size_t i = 0; i < whole.size(); ++i) {
    if (MapStore::TileOf(whole.points[i].x(), whole.points[i].y(), kTile) == TileKey{0, 3}) continue;
    next.PushBackFrom(whole, i);
  }
  next.Append(changed);
  auto rc = store->CommitCloud("m", 2, next, Meta("cloud"));
  ASSERT_TRUE(rc.ok()) << rc.status().ToString();
  EXPECT_EQ(rc->tiles_changed, 1u);
  EXPECT_EQ(rc->blobs_written, 1u);
}

TEST_P(MapStoreTest, DiffHistoryRollbackTags) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  ASSERT_TRUE(store->ImportMap("m", GridCloud(3, 3, 1), kTile, Meta("v1")).ok());
  // v2: replace tile (0,0); v3: replace tile (2,2).
  for (auto [v, key] : {std::pair<uint32_t, TileKey>{1, {0, 0}}, {2, {2, 2}}}) {
    VersionUpdate u;
    u.tiles[key] = TileCloud(key, v + 1);
    u.delta_removed = TileCloud(key, 1);
    u.delta_removed.change.assign(200, static_cast<uint8_t>(ChangeClass::kObsolete));
    u.delta_added = TileCloud(key, v + 1);
    u.delta_added.change.assign(200, static_cast<uint8_t>(ChangeClass::kEmerging));
    u.meta = Meta("v" + std::to_string(v + 1));
    ASSERT_TRUE(store->CommitVersion("m", v, u).ok());
  }
  auto d = store->Diff("m", 1, 3, true);
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_EQ(d->tiles.modified.size(), 2u);
  EXPECT_EQ(d->tiles.unchanged, 7u);
  EXPECT_EQ(d->points_added, 400u);
  EXPECT_EQ(d->points_removed, 400u);
  EXPECT_EQ(d->added_by_class[static_cast<int>(ChangeClass::kEmerging)], 400u);
  // Oracle: version 3 == version 1 - removed + added.
  PointCloud v1 = *store->ReadVersion("m", 1);
  PointCloud rebuilt = PointDifference(v1, d->removed);
  rebuilt.Append(d->added);
  EXPECT_EQ(Sorted(rebuilt), Sorted(*store->ReadVersion("m", 3)));
  auto back = store->Diff("m", 3, 1, false);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->points_added, 400u);
  EXPECT_TRUE(back->added.empty());
  // History of a region: only versions touching tile (2,2).
  auto h = store->History("m", BBox2d{20, 20, 29.999, 29.999});
  ASSERT_TRUE(h.ok());
  ASSERT_EQ(h->size(), 2u);
  EXPECT_EQ((*h)[0].version.version, 1u);
  EXPECT_EQ((*h)[1].version.version, 3u);
  EXPECT_EQ((*h)[1].points_removed, 200u);
  EXPECT_EQ((*h)[1].class_counts[static_cast<int>(ChangeClass::kObsolete)], 200u);
  EXPECT_EQ(store->History("m")->size(), 3u);
  // Rollback to 1: a new version 4 equal to 1, no tile blob rewritten.
  auto rb = store->Rollback("m", 1, "undo", "op");
  ASSERT_TRUE(rb.ok()) << rb.status().ToString();
  EXPECT_EQ(rb->version, 4u);
  EXPECT_EQ(rb->tiles_changed, 2u);
  auto v4 = store->GetVersion("m", 4);
  EXPECT_EQ(v4->rollback_of, 1u);
  EXPECT_EQ(v4->points_added, 400u);
  auto m1 = *store->GetManifest("m", 1);
  auto m4 = *store->GetManifest("m", 4);
  ASSERT_EQ(m1.size(), m4.size());
  for (size_t i = 0; i < m1.size(); ++i) EXPECT_EQ(m1[i].blob, m4[i].blob);
  EXPECT_EQ(store->Diff("m", 1, 4, false)->points_added, 0u);
  // Tags.
  ASSERT_TRUE(store->Tag("m", 3, "survey-2024").ok());
  EXPECT_EQ(store->Tag("m", 3, "survey-2024").code(), StatusCode::kAlreadyExists);
  EXPECT_EQ(store->Tag("m", 99, "x").code(), StatusCode::kNotFound);
  EXPECT_EQ(store->Tag("m", 2, "123").code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(*store->ResolveVersion("m", "survey-2024"), 3u);
  EXPECT_EQ(*store->ResolveVersion("m", "2"), 2u);
  EXPECT_EQ(*store->ResolveVersion("m", "head"), 4u);
  auto fsck = store->Fsck();
  ASSERT_TRUE(fsck.ok());
  EXPECT_TRUE(fsck->ok()) << fsck->errors.front();
  EXPECT_TRUE(fsck->orphan_blobs.empty());
}

class CorruptionTest : public BackendTest {
 protected:
  void SetUp() override {
    BackendTest::SetUp();
    if (IsSkipped()) return;
    store_ = OpenStore(tmp_.path());
    ASSERT_TRUE(store_->ImportMap("m", GridCloud(2, 2, 1), kTile, Meta("v1")).ok());
    auto manifest = store_->GetManifest("m", 1);
    ASSERT_TRUE(manifest.ok());
    victim_ = store_->BlobPath((*manifest)[1].blob);
  }
  void ExpectDetected(const std::string& needle) {
    auto r = store_->ReadVersion("m", 1);
    ASSERT_FALSE(r.ok()) << "corrupt data was returned";
    EXPECT_EQ(r.status().code(), StatusCode::kCorruption);
    EXPECT_NE(r.status().message().find("tile (0,1)"), std::string::npos) << r.status().message();
    EXPECT_NE(r.status().message().find(needle), std::string::npos) << r.status().message();
    auto f = store_->Fsck();
    ASSERT_TRUE(f.ok());
    ASSERT_FALSE(f->ok());
    EXPECT_NE(f->errors[0].find(needle), std::string::npos) << f->errors[0];
    // Other tiles are still readable.
    auto t = store_->ReadTiles("m", 1, {{0, 0}});
    ASSERT_TRUE(t.ok());
    EXPECT_EQ(t->size(), 1u);
  }
  TempDir tmp_;
  std::unique_ptr<MapStore> store_;
  std::string victim_;
};

TEST_P(CorruptionTest, FlippedByteIsDetected) {
  std::fstream f(victim_, std::ios::in | std::ios::out | std::ios::binary);
  f.seekg(100);
  char c;
  f.get(c);
  f.seekp(100);
  f.put(static_cast<char>(c ^ 0x01));
  f.close();
  ExpectDetected("corrupt");
}

TEST_P(CorruptionTest, TruncatedBlobIsDetected) {
  fs::resize_file(victim_, fs::file_size(victim_) - 7);
  ExpectDetected("truncated");
}

TEST_P(CorruptionTest, MissingBlobIsDetected) {
  fs::remove(victim_);
  ExpectDetected("missing");
}

TEST_P(MapStoreTest, DiskFullFailsTheCommitCleanly) {
  TempDir tmp;
  FaultInjectionEnv env(DefaultEnv());
  StoreOptions opt;
  opt.env = &env;
  auto store = OpenStore(tmp.path(), opt);
  ASSERT_TRUE(store->ImportMap("m", GridCloud(3, 3, 1), kTile, Meta("v1")).ok());
  for (int64_t fail_after : {0, 1, 2}) {
    VersionUpdate u;
    for (int i = 0; i < 3; ++i) u.tiles[{i, 1}] = TileCloud({i, 1}, 10 + static_cast<uint32_t>(fail_after));
    u.delta_added = TileCloud({0, 1}, 5);
    env.FailWritesAfter(fail_after);
    auto r = store->CommitVersion("m", 1, u);
    env.ClearFaults();
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), StatusCode::kIoError) << r.status().ToString();
  }
  {
    VersionUpdate u;
    u.tiles[{0, 0}] = TileCloud({0, 0}, 77);
    env.SetNoSpace(true);
    auto r = store->CommitVersion("m", 1, u);
    env.ClearFaults();
    EXPECT_EQ(r.status().code(), StatusCode::kResourceExhausted) << r.status().ToString();
    EXPECT_NE(r.status().message().find("free"), std::string::npos);
  }
  EXPECT_EQ(*store->Head("m"), 1u);
  EXPECT_EQ(Sorted(*store->ReadVersion("m", 1)), Sorted(GridCloud(3, 3, 1)));
  auto f = store->Fsck();
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->ok());
  // Failed commits left only orphans, which gc removes (grace 0).
  auto g = store->Gc(0);
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->blobs_removed, f->orphan_blobs.size());
  EXPECT_TRUE(store->Fsck()->orphan_blobs.empty());
  // The store works again afterwards.
  VersionUpdate u;
  u.tiles[{0, 0}] = TileCloud({0, 0}, 78);
  ASSERT_TRUE(store->CommitVersion("m", 1, u).ok());
}

TEST_P(MapStoreTest, AcknowledgedCommitSurvivesPowerCut) {
  TempDir tmp;
  FaultInjectionEnv env(DefaultEnv());
  StoreOptions opt;
  opt.env = &env;
  {
    auto store = OpenStore(tmp.path(), opt);
    ASSERT_TRUE(store->ImportMap("m", GridCloud(2, 2, 1), kTile, Meta("v1")).ok());
    VersionUpdate u;
    u.tiles[{1, 1}] = TileCloud({1, 1}, 5);
    ASSERT_TRUE(store->CommitVersion("m", 1, u).ok());
    ASSERT_TRUE(env.DropUnsyncedData().ok());  // everything not fsynced is lost
  }
  auto store = OpenStore(tmp.path());
  PointCloud expect = GridCloud(2, 2, 1);
  expect = PointDifference(expect, TileCloud({1, 1}, 1));
  expect.Append(TileCloud({1, 1}, 5));
  auto r = store->ReadVersion("m", 2);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(Sorted(*r), Sorted(expect));
  EXPECT_TRUE(store->Fsck()->ok());
}

TEST_P(MapStoreTest, GcKeepsReferencedAndYoungBlobs) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  ASSERT_TRUE(store->ImportMap("m", GridCloud(2, 2, 1), kTile, Meta("v1")).ok());
  // An orphan: a valid blob file nobody references.
  auto enc = EncodePointBlob(TileCloud({5, 5}, 1), {50, 50, 0});
  ASSERT_TRUE(enc.ok());
  const std::string id = HashToHex(Hash64(enc->data(), enc->size()));
  std::ofstream(store->BlobPath(id), std::ios::binary)
      .write(reinterpret_cast<const char*>(enc->data()), static_cast<std::streamsize>(enc->size()));
  auto f = store->Fsck();
  ASSERT_EQ(f->orphan_blobs.size(), 1u);
  EXPECT_TRUE(f->ok());
  auto g = store->Gc();  // default grace: the orphan is young
  EXPECT_EQ(g->blobs_removed, 0u);
  EXPECT_EQ(g->orphans_kept, 1u);
  g = store->Gc(0);
  EXPECT_EQ(g->blobs_removed, 1u);
  EXPECT_EQ(Sorted(*store->ReadVersion("m", 1)), Sorted(GridCloud(2, 2, 1)));
  EXPECT_TRUE(store->Fsck()->ok());
}

TEST_P(MapStoreTest, RecoveryRemovesTempFilesOfDeadInstances) {
  TempDir tmp;
  { auto store = OpenStore(tmp.path()); }
  // A dead instance's leftovers: a temp dir with a half-written blob, no lock holder.
  fs::create_directories(tmp.path() + "/tmp/i999999-dead");
  std::ofstream(tmp.path() + "/tmp/i999999-dead/1.tmp") << "partial";
  auto store = OpenStore(tmp.path());
  EXPECT_FALSE(fs::exists(tmp.path() + "/tmp/i999999-dead"));
  // A second live instance's temp dir is left alone.
  auto other = OpenStore(tmp.path());
  auto again = OpenStore(tmp.path());
  size_t dirs = 0;
  for (auto& e : fs::directory_iterator(tmp.path() + "/tmp")) dirs += e.is_directory();
  EXPECT_EQ(dirs, 3u);
  EXPECT_TRUE(store->Fsck()->stale_tmp.empty());
}

TEST_P(MapStoreTest, SessionsJobsAttachments) {
  TempDir tmp;
  StoreOptions opt;
  opt.session_retention_s = 1;
  auto store = OpenStore(tmp.path(), opt);
  std::vector<uint8_t> bytes(1000);
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<uint8_t>(i * 7);
  EXPECT_EQ(store->PutSession(bytes, 12345).status().code(), StatusCode::kCorruption);
  auto s = store->PutSession(bytes, Hash64(bytes.data(), bytes.size()), "robot-1");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(*store->ReadSession(s->id), bytes);
  // Directory session.
  TempDir src;
  fs::create_directories(src.path() + "/scans");
  std::ofstream(src.path() + "/session.json") << R"({"format":"mapkeep-session/1"})";
  std::ofstream(src.path() + "/scans/000000.bin") << "0123456789abcdef";
  auto ds = store->PutSessionDirectory(src.path(), "robot-2");
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  EXPECT_TRUE(fs::exists(*store->SessionPath(ds->id) + "/scans/000000.bin"));
  EXPECT_EQ(ds->bytes, 16u + 30u);
  // Jobs: a queue with atomic claims.
  JobRecord j;
  j.kind = "process-session";
  j.map = "m";
  j.session_id = s->id;
  auto id1 = store->EnqueueJob(j);
  auto id2 = store->EnqueueJob(j);
  ASSERT_TRUE(id1.ok() && id2.ok());
  auto c1 = store->ClaimNextJob();
  ASSERT_TRUE(c1.ok() && c1->has_value());
  EXPECT_EQ((*c1)->id, *id1);
  EXPECT_EQ((*c1)->state, JobState::kRunning);
  EXPECT_EQ((*c1)->attempts, 1);
  JobUpdate up;
  up.stage = "align";
  up.progress = 0.5;
  ASSERT_TRUE(store->UpdateJob(*id1, up).ok());
  EXPECT_EQ(store->GetJob(*id1)->stage, "align");
  EXPECT_EQ(store->UpdateJob(999, up).code(), StatusCode::kNotFound);
  EXPECT_EQ(*store->RequeueRunningJobs(), 1);
  JobFilter qf;
  qf.state = JobState::kQueued;
  EXPECT_EQ(store->ListJobs(qf)->size(), 2u);
  // Concurrent claimers never get the same job.
  for (int i = 0; i < 20; ++i) ASSERT_TRUE(store->EnqueueJob(j).ok());
  std::atomic<int> claimed{0};
  std::vector<int64_t> ids[4];
  std::vector<std::thread> th;
  for (int t = 0; t < 4; ++t) {
    th.emplace_back([&, t] {
      for (;;) {
        auto c = store->ClaimNextJob();
        if (!c.ok() || !c->has_value()) return;
        ids[t].push_back((*c)->id);
        claimed++;
      }
    });
  }
  for (auto& t : th) t.join();
  EXPECT_EQ(claimed.load(), 22);
  std::set<int64_t> uniq;
  for (auto& v : ids) uniq.insert(v.begin(), v.end());
  EXPECT_EQ(uniq.size(), 22u);
  EXPECT_EQ((store->ClaimNextJob())->has_value(), false);
  // Attachments.
  ASSERT_TRUE(store->ImportMap("m", GridCloud(1, 1, 1), kTile, Meta("v1")).ok());
  std::vector<uint8_t> hist = {9, 8, 7};
  ASSERT_TRUE(store->PutAttachment("m", 1, "persistence.bin", hist).ok());
  EXPECT_EQ(*store->GetAttachment("m", 1, "persistence.bin"), hist);
  EXPECT_EQ(store->GetAttachment("m", 1, "nope").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(store->PutAttachment("m", 7, "x", hist).code(), StatusCode::kNotFound);
  EXPECT_EQ(store->ListAttachments("m", 1)->size(), 1u);
  EXPECT_TRUE(store->Fsck()->ok());
  // Retention: sessions older than 1 s go at gc.
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  auto g = store->Gc();
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->sessions_removed, 2u);
  EXPECT_EQ(store->GetSession(s->id).status().code(), StatusCode::kNotFound);
}

TEST_P(MapStoreTest, ReadersSeeWholeVersionsDuringCommits) {
  TempDir tmp;
  auto store = OpenStore(tmp.path());
  // Every version v holds 3x3 tiles all generated with seed v: a reader can check that what it
  // read is entirely one version.
  ASSERT_TRUE(store->ImportMap("m", GridCloud(3, 3, 1), kTile, Meta("v1")).ok());
  std::atomic<bool> done{false};
  std::atomic<int> reads{0}, bad{0};
  std::vector<std::thread> readers;
  for (int t = 0; t < 3; ++t) {
    readers.emplace_back([&] {
      while (!done.load()) {
        auto head = store->Head("m");
        if (!head.ok()) { bad++; continue; }
        auto c = store->ReadVersion("m", *head);
        if (!c.ok() || Sorted(*c) != Sorted(GridCloud(3, 3, *head))) bad++;
        reads++;
      }
    });
  }
  for (uint32_t v = 1; v < 12; ++v) {
    VersionUpdate u;
    for (int x = 0; x < 3; ++x) {
      for (int y = 0; y < 3; ++y) u.tiles[{x, y}] = TileCloud({x, y}, v + 1);
    }
    auto r = store->CommitVersion("m", v, u);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
  }
  done = true;
  for (auto& t : readers) t.join();
  EXPECT_EQ(bad.load(), 0);
  EXPECT_GT(reads.load(), 0);
  // Two writers racing on one map: exactly one wins each round; the other sees the moved head.
  std::atomic<int> won{0}, lost{0};
  std::vector<std::thread> writers;
  for (int t = 0; t < 2; ++t) {
    writers.emplace_back([&, t] {
      VersionUpdate u;
      u.tiles[{0, 0}] = TileCloud({0, 0}, 100 + static_cast<uint32_t>(t));
      auto r = store->CommitVersion("m", 12, u);
      if (r.ok()) won++;
      else if (r.status().code() == StatusCode::kFailedPrecondition) lost++;
    });
  }
  for (auto& t : writers) t.join();
  EXPECT_EQ(won.load(), 1);
  EXPECT_EQ(lost.load(), 1);
}

MAPKEEP_INSTANTIATE_BACKENDS(MapStoreTest);
MAPKEEP_INSTANTIATE_BACKENDS(CorruptionTest);

}  // namespace
}  // namespace mapkeep::storage
