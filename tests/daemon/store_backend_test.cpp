// mapkeepd over the real map store (StoreBackend): uploads become versions; versions, show,
// history, diff, streamed export and rollback answer with the store's documents; the job
// queue is the store's jobs table.
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <spdlog/sinks/null_sink.h>
#include <spdlog/spdlog.h>

#include "daemon/backend_factory.h"
#include "daemon/server.h"
#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "tests/common/test_support.h"
#include "tests/daemon/daemon_test_util.h"

namespace mapkeep::daemon {
namespace {

using nlohmann::json;

TEST(StoreBackend, UploadsBecomeVersionsAndEveryVerbWorksRemotely) {
  testing::TempDir tmp;
  ServerConfig config;
  config.store = tmp.path() + "/store";
  config.frontend_endpoint = "tcp://127.0.0.1:0";
  config.events_endpoint = "tcp://127.0.0.1:0";
  config.workers = 2;
  config.limits.min_free_disk_bytes = 0;
  config.pipeline = {{"runner", "as_is"}};
  auto backend = OpenStoreBackend(config.store, config.pipeline);
  ASSERT_TRUE(backend.ok()) << backend.status().ToString();
  auto runner = MakeRunner(config.pipeline);
  ASSERT_TRUE(runner.ok());
  auto log = std::make_shared<spdlog::logger>("t", std::make_shared<spdlog::sinks::null_sink_mt>());
  auto server = Server::Start(config, backend->get(), *runner, log);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  proto::ClientOptions o;
  o.endpoint = (*server)->frontend_endpoint();
  auto c = std::move(proto::Client::Connect(o).value());
  auto cm = c->Call("create_map", {{"name", "site"}, {"tile_size_m", 10.0}, {"metadata", json::object()}});
  ASSERT_TRUE(cm.ok()) << cm.status().ToString();
  std::vector<int64_t> jobs;
  for (int i = 0; i < 2; ++i) {
    std::string dir = testutil::MakeSessionDir(tmp.path(), "s" + std::to_string(i), 2, 400, 50 + static_cast<uint32_t>(i));
    auto up = testutil::Upload(*c, "site", proto::PackSessionDirectory(dir).value(), 64 * 1024);
    ASSERT_TRUE(up.ok()) << up.status().ToString();
    auto j = testutil::WaitJob(*c, up->job_id, 30000);
    ASSERT_TRUE(j.ok());
    ASSERT_EQ((*j)["state"], "succeeded") << j->dump();
    EXPECT_EQ((*j)["version"], i + 1);
    jobs.push_back(up->job_id);
  }
  auto versions = c->Call("list_versions", {{"map", "site"}});
  ASSERT_TRUE(versions.ok()) << versions.status().ToString();
  EXPECT_EQ(versions->result["versions"].size(), 2u) << versions->result.dump();
  auto show = c->Call("show_version", {{"map", "site"}});
  ASSERT_TRUE(show.ok()) << show.status().ToString();
  EXPECT_EQ(show->result["version"], 2) << show->result.dump();
  auto hist = c->Call("history", {{"map", "site"}});
  ASSERT_TRUE(hist.ok()) << hist.status().ToString();
  auto diff = c->Call("diff", {{"map", "site"}, {"a", 1}, {"b", 2}, {"points", true}});
  ASSERT_TRUE(diff.ok()) << diff.status().ToString();
  EXPECT_TRUE(diff->result.contains("added_export"));
  // Streamed export of version 1: fetched in chunks, checksum verified, 800 points.
  auto ex = c->Call("export", {{"map", "site"}, {"version", 1}, {"format", "ply"}});
  ASSERT_TRUE(ex.ok()) << ex.status().ToString();
  uint64_t total = ex->result["total_bytes"];
  std::string bytes;
  while (bytes.size() < total) {
    auto ch = c->Call("export_chunk", {{"export_id", ex->result["export_id"]}, {"offset", bytes.size()}, {"length", 1000}});
    ASSERT_TRUE(ch.ok()) << ch.status().ToString();
    ASSERT_EQ(ch->payload.size(), 1u);
    ASSERT_FALSE(ch->payload[0].empty());
    bytes += ch->payload[0];
  }
  EXPECT_EQ(proto::Fnv1a64Hex(bytes), ex->result["checksum"]);
  EXPECT_EQ(ex->result["document"]["points"], 800);
  auto rb = c->Call("rollback", {{"map", "site"}, {"to_version", 1}, {"message", "undo"}, {"author", "op"}});
  ASSERT_TRUE(rb.ok()) << rb.status().ToString();
  EXPECT_EQ(rb->result["version"], 3) << rb->result.dump();
  ASSERT_TRUE(c->Call("tag", {{"map", "site"}, {"version", 1}, {"label", "good"}}).ok());
  auto lj = c->Call("list_jobs", {{"map", "site"}});
  ASSERT_TRUE(lj.ok());
  EXPECT_EQ(lj->result["jobs"].size(), 2u);
  auto stats = c->Call("stats");
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->result["store"]["backend"], "store");
}

}  // namespace
}  // namespace mapkeep::daemon
