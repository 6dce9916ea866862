// What only the PostgreSQL store has (issue 25): job leases across nodes, one version per job,
// gc marks, and commits of several nodes to one map. The shared contract (maps, versions,
// manifests, jobs, attachments, region commits) runs on both backends in map_store_test.cpp and
// region_commit_test.cpp.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <thread>

#include "storage/hash.h"
#include "storage/map_store.h"
#include "tests/common/pg_test_server.h"
#include "tests/common/test_support.h"

namespace mapkeep::storage {
namespace {

using mapkeep::testing::TempDir;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

constexpr double kTile = 10.0;

PointCloud TileCloud(TileKey k, uint32_t seed, size_t n = 100) {
  std::mt19937 rng(seed * 7919u + static_cast<uint32_t>(k.ix * 31 + k.iy));
  std::uniform_real_distribution<float> u(0.01f, 9.99f);
  PointCloud c(n);
  for (size_t i = 0; i < n; ++i)
    c.points[i] = Eigen::Vector3f(static_cast<float>(k.ix * kTile) + u(rng),
                                  static_cast<float>(k.iy * kTile) + u(rng), u(rng));
  return c;
}

class PgMetadata : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!testing::HavePostgresBinaries())
      GTEST_SKIP() << "PostgreSQL is not installed: install the `postgresql` package";
    std::string why;
    pg_ = testing::SharedPgServer(&why);
    ASSERT_NE(pg_, nullptr) << why;
    conninfo_ = pg_->FreshDatabase(&why);
    ASSERT_FALSE(conninfo_.empty()) << why;
  }
  std::unique_ptr<MetadataStore> Node(const std::string& name, double lease_s = 30) {
    PostgresOptions o;
    o.node_id = name;
    o.lease_s = lease_s;
    auto m = OpenPostgresMetadata(conninfo_, o);
    EXPECT_TRUE(m.ok()) << m.status().ToString();
    return m.ok() ? std::move(*m) : nullptr;
  }
  std::unique_ptr<MapStore> Store(const std::string& dir, const std::string& node) {
    StoreOptions o;
    o.postgres_conninfo = conninfo_;
    o.postgres.node_id = node;
    auto s = MapStore::Open(dir, o);
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    return s.ok() ? std::move(*s) : nullptr;
  }
  testing::PgTestServer* pg_ = nullptr;
  std::string conninfo_;
};

JobRecord AJob() {
  JobRecord j;
  j.kind = "process-session";
  j.map = "m";
  j.session_id = "s1";
  return j;
}

TEST_F(PgMetadata, BadConninfoIsAClearError) {
  auto m =
      OpenPostgresMetadata("host=127.0.0.1 port=1 user=postgres password=secret connect_timeout=5");
  ASSERT_FALSE(m.ok());
  EXPECT_EQ(m.status().code(), StatusCode::kIoError);
  EXPECT_NE(m.status().message().find("cannot connect"), std::string::npos) << m.status().message();
  EXPECT_NE(m.status().message().find("port=1"), std::string::npos) << m.status().message();
  EXPECT_EQ(m.status().message().find("secret"), std::string::npos)
      << "the password leaked: " << m.status().message();
  EXPECT_EQ(OpenPostgresMetadata("").status().code(), StatusCode::kInvalidArgument);
}

// The database restarts under an open store (failover, upgrade): the calls in flight fail with a
// clear error, later calls reconnect; nothing committed is lost.
TEST_F(PgMetadata, AServerRestartCostsAtMostOneFailedCallPerPooledConnection) {
  TempDir tmp;
  auto store = Store(tmp.path(), "node-a");
  ASSERT_TRUE(store->ImportMap("m", TileCloud({0, 0}, 1), kTile, {}).ok());
  // The process's server comes back on the same port, so later tests of this process still find it.
  std::string why;
  ASSERT_TRUE(pg_->Restart(&why)) << why;
  int failures = 0;
  Result<uint32_t> head = Status::Internal("not called");
  for (int i = 0; i < 10; ++i) {
    head = store->Head("m");
    if (head.ok()) break;
    ++failures;
    EXPECT_EQ(head.status().code(), StatusCode::kIoError);
    EXPECT_NE(head.status().message().find("postgres"), std::string::npos)
        << head.status().message();
  }
  ASSERT_TRUE(head.ok()) << head.status().ToString();
  EXPECT_EQ(*head, 1u);
  EXPECT_LE(failures, 8) << "more failed calls than pooled connections";
  VersionUpdate u;
  u.tiles[{0, 0}] = TileCloud({0, 0}, 2);
  // Commits run in a transaction whose BEGIN finds a dead connection and takes a fresh one.
  auto c = store->CommitVersion("m", 1, u);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  auto f = store->Fsck();
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_TRUE(f->ok()) << f->errors.front();
}

TEST_F(PgMetadata, AnExpiredLeaseIsRequeuedAndTheOldOwnerLosesTheJob) {
  auto a = Node("node-a", /*lease_s=*/1.0);
  auto b = Node("node-b", /*lease_s=*/1.0);
  ASSERT_TRUE(a && b);
  auto id1 = a->EnqueueJob(AJob());
  auto id2 = a->EnqueueJob(AJob());
  ASSERT_TRUE(id1.ok() && id2.ok());
  auto ca = a->ClaimNextJob();
  ASSERT_TRUE(ca.ok() && ca->has_value());
  EXPECT_EQ((*ca)->id, *id1);
  // Another node gets the next job, not the leased one.
  auto cb = b->ClaimNextJob();
  ASSERT_TRUE(cb.ok() && cb->has_value());
  EXPECT_EQ((*cb)->id, *id2);
  EXPECT_FALSE(b->ClaimNextJob()->has_value());
  EXPECT_TRUE(a->RenewJobLease(*id1).ok());
  EXPECT_EQ(b->RenewJobLease(*id1).code(), StatusCode::kFailedPrecondition)
      << "b does not hold job 1";
  // b keeps its lease alive; a stops heartbeating job 1 (as if killed): b takes it over.
  std::optional<JobRecord> taken;
  const auto deadline = Clock::now() + std::chrono::seconds(20);
  while (!taken && Clock::now() < deadline) {
    ASSERT_TRUE(b->RenewJobLease(*id2).ok());
    auto c = b->ClaimNextJob();
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    if (c->has_value())
      taken = **c;
    else
      std::this_thread::sleep_for(std::chrono::milliseconds(100));  // polling the queue
  }
  ASSERT_TRUE(taken.has_value()) << "the expired job was never re-queued";
  EXPECT_EQ(taken->id, *id1);
  EXPECT_EQ(taken->attempts, 2);
  // a's late heartbeat fails: it must stop and not record the job's end.
  auto lost = a->RenewJobLease(*id1);
  EXPECT_EQ(lost.code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(lost.message().find("node-a"), std::string::npos) << lost.message();
  EXPECT_TRUE(b->RenewJobLease(*id1).ok());
  EXPECT_EQ(b->GetJob(*id2)->state, JobState::kRunning) << "a renewed lease must not expire";
}

TEST_F(PgMetadata, RequeueAtStartTakesOnlyThisNodesJobs) {
  auto a = Node("node-a");
  auto b = Node("node-b");
  ASSERT_TRUE(a->EnqueueJob(AJob()).ok());
  ASSERT_TRUE(a->EnqueueJob(AJob()).ok());
  ASSERT_TRUE(a->ClaimNextJob()->has_value());
  ASSERT_TRUE(b->ClaimNextJob()->has_value());
  // b restarts: only its own job goes back; a's (alive, leased) stays running.
  EXPECT_EQ(*b->RequeueRunningJobs(), 1);
  JobFilter running;
  running.state = JobState::kRunning;
  auto r = a->ListJobs(running);
  ASSERT_EQ(r->size(), 1u);
  EXPECT_TRUE(a->RenewJobLease((*r)[0].id).ok());
}

TEST_F(PgMetadata, ConcurrentClaimersOfSeveralNodesNeverShareAJob) {
  std::vector<std::unique_ptr<MetadataStore>> nodes;
  for (const char* name : {"node-0", "node-1", "node-2"}) nodes.push_back(Node(name));
  for (int i = 0; i < 60; ++i) ASSERT_TRUE(nodes[0]->EnqueueJob(AJob()).ok());
  std::vector<int64_t> ids[6];
  std::vector<std::thread> th;
  for (int t = 0; t < 6; ++t) {
    th.emplace_back([&, t] {
      for (;;) {
        auto c = nodes[t % 3]->ClaimNextJob();
        if (!c.ok() || !c->has_value()) return;
        ids[t].push_back((*c)->id);
      }
    });
  }
  for (auto& t : th) t.join();
  std::set<int64_t> all;
  size_t n = 0;
  for (auto& v : ids) {
    all.insert(v.begin(), v.end());
    n += v.size();
  }
  EXPECT_EQ(n, 60u);
  EXPECT_EQ(all.size(), 60u);
}

TEST_F(PgMetadata, AJobCommitsAtMostOneVersion) {
  TempDir tmp;
  auto store = Store(tmp.path(), "node-a");
  ASSERT_TRUE(store->ImportMap("m", TileCloud({0, 0}, 1), kTile, {}).ok());
  VersionUpdate u;
  u.tiles[{0, 0}] = TileCloud({0, 0}, 2);
  u.meta.job_id = 7;
  auto c1 = store->CommitVersion("m", 1, u);
  ASSERT_TRUE(c1.ok()) << c1.status().ToString();
  // The same job again (its lease expired and another node re-ran it), on the new head.
  u.tiles[{0, 0}] = TileCloud({0, 0}, 3);
  auto c2 = store->CommitVersion("m", 2, u);
  EXPECT_EQ(c2.status().code(), StatusCode::kAlreadyExists) << c2.status().ToString();
  EXPECT_NE(c2.status().message().find("job 7"), std::string::npos) << c2.status().message();
  EXPECT_EQ(*store->Head("m"), 2u);
  auto f = store->Fsck();
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->ok()) << f->errors.front();
}

TEST_F(PgMetadata, TwoNodesCommittingToOneMapMakeOneGapFreeLine) {
  TempDir tmp;
  auto a = Store(tmp.path(), "node-a");
  auto b = Store(tmp.path(), "node-b");
  ASSERT_TRUE(a->ImportMap("m", TileCloud({0, 0}, 1), kTile, {}).ok());
  std::atomic<int> redos{0};
  auto commit_loop = [&](MapStore* s, int node) {
    for (int i = 0; i < 8; ++i) {
      for (;;) {
        auto head = s->Head("m");
        ASSERT_TRUE(head.ok());
        VersionUpdate u;
        u.tiles[{node, i}] = TileCloud({node, i}, static_cast<uint32_t>(100 * node + i));
        auto c = s->CommitVersion("m", *head, u);
        if (c.ok()) break;
        ASSERT_EQ(c.status().code(), StatusCode::kFailedPrecondition) << c.status().ToString();
        redos++;
      }
    }
  };
  std::thread ta(commit_loop, a.get(), 1), tb(commit_loop, b.get(), 2);
  ta.join();
  tb.join();
  EXPECT_EQ(*a->Head("m"), 17u);
  auto vs = b->ListVersions("m");
  ASSERT_EQ(vs->size(), 17u);
  for (size_t i = 0; i < vs->size(); ++i) {
    EXPECT_EQ((*vs)[i].version, i + 1);
    EXPECT_EQ((*vs)[i].parent, i);
  }
  EXPECT_EQ(a->GetManifest("m", 0)->size(), 17u) << "every node's tiles are in the head";
  auto f = a->Fsck();
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->ok()) << f->errors.front();
  EXPECT_TRUE(f->orphan_blobs.empty());
}

TEST_F(PgMetadata, GcSweepsOnlyBlobsMarkedForTheGracePeriodAndStillUnreferenced) {
  TempDir tmp;
  auto a = Store(tmp.path(), "node-a");
  auto b = Store(tmp.path(), "node-b");
  ASSERT_TRUE(a->ImportMap("m", TileCloud({0, 0}, 1), kTile, {}).ok());
  // Two orphans: valid blob files nobody references (e.g. a node died before its commit).
  auto write_orphan = [&](TileKey k, uint32_t seed) {
    auto enc = EncodePointBlob(TileCloud(k, seed), {k.ix * kTile, k.iy * kTile, 0});
    EXPECT_TRUE(enc.ok());
    const std::string id = HashToHex(Hash64(enc->data(), enc->size()));
    std::ofstream(a->BlobPath(id), std::ios::binary)
        .write(reinterpret_cast<const char*>(enc->data()),
               static_cast<std::streamsize>(enc->size()));
    return id;
  };
  const std::string reused = write_orphan({1, 0}, 5);
  const std::string dead = write_orphan({2, 0}, 5);
  auto g = a->Gc();  // default grace (1 h): marked, kept
  ASSERT_TRUE(g.ok()) << g.status().ToString();
  EXPECT_EQ(g->blobs_removed, 0u);
  EXPECT_EQ(g->orphans_kept, 2u);
  // Node b commits the very content of one orphan: the blob is re-used (its mark dropped).
  VersionUpdate u;
  u.tiles[{1, 0}] = TileCloud({1, 0}, 5);
  auto c = b->CommitVersion("m", 1, u);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(c->blobs_reused, 1u);
  g = a->Gc(0);
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->blobs_removed, 1u);
  EXPECT_TRUE(fs::exists(a->BlobPath(reused)));
  EXPECT_FALSE(fs::exists(a->BlobPath(dead)));
  auto f = b->Fsck();
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(f->ok()) << f->errors.front();
  EXPECT_TRUE(f->orphan_blobs.empty());
}

TEST_F(PgMetadata, AWriterReusingABlobWaitsForItsSweepToFinish) {
  auto a = Node("node-a");
  auto b = Node("node-b");
  ASSERT_TRUE(a->MarkBlobs({"00000000000000aa", "00000000000000bb"}).ok());
  // A mark dropped before the sweep (a writer re-used the blob) is not swept.
  ASSERT_TRUE(b->UnmarkBlob("00000000000000bb").ok());
  std::atomic<bool> unmarked{false};
  bool unmarked_during_remove = true;
  std::thread writer;
  auto removed = a->SweepBlobs(0, [&](const std::string& blob) {
    EXPECT_EQ(blob, "00000000000000aa");
    // A writer of the same blob arrives while the file is being removed: it must wait.
    writer = std::thread([&] {
      EXPECT_TRUE(b->UnmarkBlob(blob).ok());
      unmarked = true;
    });
    std::this_thread::sleep_for(std::chrono::milliseconds(300));  // give it time to (wrongly) pass
    unmarked_during_remove = unmarked.load();
    return Status::Ok();
  });
  ASSERT_TRUE(removed.ok()) << removed.status().ToString();
  EXPECT_EQ(*removed, 1u);
  writer.join();
  EXPECT_FALSE(unmarked_during_remove) << "the writer did not wait for the sweep's row lock";
  EXPECT_TRUE(unmarked.load());
  // Marks younger than the grace period stay.
  ASSERT_TRUE(a->MarkBlobs({"00000000000000cc"}).ok());
  EXPECT_EQ(*a->SweepBlobs(3600, [](const std::string&) { return Status::Ok(); }), 0u);
}

}  // namespace
}  // namespace mapkeep::storage
