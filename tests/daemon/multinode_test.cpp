// Issue 25, "Done when": a real PostgreSQL (started here: initdb + pg_ctl as an unprivileged
// user) and 3 mapkeepd nodes on loopback sharing it and one blob directory; 5 robots upload 20
// sessions to 2 maps through different nodes; one node is killed with kill -9 while it runs a job
// and while a robot is uploading to it. Every upload ends as exactly one version, the version
// history of each map equals a single-node run (SQLite store) of the same uploads in the same
// order per map, and fsck of the shared store is clean.
//
// Uploads to one map are made one after the other (each waits for its job), so that the order
// per map is defined; the two maps' uploads and jobs run concurrently on the three nodes.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>

#include <array>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>

#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "storage/map_store.h"
#include "tests/common/pg_test_server.h"
#include "tests/common/test_support.h"
#include "tests/daemon/daemon_process.h"
#include "tests/daemon/daemon_test_util.h"

namespace mapkeep::daemon {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

constexpr int kNodes = 3;
constexpr int kRobots = 5;
constexpr int kSessions = 20;
constexpr uint64_t kChunk = 4096;
const char* const kMaps[2] = {"a", "b"};

std::string Numbered(const char* prefix, int i) {
  std::string s = prefix;
  s += std::to_string(i);
  return s;
}

json NodeConfig(const std::string& dir, const std::string& backend, int stage_ms) {
  return {
      {"store", dir},
      {"backend", backend},
      {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
      {"workers", 1},
      {"limits", {{"chunk_bytes", kChunk}, {"min_free_disk_bytes", 0}, {"upload_sync_bytes", 0}}},
      {"pipeline", {{"runner", "slow"}, {"stage_ms", stage_ms}}},  // tests/daemon/slow_runner.h
      {"log", {{"file", dir + ".log"}, {"level", "warn"}}}};
}

std::unique_ptr<proto::Client> Connect(const std::string& endpoint, int robot) {
  proto::ClientOptions o;
  o.endpoint = endpoint;
  o.client_id = Numbered("robot-", robot) + "/t";
  o.timeout_ms = 1500;
  o.retries = 1;
  auto c = proto::Client::Connect(o);
  return c.ok() ? std::move(*c) : nullptr;
}

// One map's history as a single node would make it: everything but ids and times.
struct VersionSummary {
  uint32_t version = 0, parent = 0;
  std::string author;
  uint64_t num_points = 0, num_tiles = 0, tiles_changed = 0, points_added = 0;
  std::vector<std::string> blobs;  // manifest, by tile
  bool operator==(const VersionSummary&) const = default;
};

std::vector<VersionSummary> History(storage::MapStore& store, const std::string& map) {
  std::vector<VersionSummary> out;
  auto vs = store.ListVersions(map);
  EXPECT_TRUE(vs.ok()) << vs.status().ToString();
  if (!vs.ok()) return out;
  for (const auto& v : *vs) {
    VersionSummary s{v.version,   v.parent,        v.author,       v.num_points,
                     v.num_tiles, v.tiles_changed, v.points_added, {}};
    auto manifest = store.GetManifest(map, v.version);
    EXPECT_TRUE(manifest.ok());
    if (manifest.ok())
      for (const auto& e : *manifest) s.blobs.push_back(e.blob);
    out.push_back(std::move(s));
  }
  return out;
}

class Cluster {
 public:
  Cluster(const std::string& root, const std::string& conninfo) {
    for (int i = 0; i < kNodes; ++i) {
      json c = NodeConfig(root + Numbered("/node", i), "postgres", /*stage_ms=*/120);
      c["blobs"] = root + "/shared";
      c["postgres"] = {{"conninfo", conninfo}, {"node", Numbered("node-", i)}, {"lease_s", 2}};
      configs_[i] = root + Numbered("/node", i) + ".json";
      std::ofstream(configs_[i]) << c.dump(2);
      Start(i);
    }
  }
  void Start(int i) {
    auto d = std::make_unique<testutil::DaemonProcess>(configs_[i]);
    EXPECT_FALSE(d->frontend().empty()) << "node " << i << " did not start";
    std::lock_guard lock(mu_);
    endpoints_[i] = d->frontend();
    daemons_[i] = std::move(d);
  }
  void Kill9(int i) {
    std::unique_ptr<testutil::DaemonProcess> d;
    {
      std::lock_guard lock(mu_);
      endpoints_[i].clear();
      d = std::move(daemons_[i]);
    }
    d->Kill(SIGKILL);
  }
  /// The endpoint of node i, or of the next live node ("" when none).
  std::string Endpoint(int i) {
    std::lock_guard lock(mu_);
    for (int k = 0; k < kNodes; ++k)
      if (!endpoints_[(i + k) % kNodes].empty()) return endpoints_[(i + k) % kNodes];
    return "";
  }

 private:
  std::array<std::string, kNodes> configs_;
  std::mutex mu_;
  std::array<std::string, kNodes> endpoints_;
  std::array<std::unique_ptr<testutil::DaemonProcess>, kNodes> daemons_;
};

// Uploads `archive` as robot `robot` through node `node` (a failing node: the next one, as a
// robot that reaches another node) and waits for its job; returns the job document.
json UploadAndWait(Cluster& cluster, int node, int robot, const std::string& map,
                   const std::string& archive) {
  int64_t job_id = 0;
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  for (int attempt = 0; job_id == 0 && Clock::now() < deadline; ++attempt) {
    auto c = Connect(cluster.Endpoint(node + attempt), robot);
    if (!c) continue;
    auto up = testutil::Upload(*c, map, archive, kChunk);
    if (up.ok()) job_id = up->job_id;
  }
  EXPECT_NE(job_id, 0) << "upload to map " << map << " never succeeded";
  json last;
  for (int attempt = 0; Clock::now() < deadline; ++attempt) {
    auto c = Connect(cluster.Endpoint(node + attempt), robot);
    if (!c) continue;
    auto j = testutil::WaitJob(*c, job_id, 30000);
    if (!j.ok()) continue;  // that node died meanwhile: ask another
    last = *j;
    const std::string state = last.value("state", "");
    if (state == "succeeded" || state == "failed" || state == "cancelled") break;
  }
  return last;
}

TEST(MultiNode, ThreeNodesFiveRobotsTwentySessionsAndAKill9) {
  if (!testing::HavePostgresBinaries())
    GTEST_SKIP() << "PostgreSQL is not installed: install the `postgresql` package";
  std::string why;
  testing::PgTestServer* pg = testing::SharedPgServer(&why);
  ASSERT_NE(pg, nullptr) << why;
  const std::string conninfo = pg->FreshDatabase(&why);
  ASSERT_FALSE(conninfo.empty()) << why;
  testing::TempDir tmp;
  std::vector<std::string> archives;
  for (int i = 0; i < kSessions; ++i) {
    auto dir = testutil::MakeSessionDir(tmp.path() + "/sessions", Numbered("s", i), 2, 400 + 10 * i,
                                        static_cast<uint32_t>(1000 + i));
    archives.push_back(proto::PackSessionDirectory(dir).value());
    ASSERT_GT(archives.back().size(), 3 * kChunk);
  }
  auto map_of = [](int i) { return std::string(kMaps[i % 2]); };
  auto robot_of = [](int i) { return i % kRobots; };

  Cluster cluster(tmp.path(), conninfo);
  {
    auto c = Connect(cluster.Endpoint(0), 0);
    ASSERT_TRUE(c);
    for (const char* m : kMaps)
      ASSERT_TRUE(c->Call("create_map", {{"name", m}, {"tile_size_m", 10.0}}).ok());
  }
  std::array<json, kSessions> jobs;
  // Map b: its sessions in order, through nodes 1, 2, 0, ... (and whichever is alive).
  std::thread map_b([&] {
    for (int i = 1; i < kSessions; i += 2)
      jobs[i] = UploadAndWait(cluster, i % kNodes, robot_of(i), map_of(i), archives[i]);
  });
  // Map a, with the kill: session 6's job runs on some node K; robot 8 starts uploading session
  // 8 to K; K is killed -9; the job is taken over by another node when its lease expires; K
  // restarts and robot 8 resumes its upload there.
  int killed = -1;
  int64_t killed_job = 0;
  bool resumed_partial = false;
  for (int i = 0; i < kSessions; i += 2) {
    if (i == 6) {
      auto c = Connect(cluster.Endpoint(0), robot_of(i));
      ASSERT_TRUE(c);
      auto up = testutil::Upload(*c, map_of(i), archives[i], kChunk);
      ASSERT_TRUE(up.ok()) << up.status().ToString();
      killed_job = up->job_id;
      // Which node runs it, once it is in the middle of its stages.
      std::string owner;
      const auto deadline = Clock::now() + std::chrono::seconds(30);
      while (owner.empty() && Clock::now() < deadline) {
        const std::string row =
            pg->Query(conninfo,
                      Numbered("SELECT owner FROM jobs WHERE id = ", static_cast<int>(killed_job)) +
                          " AND state = 'running' AND stage = 'persistence'",
                      &why);
        if (!row.empty())
          owner = row;
        else
          std::this_thread::sleep_for(std::chrono::milliseconds(20));  // polling the job
      }
      ASSERT_EQ(owner.rfind("node-", 0), 0u)
          << "job " << killed_job << " never ran mid-stage: " << why;
      killed = std::stoi(owner.substr(5));
      // Robot 8 is in the middle of its upload to K.
      auto ck = Connect(cluster.Endpoint(killed), robot_of(8));
      ASSERT_TRUE(ck);
      auto partial = testutil::Upload(*ck, map_of(8), archives[8], kChunk, /*stop_after_chunks=*/2);
      ASSERT_TRUE(partial.ok()) << partial.status().ToString();
      cluster.Kill9(killed);
      // The job completes elsewhere (lease expiry), exactly once.
      auto other = Connect(cluster.Endpoint(killed + 1), robot_of(i));
      auto j = testutil::WaitJob(*other, killed_job, 30000);
      ASSERT_TRUE(j.ok()) << j.status().ToString();
      jobs[i] = *j;
      EXPECT_EQ((*j)["state"], "succeeded") << j->dump();
      EXPECT_EQ((*j)["attempts"], 2) << j->dump();
      cluster.Start(killed);
      // Robot 8 resumes on the restarted node: only the rest is missing.
      auto cr = Connect(cluster.Endpoint(killed), robot_of(8));
      ASSERT_TRUE(cr);
      auto begin = cr->Call("upload_begin", {{"map", map_of(8)},
                                             {"session", {{"robot", "test"}}},
                                             {"total_bytes", archives[8].size()},
                                             {"checksum", proto::Fnv1a64Hex(archives[8])},
                                             {"format", std::string(proto::kArchiveFormat)}});
      ASSERT_TRUE(begin.ok()) << begin.status().ToString();
      uint64_t missing = 0;
      for (const auto& m : begin->result["missing"]) missing += m[1].get<uint64_t>();
      resumed_partial = missing == archives[8].size() - 2 * kChunk;
      continue;
    }
    const int node = i == 8 && killed >= 0 ? killed : i % kNodes;
    jobs[i] = UploadAndWait(cluster, node, robot_of(i), map_of(i), archives[i]);
  }
  map_b.join();
  EXPECT_TRUE(resumed_partial) << "the upload interrupted by the kill did not resume";

  // Every upload: one job, succeeded, exactly one version.
  storage::StoreOptions so;
  so.postgres_conninfo = conninfo;
  so.postgres.node_id = "checker";
  auto shared = storage::MapStore::Open(tmp.path() + "/shared", so);
  ASSERT_TRUE(shared.ok()) << shared.status().ToString();
  std::map<int64_t, int> versions_of_job;
  for (const char* m : kMaps) {
    auto vs = (*shared)->ListVersions(m);
    ASSERT_TRUE(vs.ok()) << vs.status().ToString();
    for (const auto& v : *vs) versions_of_job[v.job_id]++;
  }
  for (int i = 0; i < kSessions; ++i) {
    EXPECT_EQ(jobs[i].value("state", ""), "succeeded") << "session " << i << ": " << jobs[i].dump();
    const int64_t id = jobs[i].value("job_id", int64_t{0});
    EXPECT_EQ(versions_of_job[id], 1) << "session " << i << " (job " << id << ")";
  }
  EXPECT_EQ(versions_of_job.size(), static_cast<size_t>(kSessions));
  auto fsck = (*shared)->Fsck();
  ASSERT_TRUE(fsck.ok()) << fsck.status().ToString();
  EXPECT_TRUE(fsck->ok()) << fsck->errors.front();
  // And as an operator runs it, with the CLI on the shared store.
  const auto cli =
      testing::RunMapkeep("--store " + tmp.path() + "/shared --postgres '" + conninfo + "' fsck");
  EXPECT_EQ(cli.code, 0) << cli.out;
  EXPECT_EQ(cli.out.rfind("clean", 0), 0u) << cli.out;
  const std::string lease_expiries = pg->Query(
      conninfo, "SELECT COALESCE((SELECT value FROM counters WHERE name = 'lease_expiries'), 0)",
      &why);
  EXPECT_EQ(lease_expiries, "1") << why;
  {
    // What an operator's monitoring sees on any node (deploy/MULTINODE.md).
    auto c = Connect(cluster.Endpoint(2), 0);
    ASSERT_TRUE(c);
    auto st = c->Call("stats", json::object());
    ASSERT_TRUE(st.ok()) << st.status().ToString();
    EXPECT_EQ(st->result["store"]["counters"]["lease_expiries"], 1) << st->result.dump();
    EXPECT_EQ(st->result["queue_depth"], 0) << st->result.dump();
    EXPECT_EQ(st->result["jobs"]["succeeded"], kSessions) << st->result.dump();
    EXPECT_EQ(st->result["commit_redos"], 0) << "uploads per map were sequential: no conflicts";
  }

  // The same uploads, in the same order per map, on a single node with the SQLite store.
  const std::string ref_dir = tmp.path() + "/single";
  std::ofstream(ref_dir + ".json") << NodeConfig(ref_dir, "store", /*stage_ms=*/0).dump(2);
  {
    testutil::DaemonProcess single(ref_dir + ".json");
    ASSERT_FALSE(single.frontend().empty());
    auto c = Connect(single.frontend(), 0);
    for (const char* m : kMaps)
      ASSERT_TRUE(c->Call("create_map", {{"name", m}, {"tile_size_m", 10.0}}).ok());
    for (int i = 0; i < kSessions; ++i) {
      auto rc = Connect(single.frontend(), robot_of(i));
      auto up = testutil::Upload(*rc, map_of(i), archives[i], kChunk);
      ASSERT_TRUE(up.ok()) << up.status().ToString();
      auto j = testutil::WaitJob(*rc, up->job_id, 30000);
      ASSERT_TRUE(j.ok());
      ASSERT_EQ((*j)["state"], "succeeded") << j->dump();
    }
    single.Kill(SIGTERM);
  }
  auto ref = storage::MapStore::Open(ref_dir);
  ASSERT_TRUE(ref.ok()) << ref.status().ToString();
  for (const char* m : kMaps) {
    const auto want = History(**ref, m);
    const auto got = History(**shared, m);
    ASSERT_EQ(want.size(), static_cast<size_t>(kSessions / 2)) << m;
    ASSERT_EQ(got.size(), want.size()) << m;
    for (size_t v = 0; v < want.size(); ++v) {
      EXPECT_TRUE(got[v] == want[v])
          << "map " << m << " version " << want[v].version << ": author " << got[v].author << " vs "
          << want[v].author << ", points " << got[v].num_points << " vs " << want[v].num_points;
    }
  }
}

}  // namespace
}  // namespace mapkeep::daemon
