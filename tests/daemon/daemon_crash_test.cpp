// kill -9 of the real mapkeepd binary in the middle of a job and in the middle of an upload:
// after a restart the job completes exactly once (no duplicate version), the upload resumes,
// and the store is consistent.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <thread>

#include <gtest/gtest.h>

#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "storage/map_store.h"
#include "tests/common/test_support.h"
#include "tests/daemon/daemon_process.h"
#include "tests/daemon/daemon_test_util.h"

namespace mapkeep::daemon {
namespace {

using nlohmann::json;

using Daemon = testutil::DaemonProcess;

// The store after the kills: fsck clean (versions a gap-free line, every blob intact) and no job
// committed twice.
std::vector<std::string> StoreProblems(const std::string& dir) {
  auto store = storage::MapStore::Open(dir);
  if (!store.ok()) return {store.status().ToString()};
  auto fsck = (*store)->Fsck();
  if (!fsck.ok()) return {fsck.status().ToString()};
  std::vector<std::string> problems = fsck->errors;
  auto maps = (*store)->ListMaps();
  if (!maps.ok()) return {maps.status().ToString()};
  for (const auto& m : *maps) {
    std::map<int64_t, int> by_job;
    auto versions = (*store)->ListVersions(m.name);
    if (!versions.ok()) return {versions.status().ToString()};
    for (const auto& v : *versions) {
      if (v.job_id != 0 && ++by_job[v.job_id] == 2)
        problems.push_back(m.name + ": job " + std::to_string(v.job_id) + " committed twice");
    }
  }
  return problems;
}

struct CrashSetup {
  testing::TempDir tmp;
  std::string store, config;
  CrashSetup(int stage_ms, uint64_t chunk_bytes, uint64_t upload_sync_bytes = 0) {
    store = tmp.path() + "/store";
    config = tmp.path() + "/mapkeepd.json";
    json c = {{"store", store},
              {"backend", "store"},
              {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
              {"workers", 2},
              {"limits", {{"chunk_bytes", chunk_bytes}, {"min_free_disk_bytes", 0}, {"upload_sync_bytes", upload_sync_bytes}}},
              {"pipeline", {{"runner", "slow"}, {"stage_ms", stage_ms}}},  // tests/daemon/slow_runner.h
              {"log", {{"file", tmp.path() + "/mapkeepd.log"}, {"level", "warn"}}}};
    std::ofstream(config) << c.dump(2);
  }
  std::unique_ptr<proto::Client> Connect(const Daemon& d) {
    proto::ClientOptions o;
    o.endpoint = d.frontend();
    o.client_id = "crash-test";
    o.timeout_ms = 3000;
    return std::move(proto::Client::Connect(o).value());
  }
};

TEST(DaemonCrash, KillDuringJobCompletesExactlyOnce) {
  CrashSetup s(/*stage_ms=*/200, 64 * 1024);
  int64_t job_id = 0;
  std::string arch = proto::PackSessionDirectory(testutil::MakeSessionDir(s.tmp.path(), "sess", 2, 1000, 1)).value();
  {
    Daemon d(s.config);
    ASSERT_FALSE(d.frontend().empty());
    auto c = s.Connect(d);
    ASSERT_TRUE(c->Call("create_map", {{"name", "site"}}).ok());
    auto up = testutil::Upload(*c, "site", arch, 64 * 1024);
    ASSERT_TRUE(up.ok()) << up.status().ToString();
    job_id = up->job_id;
    // Wait until the job is in the middle of its stages.
    bool mid = false;
    for (int i = 0; i < 300 && !mid; ++i) {
      auto st = c->Call("job_status", {{"job_id", job_id}});
      mid = st.ok() && st->result["state"] == "running" && st->result["stage"] == "persistence";
      if (!mid) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    ASSERT_TRUE(mid);
    c.reset();
    d.Kill(SIGKILL);
  }
  {
    Daemon d(s.config);
    auto c = s.Connect(d);
    auto j = testutil::WaitJob(*c, job_id, 30000);
    ASSERT_TRUE(j.ok());
    EXPECT_EQ((*j)["state"], "succeeded") << j->dump();
    EXPECT_EQ((*j)["attempts"], 2);
    // The same upload again: the committed job, not a new one.
    auto again = testutil::Upload(*c, "site", arch, 64 * 1024);
    ASSERT_TRUE(again.ok());
    EXPECT_EQ(again->job_id, job_id);
    EXPECT_EQ(c->Call("list_versions", {{"map", "site"}})->result["versions"].size(), 1u);
    c.reset();
    d.Kill(SIGTERM);
    EXPECT_TRUE(WIFEXITED(d.exit_status()) && WEXITSTATUS(d.exit_status()) == 0) << d.exit_status();
  }
  auto problems = StoreProblems(s.store);
  EXPECT_TRUE(problems.empty()) << problems.front();
}

TEST(DaemonCrash, KillAtRandomMomentsNeverDuplicatesAVersion) {
  // Jobs are short (commit happens soon after the start): kills land before, during and after
  // the commit of different jobs.
  CrashSetup s(/*stage_ms=*/40, 64 * 1024);
  std::vector<int64_t> jobs;
  std::vector<std::string> archives;
  for (int i = 0; i < 4; ++i)
    archives.push_back(proto::PackSessionDirectory(
        testutil::MakeSessionDir(s.tmp.path(), "sess" + std::to_string(i), 1, 800, 10 + static_cast<uint32_t>(i))).value());
  for (int round = 0; round < 4; ++round) {
    Daemon d(s.config);
    ASSERT_FALSE(d.frontend().empty());
    auto c = s.Connect(d);
    if (round == 0) {
      ASSERT_TRUE(c->Call("create_map", {{"name", "site"}}).ok());
    }
    auto up = testutil::Upload(*c, "site", archives[static_cast<size_t>(round)], 64 * 1024);
    ASSERT_TRUE(up.ok()) << up.status().ToString();
    jobs.push_back(up->job_id);
    std::this_thread::sleep_for(std::chrono::milliseconds(60 + 70 * round));  // the moment of the kill
    c.reset();
    d.Kill(SIGKILL);
  }
  Daemon d(s.config);
  auto c = s.Connect(d);
  for (int64_t id : jobs) {
    auto j = testutil::WaitJob(*c, id, 30000);
    ASSERT_TRUE(j.ok());
    EXPECT_EQ((*j)["state"], "succeeded") << j->dump();
  }
  auto versions = c->Call("list_versions", {{"map", "site"}});
  ASSERT_TRUE(versions.ok());
  EXPECT_EQ(versions->result["versions"].size(), jobs.size());
  c.reset();
  d.Kill(SIGKILL);
  auto problems = StoreProblems(s.store);
  EXPECT_TRUE(problems.empty()) << problems.front();
}

// Creates map "site", sends the first 10 chunks of `arch` to a fresh daemon and kills it -9.
// Returns the upload id ("" on failure).
std::string UploadTenChunksThenKill(CrashSetup& s, const std::string& arch, uint64_t chunk) {
  Daemon d(s.config);
  auto c = s.Connect(d);
  if (!c->Call("create_map", {{"name", "site"}}).ok()) return "";
  auto part = testutil::Upload(*c, "site", arch, chunk, /*stop_after_chunks=*/10);
  c.reset();
  d.Kill(SIGKILL);
  return part.ok() ? part->upload_id : "";
}

TEST(DaemonCrash, KillDuringUploadResumes) {
  const uint64_t chunk = 8 * 1024;
  CrashSetup s(/*stage_ms=*/10, chunk);
  std::string arch = proto::PackSessionDirectory(testutil::MakeSessionDir(s.tmp.path(), "sess", 4, 4000, 7)).value();
  ASSERT_GT(arch.size(), 20 * chunk);
  const std::string upload_id = UploadTenChunksThenKill(s, arch, chunk);
  ASSERT_FALSE(upload_id.empty());
  Daemon d(s.config);
  auto c = s.Connect(d);
  json begin = {{"map", "site"}, {"total_bytes", arch.size()}, {"checksum", proto::Fnv1a64Hex(arch)},
                {"format", std::string(proto::kArchiveFormat)}};
  auto r = c->Call("upload_begin", begin);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->result["upload_id"], upload_id);
  EXPECT_EQ(r->result["received_bytes"], 10 * chunk);  // every acknowledged chunk survived
  auto done = testutil::Upload(*c, "site", arch, chunk);
  ASSERT_TRUE(done.ok()) << done.status().ToString();
  auto j = testutil::WaitJob(*c, done->job_id, 20000);
  EXPECT_EQ((*j)["state"], "succeeded");
}

// Chunks acknowledged but not yet synced (upload_sync_bytes) are lost by a kill -9; a client
// that goes on sending the rest finds the upload incomplete at commit and begins again (found
// by the soak test, where uploads failed with "incomplete").
TEST(DaemonCrash, UnsyncedChunksLostByAKillAreSentAgain) {
  const uint64_t chunk = 8 * 1024;
  CrashSetup s(/*stage_ms=*/10, chunk, /*upload_sync_bytes=*/1 << 20);
  std::string arch = proto::PackSessionDirectory(testutil::MakeSessionDir(s.tmp.path(), "sess", 4, 4000, 9)).value();
  ASSERT_GT(arch.size(), 20 * chunk);
  const std::string upload_id = UploadTenChunksThenKill(s, arch, chunk);
  ASSERT_FALSE(upload_id.empty());
  Daemon d(s.config);
  auto c = s.Connect(d);
  // The old client goes on where it was: chunks 10.. then commit.
  for (uint64_t at = 10 * chunk; at < arch.size(); at += chunk) {
    std::string bytes = arch.substr(at, chunk);
    ASSERT_TRUE(c->Call("upload_chunk", {{"upload_id", upload_id}, {"offset", at}, {"checksum", proto::Fnv1a64Hex(bytes)}},
                        {bytes}).ok());
  }
  auto raw = c->Call("upload_commit", {{"upload_id", upload_id}});
  ASSERT_FALSE(raw.ok());
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kFailedPrecondition);
  EXPECT_NE(raw.status().message().find("incomplete"), std::string::npos) << raw.status().ToString();
  // The client's upload (as the CLI's) begins again and sends only the lost range.
  auto done = testutil::Upload(*c, "site", arch, chunk);
  ASSERT_TRUE(done.ok()) << done.status().ToString();
  EXPECT_EQ(done->upload_id, upload_id);
  auto j = testutil::WaitJob(*c, done->job_id, 20000);
  ASSERT_TRUE(j.ok());
  EXPECT_EQ((*j)["state"], "succeeded");
  c.reset();
  d.Kill(SIGTERM);
  auto problems = StoreProblems(s.store);
  EXPECT_TRUE(problems.empty()) << problems.front();
}

}  // namespace
}  // namespace mapkeep::daemon
