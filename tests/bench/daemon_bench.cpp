// daemon_bench [--quick]: prints a markdown section.
//  1. 50 clients poll job_status (one DEALER each, lock-step) while a job runs on a worker:
//     median / p99 / max request latency and the aggregate request rate.
//  2. Upload throughput over tcp loopback (1 MiB chunks, each fdatasync'ed and recorded before
//     the reply, as in production) vs a raw ZeroMQ DEALER->ROUTER transfer of the same bytes in
//     the same lock-step request-reply pattern, and a raw pipelined transfer (no replies).
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <sys/utsname.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include <spdlog/sinks/null_sink.h>
#include <spdlog/spdlog.h>

#include "core/common/allocator.h"
#include "daemon/backend_factory.h"
#include "daemon/server.h"
#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "tests/daemon/slow_runner.h"

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;
using namespace mapkeep;

namespace {

double Ms(Clock::duration d) { return std::chrono::duration<double, std::milli>(d).count(); }

std::string MakeArchive(const std::string& tmp, size_t bytes) {
  fs::create_directories(tmp + "/sess/scans");
  std::ofstream(tmp + "/sess/session.json") << R"({"format":"mapkeep-session/1","robot":"bench"})";
  std::ofstream(tmp + "/sess/poses.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n";
  std::mt19937_64 rng(1);
  std::string data(bytes, '\0');
  for (size_t i = 0; i + 8 <= bytes; i += 8) {
    uint64_t v = rng();
    std::memcpy(&data[i], &v, 8);
  }
  std::ofstream(tmp + "/sess/scans/000000.bin", std::ios::binary) << data;
  return proto::PackSessionDirectory(tmp + "/sess").value();
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  bool quick = argc > 1 && std::string(argv[1]) == "--quick";
  const int kClients = 50;
  const int rounds = quick ? 60 : 300;
  const size_t upload_bytes = (quick ? 32u : 128u) << 20;
  std::string tmp = (fs::temp_directory_path() / ("mapkeep-daemon-bench-" + std::to_string(getpid()))).string();
  fs::create_directories(tmp);

  daemon::ServerConfig cfg;
  cfg.store = tmp + "/store";
  cfg.frontend_endpoint = "tcp://127.0.0.1:0";
  cfg.events_endpoint = "tcp://127.0.0.1:0";
  cfg.workers = 1;
  cfg.limits.min_free_disk_bytes = 0;
  cfg.limits.max_upload_bytes = uint64_t{1} << 32;
  auto backend = std::move(daemon::OpenStoreBackend(cfg.store, cfg.pipeline).value());
  auto runner = daemon::testutil::MakeSlowRunner(4000);  // a job that runs ~20 s (the test double)
  auto log = std::make_shared<spdlog::logger>("b", std::make_shared<spdlog::sinks::null_sink_mt>());
  auto server = std::move(daemon::Server::Start(cfg, backend.get(), runner, log).value());
  zmq::context_t ctx(2);
  proto::ClientOptions o;
  o.endpoint = server->frontend_endpoint();
  o.timeout_ms = 20000;
  auto admin = std::move(proto::Client::Connect(o, &ctx).value());
  (void)admin->Call("create_map", {{"name", "bench"}});

  // A small job that runs for ~20 s (5 stages x 4 s) while the clients poll.
  std::string small = MakeArchive(tmp + "/small", 64 * 1024);
  json begin = {{"map", "bench"}, {"total_bytes", small.size()}, {"checksum", proto::Fnv1a64Hex(small)},
                {"format", std::string(proto::kArchiveFormat)}};
  auto b = admin->Call("upload_begin", begin).value();
  std::string uid = b.result["upload_id"];
  (void)admin->Call("upload_chunk", {{"upload_id", uid}, {"offset", 0}, {"checksum", proto::Fnv1a64Hex(small)}}, {small});
  int64_t job = admin->Call("upload_commit", {{"upload_id", uid}}).value().result["job_id"];
  for (int i = 0; i < 200; ++i) {
    auto s = admin->Call("job_status", {{"job_id", job}});
    if (s.ok() && s->result["state"] == "running") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }

  std::vector<std::vector<double>> lat(kClients);
  std::atomic<int> errors{0};
  std::string state_after;
  auto t0 = Clock::now();
  {
    std::vector<std::thread> ts;
    for (int c = 0; c < kClients; ++c) {
      ts.emplace_back([&, c] {
        proto::ClientOptions oc = o;
        oc.client_id = "poller-" + std::to_string(c);
        auto cl = std::move(proto::Client::Connect(oc, &ctx).value());
        for (int r = 0; r < rounds; ++r) {
          auto s = Clock::now();
          auto rep = cl->Call("job_status", {{"job_id", job}});
          lat[static_cast<size_t>(c)].push_back(Ms(Clock::now() - s));
          if (!rep.ok()) ++errors;
        }
      });
    }
    for (auto& t : ts) t.join();
  }
  double wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  state_after = admin->Call("job_status", {{"job_id", job}}).value().result["state"];
  std::vector<double> all;
  for (auto& v : lat) all.insert(all.end(), v.begin(), v.end());
  std::sort(all.begin(), all.end());
  auto pct = [&](double p) { return all[std::min(all.size() - 1, static_cast<size_t>(p * static_cast<double>(all.size())))]; };

  // ---- upload throughput ----
  std::string arch = MakeArchive(tmp + "/big", upload_bytes);
  const uint64_t chunk = cfg.limits.chunk_bytes;
  auto u0 = Clock::now();
  json bb = {{"map", "bench"}, {"total_bytes", arch.size()}, {"checksum", proto::Fnv1a64Hex(arch)},
             {"format", std::string(proto::kArchiveFormat)}};
  auto ub = admin->Call("upload_begin", bb).value();
  std::string bid = ub.result["upload_id"];
  for (uint64_t at = 0; at < arch.size(); at += chunk) {
    std::string part = arch.substr(at, chunk);
    auto r = admin->Call("upload_chunk", {{"upload_id", bid}, {"offset", at}, {"checksum", proto::Fnv1a64Hex(part)}}, {part});
    if (!r.ok()) {
      std::fprintf(stderr, "upload failed: %s\n", r.status().ToString().c_str());
      return 1;
    }
  }
  double chunks_s = std::chrono::duration<double>(Clock::now() - u0).count();
  auto commit = admin->Call("upload_commit", {{"upload_id", bid}});
  double upload_s = std::chrono::duration<double>(Clock::now() - u0).count();
  if (!commit.ok()) std::fprintf(stderr, "commit: %s\n", commit.status().ToString().c_str());
  server.reset();

  // Raw ZeroMQ, same bytes, same chunking: lock-step request/reply and pipelined.
  double raw_lockstep_s = 0, raw_pipe_s = 0;
  {
    zmq::socket_t router(ctx, zmq::socket_type::router);
    router.bind("tcp://127.0.0.1:*");
    std::string ep = router.get(zmq::sockopt::last_endpoint);
    std::atomic<bool> done{false};
    std::thread srv([&] {
      router.set(zmq::sockopt::rcvtimeo, 200);
      while (!done) {
        zmq::message_t id, data;
        if (!router.recv(id)) continue;
        (void)router.recv(data);
        if (data.size() == 1 && static_cast<const char*>(data.data())[0] == 'L') continue;
        std::string h = proto::Fnv1a64Hex(std::string_view(static_cast<const char*>(data.data()), data.size()));
        if (data.size() > 1 && static_cast<const char*>(data.data())[0] == 'R') {
          router.send(id, zmq::send_flags::sndmore);
          router.send(zmq::buffer(h));
        }
      }
    });
    zmq::socket_t dealer(ctx, zmq::socket_type::dealer);
    dealer.connect(ep);
    auto r0 = Clock::now();
    for (uint64_t at = 0; at < arch.size(); at += chunk) {
      std::string part = "R" + arch.substr(at, chunk);
      dealer.send(zmq::buffer(part));
      zmq::message_t rep;
      (void)dealer.recv(rep);
    }
    raw_lockstep_s = std::chrono::duration<double>(Clock::now() - r0).count();
    auto p0 = Clock::now();
    for (uint64_t at = 0; at < arch.size(); at += chunk) {
      std::string part = "P" + arch.substr(at, chunk);
      dealer.send(zmq::buffer(part));
    }
    dealer.send(zmq::str_buffer("R!"));  // one final reply marks the end
    zmq::message_t rep;
    (void)dealer.recv(rep);
    raw_pipe_s = std::chrono::duration<double>(Clock::now() - p0).count();
    done = true;
    srv.join();
  }
  double mb = static_cast<double>(arch.size()) / 1e6;
  utsname un{};
  uname(&un);
  std::printf("## mapkeepd (daemon_bench%s)\n\n", quick ? " --quick" : "");
  std::printf("Machine: %s %s, %u hardware threads. Loopback TCP, in-process server, file backend.\n\n", un.sysname,
              un.release, std::thread::hardware_concurrency());
  std::printf("### 50 clients polling job_status while a job runs\n\n");
  std::printf("| clients | requests | errors | median ms | p99 ms | max ms | requests/s | job state during/after |\n|---|---|---|---|---|---|---|---|\n");
  std::printf("| %d | %zu | %d | %.3f | %.3f | %.3f | %.0f | running -> %s |\n\n", kClients, all.size(), errors.load(), pct(0.5),
              pct(0.99), all.back(), static_cast<double>(all.size()) / wall_s, state_after.c_str());
  std::printf("### Upload throughput, %.1f MB in %llu KiB chunks\n\n", mb, static_cast<unsigned long long>(chunk / 1024));
  std::printf("| transfer | seconds | MB/s |\n|---|---|---|\n");
  std::printf("| mapkeep upload, chunks only (checksum, pwrite, fdatasync + state record every 8 MiB) | %.2f | %.1f |\n", chunks_s, mb / chunks_s);
  std::printf("| mapkeep upload incl. commit (verify checksum, parse archive, session stored + fsynced, job) | %.2f | %.1f |\n", upload_s, mb / upload_s);
  std::printf("| raw ZeroMQ lock-step (1 reply per chunk, checksum on the server) | %.2f | %.1f |\n", raw_lockstep_s, mb / raw_lockstep_s);
  std::printf("| raw ZeroMQ pipelined (no per-chunk reply) | %.2f | %.1f |\n\n", raw_pipe_s, mb / raw_pipe_s);
  std::error_code ec;
  fs::remove_all(tmp, ec);
  return 0;
}
