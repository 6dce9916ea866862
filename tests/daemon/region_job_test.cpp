// Region-scoped jobs in mapkeepd's pipeline runner (issue 22): a map of copies of one simulated
// site laid side by side far apart, sessions placed (by their initial guess) on one copy each.
// A job reads only its copy's tiles, commits only them, two jobs on different copies both commit
// without a redo, a job whose read tile moved on redoes, and a re-run job commits nothing twice.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <tuple>

#include <gtest/gtest.h>

#include "core/pipeline/process.h"
#include "core/pipeline/region.h"
#include "core/sim/simulator.h"
#include "daemon/backend_factory.h"
#include "proto/session_archive.h"
#include "storage/map_store.h"
#include "tests/common/block_site.h"
#include "tests/common/test_support.h"

namespace mapkeep::daemon {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kTile = 25.0;

struct Fixture {
  testing::TempDir tmp;
  PointCloud site;             // one copy of the prior (map frame)
  std::string session_dir;     // epoch 1 session on copy 0
  double pitch_m = 0;          // distance between copies
  float range_m = 0;           // the session's sensor range
};

const Fixture& Get() {
  static Fixture* f = [] {
    auto* x = new Fixture;
    testing::BlockSite bs = testing::MakeBlockSite(x->tmp.path());
    x->site = std::move(bs.prior);
    x->session_dir = bs.session_dir;
    x->range_m = bs.range_m;
    // Copies far enough apart that a session's region (footprint + sensor range) on one copy
    // reaches no other copy.
    const Eigen::AlignedBox3f b = x->site.Bounds();
    x->pitch_m = std::max(b.sizes().x(), b.sizes().y()) + 3.0 * x->range_m + 4 * kTile;
    return x;
  }();
  return *f;
}

// The session of the fixture moved onto copy (i, j): its initial guess shifted by the pitch.
std::string ShiftedSession(const std::string& dir, int i, int j) {
  const Fixture& f = Get();
  const std::string out = dir + "/session_" + std::to_string(i) + "_" + std::to_string(j);
  fs::copy(f.session_dir, out, fs::copy_options::recursive);
  json doc = json::parse(std::ifstream(out + "/session.json"));
  auto& m = doc["initial_guess"]["T_map_session"];
  m[3] = m[3].get<double>() + i * f.pitch_m;
  m[7] = m[7].get<double>() + j * f.pitch_m;
  std::ofstream(out + "/session.json") << doc.dump();
  return out;
}

struct Harness {
  testing::TempDir tmp;
  std::unique_ptr<Backend> backend;
  storage::MapStore* store = nullptr;
  JobRunner runner;
  uint64_t map_tiles = 0, map_bytes = 0;

  explicit Harness(int copies_x, int copies_y, json runner_cfg = {{"runner", "pipeline"}}) {
    const Fixture& f = Get();
    auto b = OpenStoreBackend(tmp.File("store"), json::object());
    EXPECT_TRUE(b.ok()) << b.status().ToString();
    backend = std::move(*b);
    store = StoreOf(backend.get());
    PointCloud all;
    for (int i = 0; i < copies_x; ++i)
      for (int j = 0; j < copies_y; ++j) {
        PointCloud c = f.site;
        for (auto& p : c.points) p += Eigen::Vector3f(float(i * f.pitch_m), float(j * f.pitch_m), 0.f);
        all.Append(c);
      }
    storage::VersionMeta meta;
    meta.author = "test";
    auto imp = store->ImportMap("site", all, kTile, meta);
    EXPECT_TRUE(imp.ok()) << imp.status().ToString();
    auto man = store->GetManifest("site", 0);
    EXPECT_TRUE(man.ok());
    map_tiles = man->size();
    for (const auto& e : *man) map_bytes += e.bytes;
    auto r = MakeJobRunner(runner_cfg, backend.get());
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    if (r.ok()) runner = *r;
  }

  // A job for `session_dir` as mapkeepd records it; `ctx` is ready to run.
  JobContext MakeJob(const std::string& session_dir, const std::string& name) {
    const std::string archive = tmp.File(name + ".mksa");
    auto packed = proto::PackSessionDirectory(session_dir);
    EXPECT_TRUE(packed.ok());
    std::ofstream(archive, std::ios::binary).write(packed->data(), static_cast<std::streamsize>(packed->size()));
    auto sid = backend->PutSession(archive, "robot");
    EXPECT_TRUE(sid.ok());
    Job job;
    job.map = "site";
    job.session_id = *sid;
    job.params = {{"owner", "robot"}};
    auto id = backend->EnqueueJob(job);
    EXPECT_TRUE(id.ok());
    job.id = *id;
    JobContext ctx;
    ctx.job = job;
    ctx.backend = backend.get();
    ctx.work_dir = tmp.File("work-" + name);
    fs::create_directories(ctx.work_dir);
    auto path = backend->SessionPath(*sid);
    EXPECT_TRUE(path.ok());
    ctx.session_archive = *path;
    return ctx;
  }

  std::map<storage::TileKey, std::string> Manifest(uint32_t v) {
    std::map<storage::TileKey, std::string> m;
    auto rows = store->GetManifest("site", v);
    EXPECT_TRUE(rows.ok());
    for (const auto& e : *rows) m[e.key] = e.blob;
    return m;
  }
  // Which copy a tile belongs to (its centre).
  std::pair<int, int> CopyOf(const storage::TileKey& k) const {
    const double p = Get().pitch_m;
    return {int(std::floor(((k.ix + 0.5) * kTile + p / 2) / p)), int(std::floor(((k.iy + 0.5) * kTile + p / 2) / p))};
  }
  void ExpectFsckClean() {
    auto fsck = store->Fsck();
    ASSERT_TRUE(fsck.ok());
    EXPECT_TRUE(fsck->ok()) << (fsck->errors.empty() ? "" : fsck->errors[0]);
  }
};

bool Ready() { return HavePipelineRunner(); }

TEST(RegionJob, ReadsOnlyTheTilesAroundTheSession) {
  if (!Ready()) GTEST_SKIP() << "mapkeepd built without the pipeline";
  Harness h(3, 3);
  JobContext ctx = h.MakeJob(ShiftedSession(h.tmp.path(), 1, 1), "a");  // the centre copy
  const auto before = h.store->tile_reads();
  Status st = h.runner(ctx);
  ASSERT_TRUE(st.ok()) << st.ToString();
  const auto after = h.store->tile_reads();
  const uint64_t tiles = after.tiles - before.tiles, bytes = after.bytes - before.bytes;
  std::printf("read %llu of %llu tiles, %llu of %llu bytes; result %s\n", (unsigned long long)tiles,
              (unsigned long long)h.map_tiles, (unsigned long long)bytes, (unsigned long long)h.map_bytes,
              ctx.result.dump().c_str());
  EXPECT_GT(tiles, 0u);
  EXPECT_EQ(tiles, ctx.result["region"]["tiles_read"].get<uint64_t>());
  // Exactly the tiles of version 1 whose square overlaps the job's box were read, and all of
  // them are the centre copy's (the region stays within the gaps around it).
  const auto& box = ctx.result["region"]["box"];
  ASSERT_TRUE(box.is_array()) << ctx.result.dump();
  const auto v1 = h.Manifest(1);
  uint64_t in_box = 0, centre_tiles = 0;
  for (const auto& [k, blob] : v1) {
    const bool centre = h.CopyOf(k) == std::make_pair(1, 1);
    centre_tiles += centre;
    const bool overlaps = (k.ix + 1) * kTile >= box[0].get<double>() && k.ix * kTile <= box[2].get<double>() &&
                          (k.iy + 1) * kTile >= box[1].get<double>() && k.iy * kTile <= box[3].get<double>();
    if (!overlaps) continue;
    ++in_box;
    EXPECT_TRUE(centre) << "tile " << k.ix << "," << k.iy << " of another copy lies in the region";
  }
  EXPECT_EQ(tiles, in_box);
  EXPECT_LE(tiles, centre_tiles);
  EXPECT_LT(bytes * 8, h.map_bytes);
  // The commit changed only tiles of the centre copy; every other tile kept its blob.
  const auto v2 = h.Manifest(2);
  size_t changed = 0;
  for (const auto& [k, blob] : v2) {
    auto it = v1.find(k);
    if (it != v1.end() && it->second == blob) continue;
    ++changed;
    EXPECT_EQ(h.CopyOf(k), std::make_pair(1, 1)) << "tile " << k.ix << "," << k.iy;
  }
  for (const auto& [k, blob] : v1)
    if (!v2.count(k)) {
      EXPECT_EQ(h.CopyOf(k), std::make_pair(1, 1));
    }
  EXPECT_GT(changed, 0u);
  h.ExpectFsckClean();
}

// A session longer than the runner's chunk budget is streamed (issue 22): read from the job's
// directory in chunks of scans and committed as one version, with what a whole job commits.
TEST(RegionJob, AStreamedSessionIsCommittedLikeAWholeOne) {
  if (!Ready()) GTEST_SKIP() << "mapkeepd built without the pipeline";
  auto in = pipeline::LoadMapInput(Get().session_dir);
  ASSERT_TRUE(in.ok());
  PointCloud committed[2];
  for (int streamed = 0; streamed < 2; ++streamed) {
    json cfg = {{"runner", "pipeline"}};
    if (streamed) cfg["stream_chunk_points"] = in->cloud.size() / 3 + 1;
    Harness h(1, 1, cfg);
    JobContext ctx = h.MakeJob(Get().session_dir, streamed ? "streamed" : "whole");
    Status st = h.runner(ctx);
    ASSERT_TRUE(st.ok()) << st.ToString();
    EXPECT_EQ(ctx.result.contains("stream_session_points"), streamed == 1) << ctx.result.dump();
    if (streamed) {
      EXPECT_EQ(ctx.result["stream_session_points"].get<size_t>(), in->cloud.size());
    }
    auto v2 = h.store->ReadVersion("site", 2);
    ASSERT_TRUE(v2.ok()) << v2.status().ToString();
    committed[streamed] = std::move(*v2);
    h.ExpectFsckClean();
  }
  // The same surface (a place several chunks see is stored once, so fewer points): the 0.2 m
  // voxels of each version are nearly all occupied in the other.
  std::set<std::tuple<int, int, int>> voxels[2];
  for (int k = 0; k < 2; ++k)
    for (const auto& p : committed[k].points)
      voxels[k].insert({int(std::floor(p.x() / 0.2f)), int(std::floor(p.y() / 0.2f)), int(std::floor(p.z() / 0.2f))});
  for (int k = 0; k < 2; ++k) {
    size_t shared = 0;
    for (const auto& v : voxels[k]) shared += voxels[1 - k].count(v);
    EXPECT_GT(double(shared) / double(voxels[k].size()), 0.95) << (k ? "streamed in whole" : "whole in streamed");
  }
  std::printf("version 2: %zu points whole, %zu streamed; %zu / %zu voxels\n", committed[0].size(),
              committed[1].size(), voxels[0].size(), voxels[1].size());
}

TEST(RegionJob, TwoJobsOnDisjointRegionsBothCommitWithoutRedo) {
  if (!Ready()) GTEST_SKIP() << "mapkeepd built without the pipeline";
  Harness h(3, 1);  // jobs on copies 0 and 1; copy 2 is nobody's
  JobContext a = h.MakeJob(ShiftedSession(h.tmp.path(), 0, 0), "a");
  const std::string b_dir = ShiftedSession(h.tmp.path(), 1, 0);
  JobContext b = h.MakeJob(b_dir, "b");
  // b runs to its commit while a is about to commit: a read version 1, the head is 2 then.
  bool ran_b = false;
  Status st_b;
  a.progress = [&](const std::string& stage, double fraction) {
    if (stage == "commit" && fraction == 0.0 && !ran_b) {
      ran_b = true;
      st_b = h.runner(b);
    }
  };
  Status st_a = h.runner(a);
  ASSERT_TRUE(ran_b);
  ASSERT_TRUE(st_b.ok()) << st_b.ToString();
  ASSERT_TRUE(st_a.ok()) << st_a.ToString();
  EXPECT_EQ(b.version, 2u);
  EXPECT_EQ(a.version, 3u);
  EXPECT_FALSE(a.result.contains("redone_on_new_head")) << a.result.dump();
  EXPECT_FALSE(b.result.contains("redone_on_new_head")) << b.result.dump();
  // The head holds both updates: copy 0's tiles as a committed them, copy 1's as b did; copy
  // 2's tiles, which neither job read, are byte-identical (same blob) to version 1.
  const auto v1 = h.Manifest(1), v2 = h.Manifest(2), v3 = h.Manifest(3);
  size_t changed_a = 0, changed_b = 0, untouched = 0;
  for (const auto& [k, blob] : v3) {
    const auto copy = h.CopyOf(k);
    auto in1 = v1.find(k);
    const bool same_as_v1 = in1 != v1.end() && in1->second == blob;
    if (copy.first == 2) {
      EXPECT_TRUE(same_as_v1) << "tile " << k.ix << "," << k.iy;
      ++untouched;
    } else if (copy.first == 1) {
      EXPECT_EQ(v2.at(k), blob);  // a did not touch b's copy
      if (!same_as_v1) ++changed_b;
    } else if (!same_as_v1) {
      ++changed_a;
    }
  }
  for (const auto& [k, blob] : v1) {
    if (h.CopyOf(k).first == 2) {
      EXPECT_TRUE(v3.count(k)) << "tile " << k.ix << "," << k.iy;
    }
  }
  EXPECT_GT(changed_a, 0u);
  EXPECT_GT(changed_b, 0u);
  EXPECT_GT(untouched, 0u);
  auto ver_a = h.store->GetVersion("site", 3), ver_b = h.store->GetVersion("site", 2);
  ASSERT_TRUE(ver_a.ok() && ver_b.ok());
  EXPECT_EQ(ver_a->job_id, a.job.id);
  EXPECT_EQ(ver_b->job_id, b.job.id);
  // Delta logs: each version's delta lies in its own copy.
  auto added = h.store->ReadDeltaAdded("site", 3);
  ASSERT_TRUE(added.ok());
  ASSERT_FALSE(added->points.empty());
  for (const auto& p : added->points) EXPECT_LT(p.x(), Get().pitch_m / 2);
  auto added_b = h.store->ReadDeltaAdded("site", 2);
  ASSERT_TRUE(added_b.ok());
  for (const auto& p : added_b->points) EXPECT_GT(p.x(), Get().pitch_m / 2);
  // Both sessions' evidence is in the newest persistence history.
  auto hist3 = h.store->GetAttachment("site", 3, "persistence_history");
  auto hist2 = h.store->GetAttachment("site", 2, "persistence_history");
  ASSERT_TRUE(hist3.ok() && hist2.ok());
  auto p3 = persistence::PersistenceHistory::Deserialize(*hist3);
  auto p2 = persistence::PersistenceHistory::Deserialize(*hist2);
  ASSERT_TRUE(p3.ok() && p2.ok());
  EXPECT_GT(p2->num_entries(), 0u);
  EXPECT_GT(p3->num_entries(), p2->num_entries());
  auto near_b = p3->Entries(Eigen::Vector3f(float(Get().pitch_m), 0, 0), float(Get().pitch_m / 2), 1e300);
  auto near_a = p3->Entries(Eigen::Vector3f(0, 0, 0), float(Get().pitch_m / 2), 1e300);
  EXPECT_FALSE(near_a.empty());
  EXPECT_FALSE(near_b.empty());
  // b committed first: its history holds its own evidence only, none on a's copy.
  EXPECT_TRUE(p2->Entries(Eigen::Vector3f(0, 0, 0), float(Get().pitch_m / 2), 1e300).empty());
  EXPECT_FALSE(p2->Entries(Eigen::Vector3f(float(Get().pitch_m), 0, 0), float(Get().pitch_m / 2), 1e300).empty());
  // Sight lines (what the sessions saw, for step 7): b's views in version 2, a's joined to them
  // in version 3, each on its own copy.
  auto sl2 = h.store->GetAttachment("site", 2, "sight_lines");
  auto sl3 = h.store->GetAttachment("site", 3, "sight_lines");
  ASSERT_TRUE(sl2.ok() && sl3.ok()) << sl2.status().ToString() << " " << sl3.status().ToString();
  auto views2 = change::ScanViews::Deserialize(sl2->data(), sl2->size());
  auto views3 = change::ScanViews::Deserialize(sl3->data(), sl3->size());
  ASSERT_TRUE(views2.ok() && views3.ok());
  const size_t views_a = a.result["sight_lines_added"].get<size_t>(), views_b = b.result["sight_lines_added"].get<size_t>();
  EXPECT_GT(views_a, 0u);
  EXPECT_EQ(views2->num_scans(), views_b);
  EXPECT_EQ(views3->num_scans(), views_a + views_b);
  size_t on_a = 0;
  for (const Eigen::Vector3f& o : views3->Origins()) on_a += o.x() < Get().pitch_m / 2;
  EXPECT_EQ(on_a, views_a);
  for (const Eigen::Vector3f& o : views2->Origins()) EXPECT_GT(o.x(), Get().pitch_m / 2);
  EXPECT_EQ(a.result["sight_lines_read"].get<size_t>(), 0u) << "version 1 was committed without sight lines";
  // A later job on b's copy reads b's views only: the region's, not the whole attachment.
  JobContext c = h.MakeJob(b_dir, "c");
  Status st_c = h.runner(c);
  ASSERT_TRUE(st_c.ok()) << st_c.ToString();
  EXPECT_EQ(c.result["sight_lines_read"].get<size_t>(), views_b) << c.result.dump();
  h.ExpectFsckClean();
}

TEST(RegionJob, AJobWhoseReadTileMovedOnRedoesAndIsCommittedOnce) {
  if (!Ready()) GTEST_SKIP() << "mapkeepd built without the pipeline";
  Harness h(2, 1);
  JobContext a = h.MakeJob(ShiftedSession(h.tmp.path(), 0, 0), "a");
  // Just before a commits, another writer rewrites one tile inside a's region.
  int interfered = 0;
  a.progress = [&](const std::string& stage, double fraction) {
    if (stage != "commit" || fraction != 0.0 || interfered) return;
    ++interfered;
    auto rows = h.store->GetManifest("site", 0);
    ASSERT_TRUE(rows.ok());
    for (const auto& e : *rows) {
      if (h.CopyOf(e.key) != std::make_pair(0, 0) || e.points < 10) continue;
      auto tiles = h.store->ReadTiles("site", 0, {e.key});
      ASSERT_TRUE(tiles.ok());
      storage::VersionUpdate u;
      std::vector<uint32_t> idx((*tiles)[0].cloud.size() / 2);  // half of the tile's points
      for (uint32_t i = 0; i < idx.size(); ++i) idx[i] = i;
      u.tiles.emplace(e.key, (*tiles)[0].cloud.Select(std::span<const uint32_t>(idx)));
      u.meta.author = "operator";
      auto head = h.store->Head("site");
      ASSERT_TRUE(head.ok());
      auto c2 = h.store->CommitVersion("site", *head, u);
      ASSERT_TRUE(c2.ok()) << c2.status().ToString();
      return;
    }
  };
  Status st = h.runner(a);
  ASSERT_TRUE(st.ok()) << st.ToString();
  EXPECT_EQ(interfered, 1);
  EXPECT_EQ(a.result.value("redone_on_new_head", 0), 1) << a.result.dump();
  EXPECT_NE(a.result.value("redo_reason", "").find("moved on"), std::string::npos) << a.result.dump();
  EXPECT_EQ(a.version, 3u);
  // After a crash between the commit and the job's "succeeded" the job runs again: it finds
  // its version and commits nothing.
  JobContext again;
  again.job = a.job;
  again.backend = a.backend;
  again.session_archive = a.session_archive;
  again.work_dir = h.tmp.File("work-again");
  fs::create_directories(again.work_dir);
  Status st2 = h.runner(again);
  ASSERT_TRUE(st2.ok()) << st2.ToString();
  EXPECT_EQ(again.version, 3u);
  EXPECT_TRUE(again.result.value("recovered_commit", false));
  auto head = h.store->Head("site");
  ASSERT_TRUE(head.ok());
  EXPECT_EQ(*head, 3u);
  h.ExpectFsckClean();
}

TEST(RegionJob, HistoryIsFilteredByCellsAndEvidenceAppendedToTheNewest) {
  persistence::PersistenceHistory whole(2.0f);
  auto entry = [](float x, float y, double t) {
    persistence::HistoryEntry e;
    e.time_s = t;
    e.centroid_m = {x, y, 0.5f};
    e.semantic_class = 10;
    e.present = 1;
    e.shape_m = {{x, y, 0.f}, {x + 0.1f, y, 0.2f}};
    return e;
  };
  whole.Add(entry(1, 1, 10));
  whole.Add(entry(1.5, 1.2, 20));
  whole.Add(entry(500, 3, 10));
  whole.Add(entry(-300, -300, 10));
  const std::vector<uint8_t> bytes = whole.Serialize();
  const Eigen::AlignedBox2d box(Eigen::Vector2d(-10, -10), Eigen::Vector2d(10, 10));
  auto region = pipeline::HistoryInRegion(bytes, box);
  ASSERT_TRUE(region.ok()) << region.status().ToString();
  EXPECT_EQ(region->num_cells(), 1u);
  EXPECT_EQ(region->num_entries(), 2u);
  // The session's evidence: one entry in the region's cell, one in a new cell.
  persistence::PersistenceHistory after = *region;
  after.Add(entry(1.2, 1.1, 30));
  after.Add(entry(8, 8, 30));
  // Meanwhile another job appended evidence far away.
  persistence::PersistenceHistory newest = whole;
  newest.Add(entry(500.5, 3, 25));
  auto merged = pipeline::AppendHistoryEvidence(newest.Serialize(), *region, after);
  ASSERT_TRUE(merged.ok()) << merged.status().ToString();
  auto m = persistence::PersistenceHistory::Deserialize(*merged);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  persistence::PersistenceHistory expect = newest;
  expect.Add(entry(1.2, 1.1, 30));
  expect.Add(entry(8, 8, 30));
  EXPECT_TRUE(*m == expect);
  EXPECT_EQ(m->num_entries(), 7u);
  // Bad input: a flipped byte is refused, as by Deserialize.
  std::vector<uint8_t> bad = bytes;
  bad[bad.size() / 2] ^= 0x40;
  EXPECT_EQ(pipeline::HistoryInRegion(bad, box).status().code(), StatusCode::kCorruption);
  EXPECT_EQ(pipeline::AppendHistoryEvidence(bad, *region, after).status().code(), StatusCode::kCorruption);
  // `after` that lost entries is not this session's update of `before`.
  EXPECT_EQ(pipeline::AppendHistoryEvidence(bytes, after, *region).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace mapkeep::daemon
