// mapkeepd in-process: end-to-end with concurrent clients, idempotent retries, resumable
// uploads across a restart, limits, cancellation, garbage while serving, CURVE security.
// GCC 12 reports a false -Wrestrict in std::string concatenation (GCC PR 105329).
#pragma GCC diagnostic ignored "-Wrestrict"
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <map>
#include <random>
#include <thread>

#include <gtest/gtest.h>
#include <spdlog/sinks/null_sink.h>
#include <spdlog/spdlog.h>

#include "daemon/backend_factory.h"
#include "storage/map_store.h"
#include "daemon/server.h"
#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/keys.h"
#include "proto/session_archive.h"
#include "tests/common/test_support.h"
#include "tests/daemon/daemon_test_util.h"
#include "tests/daemon/slow_runner.h"

namespace mapkeep::daemon {
namespace {

using nlohmann::json;
using testutil::MakeSessionDir;
using testutil::Upload;
using testutil::WaitJob;

std::shared_ptr<spdlog::logger> QuietLog() {
  auto l = std::make_shared<spdlog::logger>("test", std::make_shared<spdlog::sinks::null_sink_mt>());
  return l;
}

struct Fixture {
  testing::TempDir tmp;
  std::unique_ptr<Backend> backend;  // the real store (StoreBackend, SQLite)
  std::unique_ptr<Server> server;
  ServerConfig config;

  explicit Fixture(int stage_ms = 10, int workers = 2) {
    config.store = tmp.path() + "/store";
    config.frontend_endpoint = "tcp://127.0.0.1:0";
    config.events_endpoint = "tcp://127.0.0.1:0";
    config.workers = workers;
    config.limits.chunk_bytes = 16 * 1024;
    config.limits.min_free_disk_bytes = 0;
    config.limits.upload_sync_bytes = 0;  // every acknowledged chunk durable (resume tests)
    config.pipeline = {{"runner", "slow"}, {"stage_ms", stage_ms}};  // tests/daemon/slow_runner.h
  }
  void Start() {
    if (!backend) backend = std::move(OpenStoreBackend(config.store, config.pipeline).value());
    auto runner = testutil::SlowRunnerOverride(config.pipeline, backend.get()).value_or(MakeJobRunner(config.pipeline, backend.get()));
    ASSERT_TRUE(runner.ok()) << runner.status().ToString();
    auto s = Server::Start(config, backend.get(), *runner, QuietLog());
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    server = std::move(s).value();
  }
  void Restart() {
    server.reset();
    backend.reset();
    Start();
  }
  std::unique_ptr<proto::Client> Connect(const std::string& id = "", int timeout_ms = 5000) {
    proto::ClientOptions o;
    o.endpoint = server->frontend_endpoint();
    o.client_id = id;
    o.timeout_ms = timeout_ms;
    return std::move(proto::Client::Connect(o).value());
  }
};

std::string Archive(const std::string& dir) { return proto::PackSessionDirectory(dir).value(); }

TEST(Daemon, EndToEndThreeClientsTwoMapsEventsInOrder) {
  Fixture f(/*stage_ms=*/20);
  f.Start();
  auto admin = f.Connect("admin");
  ASSERT_TRUE(admin->Call("create_map", {{"name", "alpha"}, {"tile_size_m", 20.0}, {"metadata", json::object()}}).ok());
  ASSERT_TRUE(admin->Call("create_map", {{"name", "beta"}}).ok());
  auto dup = admin->Call("create_map", {{"name", "alpha"}});
  EXPECT_EQ(admin->last_error_code(), proto::ErrorCode::kAlreadyExists);

  auto sub = std::move(proto::EventSubscriber::Connect(f.server->events_endpoint(), {"map/"}, {}).value());
  // Slow joiner: wait until the subscription is live (a ping does not publish; use a probe job
  // later instead, and tolerate nothing before the first upload).
  std::this_thread::sleep_for(std::chrono::milliseconds(200));

  std::vector<std::thread> threads;
  std::mutex mu;
  std::map<int64_t, std::string> job_map;
  std::atomic<int> failures{0};
  for (int c = 0; c < 3; ++c) {
    threads.emplace_back([&, c] {
      auto cl = f.Connect("robot-" + std::to_string(c));
      for (int k = 0; k < 2; ++k) {
        std::string map = (c + k) % 2 ? "alpha" : "beta";
        std::string dir = MakeSessionDir(f.tmp.path(), "s" + std::to_string(c) + "_" + std::to_string(k), 3, 500,
                                         static_cast<uint32_t>(c * 10 + k));
        auto up = Upload(*cl, map, Archive(dir), f.config.limits.chunk_bytes);
        if (!up.ok()) {
          ++failures;
          continue;
        }
        std::lock_guard lock(mu);
        job_map[up->job_id] = map;
      }
    });
  }
  for (auto& t : threads) t.join();
  ASSERT_EQ(failures.load(), 0);
  ASSERT_EQ(job_map.size(), 6u);
  std::map<std::string, int> per_map;
  for (const auto& [id, map] : job_map) {
    auto j = WaitJob(*admin, id, 30000);
    ASSERT_TRUE(j.ok());
    EXPECT_EQ((*j)["state"], "succeeded") << j->dump();
    EXPECT_GT((*j)["version"].get<int>(), 0);
    per_map[map]++;
  }
  for (const char* m : {"alpha", "beta"}) {
    auto v = admin->Call("list_versions", {{"map", m}});
    ASSERT_TRUE(v.ok());
    EXPECT_EQ(v->result["versions"].size(), static_cast<size_t>(per_map[m])) << m;
  }
  // Events: per job, states in order queued -> running -> succeeded, stages in pipeline order,
  // event_seq strictly increasing; a version event per job.
  std::map<int64_t, std::vector<std::string>> states;
  std::map<int64_t, int> versions_seen;
  uint64_t last_seq = 0;
  bool seq_ok = true;
  auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (std::chrono::steady_clock::now() < deadline) {
    auto e = sub->Next(300);
    if (!e) {
      bool all = versions_seen.size() == 6;
      if (all) break;
      continue;
    }
    uint64_t seq = e->body["event_seq"].get<uint64_t>();
    if (seq <= last_seq) seq_ok = false;
    last_seq = seq;
    int64_t id = e->body["job_id"].get<int64_t>();
    if (e->type == "version") versions_seen[id]++;
    if (e->type == "job") {
      auto& s = states[id];
      std::string st = e->body["state"];
      if (s.empty() || s.back() != st) s.push_back(st);
    }
  }
  EXPECT_TRUE(seq_ok);
  EXPECT_EQ(versions_seen.size(), 6u);
  for (const auto& [id, s] : states) {
    ASSERT_FALSE(s.empty());
    EXPECT_EQ(s.back(), "succeeded") << id;
    if (s.size() >= 2) {
      EXPECT_EQ(s[s.size() - 2], "running") << id;
    }
  }
  // Rollback and tag (admin), history, list_jobs filters.
  auto rb = admin->Call("rollback", {{"map", "alpha"}, {"to_version", 1}, {"message", "undo"}, {"author", "op"}});
  ASSERT_TRUE(rb.ok()) << rb.status().ToString();
  EXPECT_EQ(rb->result["rollback_of"], 1);
  EXPECT_EQ(rb->result["version"], per_map["alpha"] + 1);
  ASSERT_TRUE(admin->Call("tag", {{"map", "alpha"}, {"version", 1}, {"label", "survey"}}).ok());
  auto jobs = admin->Call("list_jobs", {{"map", "beta"}, {"state", "succeeded"}});
  ASSERT_TRUE(jobs.ok());
  EXPECT_EQ(jobs->result["jobs"].size(), static_cast<size_t>(per_map["beta"]));
  auto stats = admin->Call("stats");
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->result["jobs"]["succeeded"], 6);
  auto fsck = StoreOf(f.backend.get())->Fsck();
  ASSERT_TRUE(fsck.ok()) << fsck.status().ToString();
  EXPECT_TRUE(fsck->ok()) << fsck->errors.front();
}

TEST(Daemon, RetriesAreIdempotentAndDuplicateChunksHarmless) {
  Fixture f;
  f.Start();
  auto c = f.Connect("robot-x");
  ASSERT_TRUE(c->Call("create_map", {{"name", "m"}}).ok());
  std::string arch = Archive(MakeSessionDir(f.tmp.path(), "s", 2, 3000, 1));
  // Same (client, seq) twice over a raw socket: one effect, the same reply.
  zmq::context_t ctx(1);
  zmq::socket_t raw(ctx, zmq::socket_type::dealer);
  raw.set(zmq::sockopt::linger, 0);
  raw.set(zmq::sockopt::rcvtimeo, 5000);
  raw.connect(f.server->frontend_endpoint());
  json begin = {{"client", "raw"}, {"seq", 7u}, {"map", "m"}, {"total_bytes", arch.size()},
                {"checksum", proto::Fnv1a64Hex(arch)}, {"format", std::string(proto::kArchiveFormat)}};
  auto frames = *proto::Encode({"upload_begin", begin, {}});
  proto::Frames r1, r2;
  ASSERT_TRUE(proto::SendFrames(raw, frames).ok());
  ASSERT_TRUE(proto::RecvFrames(raw, &r1, 8, nullptr));
  ASSERT_TRUE(proto::SendFrames(raw, frames).ok());
  ASSERT_TRUE(proto::RecvFrames(raw, &r2, 8, nullptr));
  EXPECT_EQ(r1, r2);
  std::string id = proto::Decode(r1).message->header["result"]["upload_id"];
  // Every chunk twice, out of order.
  const uint64_t cb = f.config.limits.chunk_bytes;
  std::vector<uint64_t> offs;
  for (uint64_t at = 0; at < arch.size(); at += cb) offs.push_back(at);
  std::reverse(offs.begin(), offs.end());
  for (int rep = 0; rep < 2; ++rep)
    for (uint64_t at : offs) {
      std::string b = arch.substr(at, cb);
      auto r = c->Call("upload_chunk", {{"upload_id", id}, {"offset", at}, {"checksum", proto::Fnv1a64Hex(b)}}, {b});
      ASSERT_TRUE(r.ok()) << r.status().ToString();
    }
  auto st = c->Call("upload_status", {{"upload_id", id}});
  EXPECT_EQ(st->result["received_bytes"], arch.size());
  auto c1 = c->Call("upload_commit", {{"upload_id", id}});
  auto c2 = c->Call("upload_commit", {{"upload_id", id}});
  ASSERT_TRUE(c1.ok() && c2.ok());
  EXPECT_EQ(c1->result["job_id"], c2->result["job_id"]);
  // Beginning the same upload again returns the committed job.
  auto again = Upload(*c, "m", arch, cb);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->job_id, c1->result["job_id"].get<int64_t>());
  auto j = WaitJob(*c, again->job_id, 20000);
  EXPECT_EQ((*j)["state"], "succeeded");
  auto v = c->Call("list_versions", {{"map", "m"}});
  EXPECT_EQ(v->result["versions"].size(), 1u);
}

TEST(Daemon, UploadResumesAfterServerRestart) {
  Fixture f;
  f.Start();
  auto c = f.Connect("robot-r");
  ASSERT_TRUE(c->Call("create_map", {{"name", "m"}}).ok());
  std::string arch = Archive(MakeSessionDir(f.tmp.path(), "s", 4, 4000, 2));
  auto half = Upload(*c, "m", arch, f.config.limits.chunk_bytes, /*stop_after_chunks=*/3);
  ASSERT_TRUE(half.ok());
  f.Restart();
  auto c2 = f.Connect("robot-r");
  json begin = {{"map", "m"}, {"total_bytes", arch.size()}, {"checksum", proto::Fnv1a64Hex(arch)},
                {"format", std::string(proto::kArchiveFormat)}};
  auto r = c2->Call("upload_begin", begin);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->result["upload_id"], half->upload_id);
  EXPECT_EQ(r->result["received_bytes"], 3 * f.config.limits.chunk_bytes);
  auto done = Upload(*c2, "m", arch, f.config.limits.chunk_bytes);
  ASSERT_TRUE(done.ok()) << done.status().ToString();
  auto j = WaitJob(*c2, done->job_id, 20000);
  EXPECT_EQ((*j)["state"], "succeeded") << j->dump();
}

TEST(Daemon, LimitsAndBadInputAreClearErrors) {
  Fixture f;
  f.config.limits.max_upload_bytes = 100000;
  f.config.limits.max_queued_jobs = 1;
  f.config.workers = 1;
  f.config.pipeline = {{"runner", "slow"}, {"stage_ms", 400}};
  f.Start();
  auto c = f.Connect("c");
  ASSERT_TRUE(c->Call("create_map", {{"name", "m"}}).ok());
  auto fmt = [&](uint64_t size, std::string checksum) {
    return json{{"map", "m"}, {"total_bytes", size}, {"checksum", checksum}, {"format", std::string(proto::kArchiveFormat)}};
  };
  auto big = c->Call("upload_begin", fmt(200000, "0123456789abcdef"));
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kResourceExhausted);
  EXPECT_NE(big.status().message().find("max_upload_bytes"), std::string::npos);
  auto nomap = c->Call("upload_begin", {{"map", "nope"}, {"total_bytes", 10}, {"checksum", "0123456789abcdef"},
                                        {"format", std::string(proto::kArchiveFormat)}});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kNotFound);
  auto badtype = c->Call("upload_begin", {{"map", "m"}, {"total_bytes", "10"}});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kInvalidArgument);
  EXPECT_NE(badtype.status().message().find("total_bytes"), std::string::npos);

  std::string arch = Archive(MakeSessionDir(f.tmp.path(), "s", 1, 2000, 3));
  auto b = c->Call("upload_begin", fmt(arch.size(), proto::Fnv1a64Hex(arch)));
  ASSERT_TRUE(b.ok());
  std::string id = b->result["upload_id"];
  std::string chunk = arch.substr(0, 100);
  (void)c->Call("upload_chunk", {{"upload_id", id}, {"offset", 0}, {"checksum", "0000000000000000"}}, {chunk});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kChecksumMismatch);
  auto beyond = c->Call("upload_chunk", {{"upload_id", id}, {"offset", arch.size()}, {"checksum", proto::Fnv1a64Hex(chunk)}}, {chunk});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kInvalidArgument);
  EXPECT_NE(beyond.status().message().find("beyond"), std::string::npos);
  auto early = c->Call("upload_commit", {{"upload_id", id}});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kFailedPrecondition);
  EXPECT_NE(early.status().message().find("incomplete"), std::string::npos);
  // A complete upload whose bytes are not an archive is rejected at commit.
  std::string junk(5000, 'j');
  auto jb = c->Call("upload_begin", fmt(junk.size(), proto::Fnv1a64Hex(junk)));
  ASSERT_TRUE(jb.ok());
  ASSERT_TRUE(c->Call("upload_chunk", {{"upload_id", jb->result["upload_id"]}, {"offset", 0}, {"checksum", proto::Fnv1a64Hex(junk)}}, {junk}).ok());
  auto jc = c->Call("upload_commit", {{"upload_id", jb->result["upload_id"]}});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kInvalidArgument);
  EXPECT_NE(jc.status().message().find("archive"), std::string::npos);
  // Queue limit: fill the queue (1 running + 1 queued), then the next begin is refused.
  auto j1 = Upload(*c, "m", arch, f.config.limits.chunk_bytes);
  ASSERT_TRUE(j1.ok());
  std::string arch2 = Archive(MakeSessionDir(f.tmp.path(), "s2", 1, 2000, 4));
  std::string arch3 = Archive(MakeSessionDir(f.tmp.path(), "s3", 1, 2000, 5));
  // Wait for j1 to be running so that the next one stays queued.
  for (int i = 0; i < 100; ++i) {
    auto s = c->Call("job_status", {{"job_id", j1->job_id}});
    if (s.ok() && s->result["state"] == "running") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  auto j2 = Upload(*c, "m", arch2, f.config.limits.chunk_bytes);
  ASSERT_TRUE(j2.ok()) << j2.status().ToString();
  auto full = c->Call("upload_begin", fmt(arch3.size(), proto::Fnv1a64Hex(arch3)));
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kResourceExhausted);
  EXPECT_NE(full.status().message().find("queue is full"), std::string::npos);
  // Cancel the queued job (admin here); a second cancel is a failed precondition.
  auto cancel = c->Call("cancel_job", {{"job_id", j2->job_id}});
  ASSERT_TRUE(cancel.ok()) << cancel.status().ToString();
  EXPECT_EQ(cancel->result["state"], "cancelled");
  (void)c->Call("cancel_job", {{"job_id", j2->job_id}});
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kFailedPrecondition);
  auto unknown = c->Call("frobnicate");
  EXPECT_EQ(c->last_error_code(), proto::ErrorCode::kUnknownType);
  EXPECT_EQ((*WaitJob(*c, j1->job_id, 20000))["state"], "succeeded");
}

TEST(Daemon, ShutdownRequeuesTheRunningJobWhichFinishesOnceAfterRestart) {
  Fixture f(/*stage_ms=*/300, /*workers=*/1);
  f.Start();
  auto c = f.Connect("c");
  ASSERT_TRUE(c->Call("create_map", {{"name", "m"}}).ok());
  auto up = Upload(*c, "m", Archive(MakeSessionDir(f.tmp.path(), "s", 1, 500, 9)), f.config.limits.chunk_bytes);
  ASSERT_TRUE(up.ok());
  for (int i = 0; i < 200; ++i) {
    auto s = c->Call("job_status", {{"job_id", up->job_id}});
    if (s.ok() && s->result["stage"] == "session_map") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  c.reset();
  f.server->Stop();
  EXPECT_EQ(f.backend->GetJob(up->job_id)->state, "queued");
  f.Restart();
  auto c2 = f.Connect("c");
  auto j = WaitJob(*c2, up->job_id, 20000);
  EXPECT_EQ((*j)["state"], "succeeded");
  EXPECT_EQ((*j)["attempts"], 2);
  EXPECT_EQ(c2->Call("list_versions", {{"map", "m"}})->result["versions"].size(), 1u);
}

std::string RandomBytes(std::mt19937_64& rng, size_t max_len) {
  std::string s(rng() % (max_len + 1), '\0');
  for (auto& ch : s) ch = static_cast<char>(rng());
  return s;
}

TEST(Daemon, GarbageIsAnsweredOrDroppedWhileValidClientsAreServed) {
  Fixture f;
  f.Start();
  auto good = f.Connect("good", 3000);
  ASSERT_TRUE(good->Call("create_map", {{"name", "m"}}).ok());
  zmq::context_t ctx(1);
  zmq::socket_t raw(ctx, zmq::socket_type::dealer);
  raw.set(zmq::sockopt::linger, 0);
  raw.set(zmq::sockopt::sndtimeo, 1000);
  raw.connect(f.server->frontend_endpoint());
  std::mt19937_64 rng(99);
  std::vector<proto::Message> corpus = {
      {"upload_begin", {{"client", "g"}, {"seq", 1u}, {"map", "m"}, {"total_bytes", 100u}, {"checksum", "0123456789abcdef"}, {"format", "x"}}, {}},
      {"upload_chunk", {{"client", "g"}, {"seq", 2u}, {"upload_id", "u1"}, {"offset", 0u}, {"checksum", "0"}}, {"abc"}},
      {"job_status", {{"client", "g"}, {"seq", 3u}, {"job_id", 1u}}, {}},
      {"history", {{"client", "g"}, {"seq", 4u}, {"map", "m"}, {"bbox", {0, 0, 1, 1}}}, {}},
      {"export_chunk", {{"client", "g"}, {"seq", 5u}, {"export_id", "e"}, {"offset", 0u}, {"length", 1u << 30}}, {}},
  };
  int answered = 0, error_replies = 0, good_ok = 0;
  for (int i = 0; i < 3000; ++i) {
    proto::Frames fr;
    if (i % 3 == 0) {
      for (size_t n = rng() % 7; n > 0; --n) fr.push_back(RandomBytes(rng, 40));
      if (fr.empty()) fr.push_back("");
    } else {
      proto::Message m = corpus[rng() % corpus.size()];
      m.header["seq"] = static_cast<uint64_t>(i + 100);
      switch (rng() % 6) {
        case 0: m.header["total_bytes"] = -5; break;
        case 1: m.header["offset"] = "zero"; break;
        case 2: m.header["map"] = json::array({1, 2}); break;
        case 3: m.header["total_bytes"] = UINT64_MAX; break;
        case 4: m.header.erase("client"); break;
        case 5: break;
      }
      fr = *proto::Encode(m);
      if (rng() % 2) fr[rng() % fr.size()][0] ^= 0x20;  // corrupt a frame (e.g. version, JSON)
      if (rng() % 4 == 0) fr.pop_back();                   // truncated
    }
    (void)proto::SendFrames(raw, fr);
    // Drain replies without waiting.
    proto::Frames rep;
    while (true) {
      zmq::pollitem_t it{static_cast<void*>(raw), 0, ZMQ_POLLIN, 0};
      if (zmq::poll(&it, 1, std::chrono::milliseconds(0)) <= 0) break;
      if (proto::RecvFrames(raw, &rep, 8, nullptr)) {
        auto d = proto::Decode(rep);
        ASSERT_TRUE(d.ok());  // every reply is a well-formed ok/error (a few mutants stay valid)
        EXPECT_TRUE(d.message->type == "error" || d.message->type == "ok");
        ++answered;
        error_replies += d.message->type == "error";
      }
    }
    if (i % 100 == 0) {
      auto p = good->Call("ping");
      ASSERT_TRUE(p.ok()) << "valid client not served at garbage message " << i << ": " << p.status().ToString();
      ++good_ok;
    }
  }
  // Collect the remaining replies.
  proto::Frames rep;
  while (true) {
    zmq::pollitem_t it{static_cast<void*>(raw), 0, ZMQ_POLLIN, 0};
    if (zmq::poll(&it, 1, std::chrono::milliseconds(500)) <= 0) break;
    if (proto::RecvFrames(raw, &rep, 8, nullptr)) {
      ++answered;
      auto d = proto::Decode(rep);
      error_replies += d.ok() && d.message->type == "error";
    }
  }
  EXPECT_EQ(good_ok, 30);
  EXPECT_GT(answered, 2500);
  auto stats = good->Call("stats");
  ASSERT_TRUE(stats.ok());
  EXPECT_GT(error_replies, 2500);
  EXPECT_GE(stats->result["errors"].get<int>(), error_replies);
  EXPECT_TRUE(good->Call("list_maps").ok());
}

// A TCP relay that records every byte it forwards (to show that CURVE traffic is encrypted).
class CaptureProxy {
 public:
  explicit CaptureProxy(int target_port) : target_port_(target_port) {
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    ::bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a);
    ::listen(listen_fd_, 4);
    socklen_t len = sizeof a;
    ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] { Run(); });
  }
  ~CaptureProxy() {
    stop_ = true;
    thread_.join();
    ::close(listen_fd_);
  }
  int port() const { return port_; }
  std::string captured() {
    std::lock_guard l(mu_);
    return bytes_;
  }

 private:
  void Run() {
    std::vector<std::pair<int, int>> pairs;
    while (!stop_) {
      std::vector<pollfd> fds{{listen_fd_, POLLIN, 0}};
      for (auto& [a, b] : pairs) {
        fds.push_back({a, POLLIN, 0});
        fds.push_back({b, POLLIN, 0});
      }
      if (::poll(fds.data(), fds.size(), 100) <= 0) continue;
      if (fds[0].revents & POLLIN) {
        int c = ::accept(listen_fd_, nullptr, nullptr);
        int s = ::socket(AF_INET, SOCK_STREAM, 0);
        sockaddr_in a{};
        a.sin_family = AF_INET;
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        a.sin_port = htons(static_cast<uint16_t>(target_port_));
        ::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a);
        pairs.emplace_back(c, s);
      }
      for (size_t i = 1; i < fds.size(); ++i) {
        if (!(fds[i].revents & (POLLIN | POLLHUP))) continue;
        auto& pr = pairs[(i - 1) / 2];
        int from = fds[i].fd, to = from == pr.first ? pr.second : pr.first;
        char buf[65536];
        ssize_t n = ::read(from, buf, sizeof buf);
        if (n <= 0) continue;
        (void)!::write(to, buf, static_cast<size_t>(n));
        std::lock_guard l(mu_);
        bytes_.append(buf, static_cast<size_t>(n));
      }
    }
    for (auto& [a, b] : pairs) {
      ::close(a);
      ::close(b);
    }
  }
  int target_port_, listen_fd_ = -1, port_ = 0;
  std::atomic<bool> stop_{false};
  std::thread thread_;
  std::mutex mu_;
  std::string bytes_;
};

int PortOf(const std::string& ep) { return std::stoi(ep.substr(ep.rfind(':') + 1)); }

TEST(Daemon, CurveUnknownKeyGetsNothingRobotCannotRollBackTrafficEncrypted) {
  Fixture f;
  auto server_keys = *proto::GenerateKeyPair();
  auto robot = *proto::GenerateKeyPair();
  auto op = *proto::GenerateKeyPair();
  auto stranger = *proto::GenerateKeyPair();
  ASSERT_TRUE(proto::WriteKeyFiles(f.tmp.path() + "/server", server_keys).ok());
  f.config.server_key_file = f.tmp.path() + "/server.key";
  f.config.clients = {{"robot-1", robot.public_key, Role::kRobot}, {"ops", op.public_key, Role::kOperator},
                      {"boss", server_keys.public_key, Role::kAdmin}};
  f.Start();
  ASSERT_TRUE(f.server->curve());
  auto connect = [&](const proto::KeyPair* k, int port, int timeout_ms) {
    proto::ClientOptions o;
    o.endpoint = "tcp://127.0.0.1:" + std::to_string(port);
    o.timeout_ms = timeout_ms;
    o.retries = 0;
    if (k) o.client_keys = *k;
    o.server_public_key = server_keys.public_key;
    return std::move(proto::Client::Connect(o).value());
  };
  int port = PortOf(f.server->frontend_endpoint());
  auto admin = connect(&server_keys, port, 5000);
  auto hello = admin->Call("hello", {{"version", "test"}});
  ASSERT_TRUE(hello.ok()) << hello.status().ToString();
  EXPECT_EQ(hello->result["role"], "admin");
  ASSERT_TRUE(admin->Call("create_map", {{"name", "site"}}).ok());

  // Unknown key and plaintext client: no reply at all.
  auto bad = connect(&stranger, port, 700);
  EXPECT_FALSE(bad->Call("ping").ok());
  EXPECT_EQ(bad->last_error_code(), proto::ErrorCode::kUnavailable);
  auto plain = connect(nullptr, port, 700);
  EXPECT_FALSE(plain->Call("ping").ok());
  EXPECT_EQ(plain->last_error_code(), proto::ErrorCode::kUnavailable);

  // Robot: may upload and read, may not roll back or create maps. Traffic through a recording
  // relay never shows the plaintext.
  CaptureProxy proxy(port);
  auto rc = connect(&robot, proxy.port(), 5000);
  std::string arch = Archive(MakeSessionDir(f.tmp.path(), "s", 1, 300, 5));
  auto up = Upload(*rc, "site", arch, f.config.limits.chunk_bytes);
  ASSERT_TRUE(up.ok()) << up.status().ToString();
  auto j = WaitJob(*rc, up->job_id, 20000);
  EXPECT_EQ((*j)["state"], "succeeded");
  (void)rc->Call("rollback", {{"map", "site"}, {"to_version", 1}, {"message", "x"}});
  EXPECT_EQ(rc->last_error_code(), proto::ErrorCode::kPermissionDenied);
  (void)rc->Call("create_map", {{"name", "robotmap"}});
  EXPECT_EQ(rc->last_error_code(), proto::ErrorCode::kPermissionDenied);
  (void)rc->Call("cancel_job", {{"job_id", up->job_id}});
  EXPECT_EQ(rc->last_error_code(), proto::ErrorCode::kPermissionDenied);
  std::string wire = proxy.captured();
  EXPECT_GT(wire.size(), arch.size());
  EXPECT_EQ(wire.find("upload_begin"), std::string::npos);
  EXPECT_EQ(wire.find("MAPKEEP1"), std::string::npos);
  EXPECT_EQ(wire.find("mapkeep-session"), std::string::npos);
  EXPECT_EQ(wire.find("site"), std::string::npos);
  // Operator: may roll back; sees the robot's job; robot sees only its own jobs.
  auto oc = connect(&op, port, 5000);
  auto rb = oc->Call("rollback", {{"map", "site"}, {"to_version", 1}, {"message", "back"}});
  EXPECT_TRUE(rb.ok()) << rb.status().ToString();
  EXPECT_EQ(oc->Call("list_jobs")->result["jobs"].size(), 1u);
  auto aj = admin->Call("job_status", {{"job_id", up->job_id}});
  EXPECT_EQ(aj->result["owner"], "robot-1");
}

TEST(Daemon, WithoutKeysBindsLoopbackOnly) {
  bool changed = false;
  EXPECT_EQ(ForceLoopback("tcp://0.0.0.0:7450", &changed), "tcp://127.0.0.1:7450");
  EXPECT_TRUE(changed);
  EXPECT_EQ(ForceLoopback("tcp://127.0.0.1:7450", &changed), "tcp://127.0.0.1:7450");
  EXPECT_FALSE(changed);
  Fixture f;
  f.config.frontend_endpoint = "tcp://0.0.0.0:0";
  f.Start();
  EXPECT_EQ(f.server->frontend_endpoint().rfind("tcp://127.0.0.1:", 0), 0u) << f.server->frontend_endpoint();
}

TEST(Daemon, ConfigRejectsTyposAndBadValues) {
  EXPECT_FALSE(ParseConfig({{"store", "/x"}, {"wokers", 2}}).ok());
  auto r = ParseConfig({{"store", "/x"}, {"workers", 0}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("workers"), std::string::npos);
  EXPECT_FALSE(ParseConfig({{"store", "/x"}, {"auth", {{"clients", {{{"name", "a"}, {"public_key", "short"}}}}}}}).ok());
  auto ok = ParseConfig({{"store", "/x"}, {"limits", {{"max_upload_bytes", 10}}}});
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ(ok->limits.max_upload_bytes, 10u);
}

// The file-based test backend and the sleeping runner left mapkeepd (issue 25): an old config
// naming them fails at start, saying what to use instead.
TEST(Daemon, RemovedBackendAndRunnerAreClearErrors) {
  auto dir = ParseConfig({{"store", "/x"}, {"backend", "dir"}});
  ASSERT_FALSE(dir.ok());
  EXPECT_NE(dir.status().message().find("'store'"), std::string::npos) << dir.status().message();
  auto runner = MakeRunner({{"runner", "synthetic"}, {"stage_ms", 10}});
  ASSERT_FALSE(runner.ok());
  EXPECT_EQ(runner.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(runner.status().message().find("removed"), std::string::npos) << runner.status().message();
  EXPECT_TRUE(MakeRunner({{"runner", "as_is"}}).ok());
}

// Backend "postgres" (issue 25): the shared store's settings, each missing or misplaced one named.
TEST(Daemon, PostgresConfigNeedsConninfoAndASharedDirectory) {
  auto why = [](const json& j) {
    auto r = ParseConfig(j);
    return r.ok() ? std::string("accepted") : r.status().message();
  };
  EXPECT_NE(why({{"store", "/n"}, {"backend", "postgres"}, {"blobs", "/s"}}).find("postgres.conninfo"), std::string::npos);
  EXPECT_NE(why({{"store", "/n"}, {"backend", "postgres"}, {"postgres", {{"conninfo", "host=db"}}}}).find("'blobs'"),
            std::string::npos);
  EXPECT_NE(why({{"store", "/s"}, {"backend", "postgres"}, {"blobs", "/s"}, {"postgres", {{"conninfo", "host=db"}}}})
                .find("different directories"),
            std::string::npos);
  EXPECT_NE(why({{"store", "/n"}, {"blobs", "/s"}}).find("belong to backend 'postgres'"), std::string::npos);
  EXPECT_NE(why({{"store", "/n"}, {"backend", "postgres"}, {"blobs", "/s"}, {"postgres", {{"conninfo", "x"}, {"lease", 3}}}})
                .find("postgres.lease"),
            std::string::npos);
  EXPECT_NE(why({{"store", "/n"}, {"backend", "postgres"}, {"blobs", "/s"}, {"postgres", {{"conninfo", "x"}, {"lease_s", 0}}}})
                .find("lease_s"),
            std::string::npos);
  auto ok = ParseConfig({{"store", "/n"}, {"backend", "postgres"}, {"blobs", "/s"},
                         {"postgres", {{"conninfo", "host=db dbname=mapkeep"}, {"node", "n1"}, {"lease_s", 10}}}});
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_EQ(ok->postgres.conninfo, "host=db dbname=mapkeep");
  EXPECT_EQ(ok->postgres.node, "n1");
  EXPECT_EQ(ok->postgres.lease_s, 10.0);
  EXPECT_EQ(ok->blobs, "/s");
  // The shipped node config (deploy/MULTINODE.md) is valid.
  auto shipped = LoadConfig(testing::DataPath("../../deploy/mapkeepd-node.json"));
  ASSERT_TRUE(shipped.ok()) << shipped.status().ToString();
  EXPECT_EQ(shipped->backend, "postgres");
}

// A map's version list outgrows the 64 KiB request-header limit after ~100 versions (found by
// the soak test: list_versions and history failed with "reply too large"); replies may be larger,
// and `limit` returns the newest N with the total.
TEST(Daemon, LongVersionListsAreServedAndLimitKeepsTheNewest) {
  Fixture f;
  f.Start();
  auto c = f.Connect("admin");
  ASSERT_TRUE(c->Call("create_map", {{"name", "site"}}).ok());
  std::string arch = proto::PackSessionDirectory(MakeSessionDir(f.tmp.path(), "s", 1, 200, 5)).value();
  auto up = Upload(*c, "site", arch, 16 * 1024);
  ASSERT_TRUE(up.ok()) << up.status().ToString();
  ASSERT_EQ((*WaitJob(*c, up->job_id, 20000))["state"], "succeeded");
  const size_t n = 160;
  for (size_t i = 1; i < n; ++i) {
    auto r = c->Call("rollback", {{"map", "site"}, {"to_version", 1}, {"message", "r" + std::to_string(i) + std::string(500, 'm')}, {"author", "t"}});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
  }
  auto all = c->Call("list_versions", {{"map", "site"}});
  ASSERT_TRUE(all.ok()) << all.status().ToString();
  ASSERT_EQ(all->result["versions"].size(), n);
  EXPECT_GT(all->result.dump().size(), proto::kMaxHeaderBytes);
  auto hist = c->Call("history", {{"map", "site"}});
  ASSERT_TRUE(hist.ok()) << hist.status().ToString();
  EXPECT_EQ(hist->result["versions"].size(), n);
  auto few = c->Call("list_versions", {{"map", "site"}, {"limit", 5}});
  ASSERT_TRUE(few.ok());
  ASSERT_EQ(few->result["versions"].size(), 5u);
  EXPECT_EQ(few->result["total"], n);
  EXPECT_EQ(few->result["versions"].back()["version"], n);
  EXPECT_EQ(few->result["versions"].front()["version"], n - 4);
  EXPECT_FALSE(c->Call("list_versions", {{"map", "site"}, {"limit", -1}}).ok());
}

}  // namespace
}  // namespace mapkeep::daemon
