// multinode_bench [--quick]: several mapkeepd nodes on one PostgreSQL (issue 25); prints a
// markdown section.
//  1. Jobs per hour for 1, 2 and 3 nodes: a private PostgreSQL (initdb + pg_ctl, fsync on), a
//     shared blob directory, N mapkeepd processes (1 worker each). (a) runner as_is: unpack,
//     check and commit the session through the real store, so the figure is the cost of the
//     queue, the uploads and the commits, not of the pipeline's algorithms; (b) without --quick,
//     runner pipeline on simulated sessions (mapkeep simulate --preset block, 4 epochs of 6
//     16-beam scans, each epoch uploaded to 3 maps: 12 jobs). Sessions are uploaded round-robin
//     through the nodes, all at once; the clock runs from the first upload until the last job
//     has ended.
//  2. Queue-claim latency under 50 polling clients: 50 threads, each its own connection and node
//     id, call ClaimNextJob (SELECT ... FOR UPDATE SKIP LOCKED) in a loop: (a) draining a
//     backlog (claim, then mark succeeded), (b) polling an empty queue every 20 ms while a
//     producer enqueues 100 jobs/s (the claim call's latency, and enqueue -> claim delay).
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <signal.h>
#include <sys/utsname.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <thread>

#include "core/common/allocator.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "storage/metadata.h"
#include "tests/common/pg_test_server.h"
#include "tests/common/test_support.h"
#include "tests/daemon/daemon_process.h"
#include "tests/daemon/daemon_test_util.h"

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace mapkeep;

namespace {

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }
double Ms(Clock::duration d) { return std::chrono::duration<double, std::milli>(d).count(); }

double Pct(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * static_cast<double>(v.size())))];
}

std::string Cat(const std::string& a, int i) {
  std::string s = a;
  s += std::to_string(i);
  return s;
}

std::unique_ptr<proto::Client> Connect(const std::string& endpoint) {
  proto::ClientOptions o;
  o.endpoint = endpoint;
  o.client_id = "bench/1";
  o.timeout_ms = 20000;
  auto c = proto::Client::Connect(o);
  return c.ok() ? std::move(*c) : nullptr;
}

struct JobsResult {
  int nodes = 0, jobs = 0, succeeded = 0;
  uint64_t redos = 0;
  double seconds = 0;
};

struct Upload {
  std::string map;
  std::string archive;
};

JobsResult RunJobs(testing::PgTestServer& pg, const std::string& tmp, int nodes,
                   const std::string& runner, const std::vector<Upload>& uploads) {
  JobsResult r;
  r.nodes = nodes;
  std::string why;
  const std::string conninfo = pg.FreshDatabase(&why);
  if (conninfo.empty()) {
    std::fprintf(stderr, "%s\n", why.c_str());
    return r;
  }
  const std::string root = Cat(tmp + "/cluster-" + runner + "-", nodes);
  std::vector<std::unique_ptr<daemon::testutil::DaemonProcess>> procs;
  std::vector<std::string> endpoints;
  for (int i = 0; i < nodes; ++i) {
    const std::string dir = Cat(root + "/node", i);
    json c = {{"store", dir},
              {"backend", "postgres"},
              {"blobs", root + "/shared"},
              {"postgres", {{"conninfo", conninfo}, {"node", Cat("node-", i)}}},
              {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
              {"workers", 1},
              {"limits", {{"min_free_disk_bytes", 0}, {"max_queued_jobs", 100000}}},
              {"pipeline", {{"runner", runner}}},
              {"log", {{"file", dir + ".log"}, {"level", "warn"}}}};
    fs::create_directories(root);
    std::ofstream(dir + ".json") << c.dump(2);
    // The production binary (runner as_is is mapkeepd's own).
    procs.push_back(std::make_unique<daemon::testutil::DaemonProcess>(
        dir + ".json", testing::BinaryDir() + "/daemon/mapkeepd"));
    endpoints.push_back(procs.back()->frontend());
    if (endpoints.back().empty()) {
      std::fprintf(stderr, "node %d did not start (see %s.log)\n", i, dir.c_str());
      return r;
    }
  }
  std::vector<std::unique_ptr<proto::Client>> clients;
  for (const auto& e : endpoints) clients.push_back(Connect(e));
  for (const char* m : {"m0", "m1", "m2"}) (void)clients[0]->Call("create_map", {{"name", m}});
  const auto t0 = Clock::now();
  std::vector<std::pair<size_t, int64_t>> jobs;  // (client, job)
  for (size_t i = 0; i < uploads.size(); ++i) {
    const size_t n = i % clients.size();
    auto up = daemon::testutil::Upload(*clients[n], uploads[i].map, uploads[i].archive,
                                       uint64_t{1} << 20);
    if (!up.ok()) {
      std::fprintf(stderr, "upload %zu failed: %s\n", i, up.status().ToString().c_str());
      continue;
    }
    jobs.emplace_back(n, up->job_id);
  }
  for (const auto& [n, id] : jobs) {
    auto j = daemon::testutil::WaitJob(*clients[n], id, 1800000);
    if (j.ok() && (*j)["state"] == "succeeded")
      r.succeeded++;
    else if (j.ok())
      std::fprintf(stderr, "job %lld: %s\n", static_cast<long long>(id), j->dump().c_str());
  }
  r.seconds = Seconds(Clock::now() - t0);
  r.jobs = static_cast<int>(uploads.size());
  if (auto st = clients[0]->Call("stats", json::object()); st.ok())
    r.redos = st->result.value("commit_redos", uint64_t{0});
  for (auto& p : procs) p->Kill(SIGTERM);
  return r;
}

struct ClaimResult {
  std::vector<double> backlog_ms, poll_ms, delay_ms;
  double backlog_s = 0;
  int backlog_jobs = 0, duplicates = 0;
};

ClaimResult RunClaims(testing::PgTestServer& pg, bool quick) {
  ClaimResult r;
  constexpr int kClients = 50;
  std::string why;
  const std::string conninfo = pg.FreshDatabase(&why);
  std::vector<std::unique_ptr<storage::MetadataStore>> stores;
  for (int i = 0; i < kClients; ++i) {
    storage::PostgresOptions o;
    o.node_id = Cat("poller-", i);
    o.max_connections = 1;
    auto s = storage::OpenPostgresMetadata(conninfo, o);
    if (!s.ok()) {
      std::fprintf(stderr, "%s\n", s.status().ToString().c_str());
      return r;
    }
    stores.push_back(std::move(*s));
  }
  storage::JobRecord job;
  job.kind = "process-session";
  job.map = "m";
  // (a) A backlog drained by 50 claimers.
  r.backlog_jobs = quick ? 1000 : 5000;
  for (int i = 0; i < r.backlog_jobs; ++i) (void)stores[0]->EnqueueJob(job);
  std::mutex mu;
  std::vector<int64_t> claimed;
  {
    const auto t0 = Clock::now();
    std::vector<std::thread> ts;
    for (int c = 0; c < kClients; ++c) {
      ts.emplace_back([&, c] {
        std::vector<double> lat;
        std::vector<int64_t> mine;
        for (;;) {
          const auto s = Clock::now();
          auto got = stores[static_cast<size_t>(c)]->ClaimNextJob();
          lat.push_back(Ms(Clock::now() - s));
          if (!got.ok() || !got->has_value()) break;
          mine.push_back((*got)->id);
          storage::JobUpdate done;
          done.state = storage::JobState::kSucceeded;
          (void)stores[static_cast<size_t>(c)]->UpdateJob((*got)->id, done);
        }
        std::lock_guard lock(mu);
        r.backlog_ms.insert(r.backlog_ms.end(), lat.begin(), lat.end());
        claimed.insert(claimed.end(), mine.begin(), mine.end());
      });
    }
    for (auto& t : ts) t.join();
    r.backlog_s = Seconds(Clock::now() - t0);
  }
  std::sort(claimed.begin(), claimed.end());
  r.duplicates = static_cast<int>(
      claimed.size() -
      static_cast<size_t>(std::unique(claimed.begin(), claimed.end()) - claimed.begin()));
  // (b) An empty queue polled every 20 ms while a producer adds 100 jobs/s.
  const double poll_s = quick ? 3.0 : 10.0;
  std::atomic<bool> stop{false};
  std::mutex emu;
  std::map<int64_t, Clock::time_point> enqueued_at;
  std::thread producer([&] {
    const auto end = Clock::now() + std::chrono::duration<double>(poll_s);
    while (Clock::now() < end) {
      auto id = stores[0]->EnqueueJob(job);
      if (id.ok()) {
        std::lock_guard lock(emu);
        enqueued_at[*id] = Clock::now();
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));  // the arrival rate
    }
    stop = true;
  });
  {
    std::vector<std::thread> ts;
    for (int c = 1; c < kClients; ++c) {  // store 0 is the producer's
      ts.emplace_back([&, c] {
        std::vector<double> lat, delay;
        while (!stop.load()) {
          const auto s = Clock::now();
          auto got = stores[static_cast<size_t>(c)]->ClaimNextJob();
          const auto e = Clock::now();
          lat.push_back(Ms(e - s));
          if (got.ok() && got->has_value()) {
            std::lock_guard lock(emu);
            auto it = enqueued_at.find((*got)->id);
            if (it != enqueued_at.end()) delay.push_back(Ms(e - it->second));
          } else {
            std::this_thread::sleep_for(std::chrono::milliseconds(20));  // the poll interval
          }
        }
        std::lock_guard lock(mu);
        r.poll_ms.insert(r.poll_ms.end(), lat.begin(), lat.end());
        r.delay_ms.insert(r.delay_ms.end(), delay.begin(), delay.end());
      });
    }
    for (auto& t : ts) t.join();
  }
  producer.join();
  return r;
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  const bool quick = argc > 1 && std::string(argv[1]) == "--quick";
  std::string why;
  testing::PgTestOptions po;
  po.fsync = true;  // as in production
  po.max_connections = 200;
  auto pg = testing::PgTestServer::Start(&why, po);
  if (!pg) {
    std::printf("## Several nodes on PostgreSQL\n\nnot run: %s\n", why.c_str());
    return 0;
  }
  const std::string tmp =
      (fs::temp_directory_path() / Cat("mapkeep-multinode-bench-", static_cast<int>(getpid())))
          .string();
  fs::create_directories(tmp);
  const int sessions = quick ? 24 : 90;
  std::vector<Upload> small;
  for (int i = 0; i < sessions; ++i) {
    const std::string dir = daemon::testutil::MakeSessionDir(tmp + "/sessions", Cat("s", i), 4,
                                                             5000, static_cast<uint32_t>(i + 1));
    small.push_back({Cat("m", i % 3), proto::PackSessionDirectory(dir).value()});
  }
  std::vector<JobsResult> jobs;
  for (int n = 1; n <= 3; ++n) jobs.push_back(RunJobs(*pg, tmp, n, "as_is", small));
  // The real pipeline on simulated sessions (their ground truth, gt/, is not uploaded).
  std::vector<Upload> simulated;
  std::vector<JobsResult> pipeline_jobs;
  if (!quick) {
    const std::string sim = tmp + "/sim";
    const std::string cmd =
        testing::BinaryDir() +
        "/client/mapkeep simulate --preset block --epochs 4 --scans 6 --beams 16 --out " + sim +
        " -q >/dev/null 2>&1";
    if (std::system(cmd.c_str()) == 0) {
      for (int e = 0; e < 4; ++e) {
        const std::string src = Cat(sim + "/epoch_0", e), dst = Cat(tmp + "/upload/epoch_0", e);
        fs::create_directories(dst);
        for (const auto& entry : fs::directory_iterator(src))
          if (entry.path().filename() != "gt")
            fs::copy(entry.path(), dst / entry.path().filename(), fs::copy_options::recursive);
        const std::string archive = proto::PackSessionDirectory(dst).value();
        for (int m = 0; m < 3; ++m) simulated.push_back({Cat("m", m), archive});
      }
      for (int n = 1; n <= 3; ++n)
        pipeline_jobs.push_back(RunJobs(*pg, tmp, n, "pipeline", simulated));
    } else {
      std::fprintf(stderr, "mapkeep simulate failed: no pipeline rows\n");
    }
  }
  const ClaimResult claims = RunClaims(*pg, quick);

  utsname u{};
  uname(&u);
  std::printf("## Several nodes on PostgreSQL (multinode_bench%s)\n\n", quick ? " --quick" : "");
  std::printf(
      "Machine: %s %s, %u hardware threads; PostgreSQL from %s (fsync on), private to the "
      "benchmark, on the same machine.\n\n",
      u.sysname, u.machine, std::thread::hardware_concurrency(), pg->dir().c_str());
  auto table = [](const std::vector<JobsResult>& rows) {
    std::printf(
        "| nodes | jobs succeeded | wall s | jobs per hour | commit redos "
        "|\n|---|---|---|---|---|\n");
    for (const auto& j : rows)
      std::printf("| %d | %d / %d | %.1f | %.0f | %llu |\n", j.nodes, j.succeeded, j.jobs,
                  j.seconds, j.seconds > 0 ? j.succeeded / j.seconds * 3600.0 : 0.0,
                  static_cast<unsigned long long>(j.redos));
  };
  std::printf(
      "### Jobs per hour, runner as_is (%d sessions of 4 scans x 5000 points, %zu KiB each, 3 "
      "maps)\n\n",
      sessions, small[0].archive.size() / 1024);
  table(jobs);
  if (!pipeline_jobs.empty()) {
    std::printf(
        "\n### Jobs per hour, runner pipeline (simulated block site: 4 epochs x 3 maps = %zu jobs, "
        "%zu KiB "
        "sessions)\n\n",
        simulated.size(), simulated[0].archive.size() / 1024);
    table(pipeline_jobs);
  }
  std::printf("\n### Queue claims, 50 clients (one connection each)\n\n");
  std::printf("| phase | claim calls | median ms | p99 ms | max ms |\n|---|---|---|---|---|\n");
  std::printf(
      "| backlog of %d jobs drained (claim + mark succeeded), %.1f s = %.0f jobs/s, %d claimed "
      "twice | %zu | %.2f | %.2f | %.2f |\n",
      claims.backlog_jobs, claims.backlog_s,
      claims.backlog_s > 0 ? claims.backlog_jobs / claims.backlog_s : 0.0, claims.duplicates,
      claims.backlog_ms.size(), Pct(claims.backlog_ms, 0.5), Pct(claims.backlog_ms, 0.99),
      Pct(claims.backlog_ms, 1.0));
  std::printf(
      "| empty queue polled every 20 ms by 49 clients, 100 jobs/s arriving | %zu | %.2f | %.2f | "
      "%.2f |\n",
      claims.poll_ms.size(), Pct(claims.poll_ms, 0.5), Pct(claims.poll_ms, 0.99),
      Pct(claims.poll_ms, 1.0));
  std::printf("| ... enqueue -> claimed delay | %zu jobs | %.2f | %.2f | %.2f |\n",
              claims.delay_ms.size(), Pct(claims.delay_ms, 0.5), Pct(claims.delay_ms, 0.99),
              Pct(claims.delay_ms, 1.0));
  std::error_code ec;
  fs::remove_all(tmp, ec);
  return 0;
}
