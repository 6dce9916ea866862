// mapkeep_soak: mapkeepd under a steady mixed load for a bounded time, killed with SIGKILL and
// restarted at random moments (issue 10). Load: uploads from several robots, status polling,
// exports of acknowledged versions, rollbacks, garbage senders (random ZeroMQ frames and raw
// TCP bytes). Afterwards the daemon is stopped with SIGTERM and the store is checked offline:
//   - fsck (with payload verification) is clean;
//   - every acknowledged version (a job reported "succeeded" with it, or a rollback reply) is
//     still there with the same version document, and its export has the same checksum as every
//     export of it made while the soak ran; a rollback's version has the points of its target;
//   - every job is in a final state (succeeded: the sessions are valid), the final state a
//     client saw never changed, and every succeeded job made exactly one version;
//   - the daemon never exited by itself, and its RSS stayed below --max-rss-mb (RSS sampled
//     once a second; the CSV of the samples is written with --rss-csv).
// Exit code 0 when every check passed, 1 otherwise (each failure is printed).
//
// Usage: mapkeep_soak [--seconds 600] [--clients 3] [--kill-min 5] [--kill-max 25] [--seed 1]
//                     [--max-rss-mb 1024] [--rss-csv FILE] [--report FILE] [--dir DIR]
//                     [--daemon PATH/TO/mapkeepd_testnode] [--keep]
#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>
#include <zmq.hpp>

#include "daemon/backend_factory.h"
#include "proto/checksum.h"
#include "proto/client.h"
#include "proto/session_archive.h"
#include "storage/map_store.h"
#include "tests/daemon/daemon_test_util.h"

namespace mapkeep::soak {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using Clock = std::chrono::steady_clock;
namespace testutil = daemon::testutil;
using daemon::IsTerminalJobState;
using daemon::JobQuery;
using daemon::kJobSucceeded;

struct Options {
  int seconds = 600;
  int clients = 3;
  double kill_min_s = 5, kill_max_s = 25;
  uint32_t seed = 1;
  double max_rss_mb = 1024;
  std::string rss_csv, report, dir, daemon;
  bool keep = false;
};

double Now(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

void SleepMs(int ms) { std::this_thread::sleep_for(std::chrono::milliseconds(ms)); }

int FreePort() {
  int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (fd < 0 || bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    std::fprintf(stderr, "soak: cannot find a free port: %s\n", std::strerror(errno));
    std::exit(2);
  }
  int port = ntohs(a.sin_port);
  close(fd);
  return port;
}

// Everything the load threads saw, and every failed check.
class Ledger {
 public:
  void Fail(const std::string& what) {
    std::lock_guard<std::mutex> l(mu_);
    if (failures_.size() < 200) failures_.push_back(what);
    std::fprintf(stderr, "soak: FAIL %s\n", what.c_str());
  }
  void Count(const std::string& key, int64_t n = 1) {
    std::lock_guard<std::mutex> l(mu_);
    counts_[key] += n;
  }
  void AddJob(int64_t id) {
    std::lock_guard<std::mutex> l(mu_);
    jobs_.emplace(id, "");
  }
  // A client saw job `id` in a final state.
  void JobFinal(int64_t id, const std::string& state) {
    std::lock_guard<std::mutex> l(mu_);
    auto& s = jobs_[id];
    if (!s.empty() && s != state) {
      failures_.push_back("job " + std::to_string(id) + " was " + s + ", later " + state);
      std::fprintf(stderr, "soak: FAIL job %lld changed final state %s -> %s\n", static_cast<long long>(id), s.c_str(),
                   state.c_str());
    }
    s = state;
  }
  void Ack(uint32_t version, const json& doc, uint32_t rollback_of = 0) {
    std::lock_guard<std::mutex> l(mu_);
    acked_.emplace(version, doc);
    if (rollback_of) rollbacks_[version] = rollback_of;
  }
  // Records the export checksum of `version`; a different one than before is a failure.
  void ExportChecksum(uint32_t version, const std::string& sum) {
    std::lock_guard<std::mutex> l(mu_);
    auto [it, fresh] = exports_.emplace(version, sum);
    if (!fresh && it->second != sum) {
      failures_.push_back("export of acknowledged version " + std::to_string(version) + " changed: " + it->second +
                          " then " + sum);
    }
  }
  std::vector<uint32_t> AckedVersions() const {
    std::lock_guard<std::mutex> l(mu_);
    std::vector<uint32_t> v;
    for (const auto& [k, d] : acked_) v.push_back(k);
    return v;
  }
  std::map<int64_t, std::string> jobs() const { std::lock_guard<std::mutex> l(mu_); return jobs_; }
  std::map<uint32_t, json> acked() const { std::lock_guard<std::mutex> l(mu_); return acked_; }
  std::map<uint32_t, std::string> exports() const { std::lock_guard<std::mutex> l(mu_); return exports_; }
  std::map<uint32_t, uint32_t> rollbacks() const { std::lock_guard<std::mutex> l(mu_); return rollbacks_; }
  std::map<std::string, int64_t> counts() const { std::lock_guard<std::mutex> l(mu_); return counts_; }
  std::vector<std::string> failures() const { std::lock_guard<std::mutex> l(mu_); return failures_; }

 private:
  mutable std::mutex mu_;
  std::vector<std::string> failures_;
  std::map<std::string, int64_t> counts_;
  std::map<int64_t, std::string> jobs_;
  std::map<uint32_t, json> acked_;
  std::map<uint32_t, std::string> exports_;
  std::map<uint32_t, uint32_t> rollbacks_;
};

// mapkeepd as a child process on fixed endpoints, killed and restarted at random moments.
class Supervisor {
 public:
  Supervisor(std::string bin, std::string config, std::string out_file, Ledger* ledger)
      : bin_(std::move(bin)), config_(std::move(config)), out_file_(std::move(out_file)), ledger_(ledger) {}

  bool Start(const std::string& ping_endpoint) {
    std::lock_guard<std::mutex> l(mu_);
    pid_t p = fork();
    if (p == 0) {
      FILE* f = std::fopen(out_file_.c_str(), "a");
      if (f) { dup2(fileno(f), 1); dup2(fileno(f), 2); }
      execl(bin_.c_str(), bin_.c_str(), "--config", config_.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
    pid_ = p;
    ++starts_;
    // Ready when it answers a ping.
    proto::ClientOptions o;
    o.endpoint = ping_endpoint;
    o.client_id = "soak-supervisor";
    o.timeout_ms = 500;
    o.retries = 0;
    auto c = proto::Client::Connect(o);
    for (int i = 0; i < 120 && c.ok(); ++i) {
      if ((*c)->Call("ping").ok()) return true;
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        ledger_->Fail("mapkeepd exited at start with status " + std::to_string(status) + " (see " + out_file_ + ")");
        pid_ = -1;
        return false;
      }
    }
    ledger_->Fail("mapkeepd did not answer a ping within 60 s of its start");
    return false;
  }
  // SIGKILL (or `sig`) and reap; returns the wait status.
  int Stop(int sig) {
    std::lock_guard<std::mutex> l(mu_);
    if (pid_ <= 0) return -1;
    kill(pid_, sig);
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
    if (sig == SIGKILL) ++kills_;
    return status;
  }
  // An exit nobody asked for is a failure (the daemon must keep serving).
  void CheckAlive() {
    std::lock_guard<std::mutex> l(mu_);
    if (pid_ <= 0) return;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      ledger_->Fail("mapkeepd exited by itself (wait status " + std::to_string(status) + ", see " + out_file_ + ")");
      pid_ = -1;
    }
  }
  pid_t pid() const { std::lock_guard<std::mutex> l(mu_); return pid_; }
  int starts() const { return starts_; }
  int kills() const { return kills_; }

 private:
  std::string bin_, config_, out_file_;
  Ledger* ledger_;
  mutable std::mutex mu_;
  pid_t pid_ = -1;
  int starts_ = 0, kills_ = 0;
};

long RssKb(pid_t pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::strtol(line.c_str() + 6, nullptr, 10);
  }
  return -1;
}

bool Unavailable(const Status& s) { return s.ToString().find("UNAVAILABLE") != std::string::npos; }

std::unique_ptr<proto::Client> Connect(const std::string& endpoint, const std::string& id, int timeout_ms) {
  proto::ClientOptions o;
  o.endpoint = endpoint;
  o.client_id = id;
  o.timeout_ms = timeout_ms;
  o.retries = 2;
  return std::move(proto::Client::Connect(o).value());
}

// Downloads an export; returns its checksum ("" when the daemon went away or forgot the export).
std::string FetchExport(proto::Client& c, const json& desc, uint64_t chunk, Ledger* ledger) {
  const std::string id = desc.value("export_id", "");
  const uint64_t total = desc.value("total_bytes", uint64_t{0});
  proto::Fnv1a64 h;
  for (uint64_t at = 0; at < total;) {
    auto r = c.Call("export_chunk", {{"export_id", id}, {"offset", at}, {"length", std::min(chunk, total - at)}});
    if (!r.ok()) return "";  // restarted: exports are removed on restart
    if (r->payload.size() != 1 || r->payload[0].empty()) {
      ledger->Fail("export " + id + ": empty chunk at offset " + std::to_string(at));
      return "";
    }
    h.Update(r->payload[0]);
    at += r->payload[0].size();
  }
  if (h.Hex() != desc.value("checksum", "")) {
    ledger->Fail("export " + id + ": downloaded bytes do not match its checksum");
    return "";
  }
  return h.Hex();
}

// The parts of a version document that never change once the version is acknowledged.
json Stable(const json& v) {
  json s;
  for (const char* k : {"version", "parent", "created_us", "author", "message", "session_id", "job_id", "points",
                        "T_map_session", "manifest"})
    if (v.contains(k)) s[k] = v[k];
  return s;
}

// Order-independent fingerprint of a cloud's positions.
uint64_t PointsHash(const PointCloud& c) {
  uint64_t sum = 0;
  for (const auto& p : c.points) {
    proto::Fnv1a64 h;
    h.Update(p.data(), 3 * sizeof(float));
    sum += h.Digest() | 1u;
  }
  return sum ^ c.size();
}

int Run(const Options& opt) {
  Ledger ledger;
  std::string root = opt.dir;
  if (root.empty()) {
    char tmpl[] = "/tmp/mapkeep_soak_XXXXXX";
    root = mkdtemp(tmpl);
  }
  fs::create_directories(root);
  const std::string store = root + "/store", config = root + "/mapkeepd.json";
  const int port = FreePort(), events_port = FreePort();
  const std::string endpoint = "tcp://127.0.0.1:" + std::to_string(port);
  const uint64_t chunk_bytes = 64 * 1024;
  std::ofstream(config) << json{
      {"store", store},
      {"backend", "store"},
      {"endpoints", {{"frontend", endpoint}, {"events", "tcp://127.0.0.1:" + std::to_string(events_port)}}},
      {"workers", 2},
      {"limits", {{"chunk_bytes", chunk_bytes}, {"min_free_disk_bytes", 0}, {"max_queued_jobs", 64}}},
      {"pipeline", {{"runner", "slow"}, {"stage_ms", 40}}},  // tests/daemon/slow_runner.h (mapkeepd_testnode)
      {"log", {{"file", root + "/mapkeepd.log"}, {"level", "warn"}}}}.dump(2);
  std::printf("soak: %d s, %d upload clients, kill -9 every %.0f-%.0f s, store %s\n", opt.seconds, opt.clients,
              opt.kill_min_s, opt.kill_max_s, store.c_str());
  std::fflush(stdout);

  Supervisor daemon(opt.daemon, config, root + "/mapkeepd.out", &ledger);
  if (!daemon.Start(endpoint)) return 1;
  {
    auto c = Connect(endpoint, "soak-admin", 3000);
    auto r = c->Call("create_map", {{"name", "site"}, {"tile_size_m", 20.0}});
    if (!r.ok()) { ledger.Fail("create_map: " + r.status().ToString()); return 1; }
  }

  const auto t0 = Clock::now();
  const auto load_end = t0 + std::chrono::seconds(opt.seconds);
  std::atomic<bool> stop_load{false}, stop_all{false};
  auto load_on = [&] { return !stop_load.load() && Clock::now() < load_end; };
  std::vector<std::thread> threads;

  // Robots: upload a fresh session, wait for its job, record the acknowledged version.
  for (int k = 0; k < opt.clients; ++k) {
    threads.emplace_back([&, k] {
      auto c = Connect(endpoint, "soak-robot-" + std::to_string(k), 2000);
      std::mt19937 rng(opt.seed * 7919u + static_cast<uint32_t>(k));
      for (int n = 0; load_on(); ++n) {
        std::string dir = testutil::MakeSessionDir(root + "/sessions", "r" + std::to_string(k) + "_" + std::to_string(n),
                                                   1 + static_cast<int>(rng() % 3), 500 + static_cast<int>(rng() % 2000),
                                                   rng());
        auto arch = proto::PackSessionDirectory(dir);
        fs::remove_all(dir);
        if (!arch.ok()) { ledger.Fail("pack: " + arch.status().ToString()); return; }
        int64_t job = 0;
        while (!stop_all.load()) {
          auto up = testutil::Upload(*c, "site", *arch, chunk_bytes);
          if (up.ok()) { job = up->job_id; break; }
          if (!Unavailable(up.status()) && up.status().ToString().find("RESOURCE_EXHAUSTED") == std::string::npos &&
              up.status().ToString().find("NOT_FOUND") == std::string::npos) {
            // NOT_FOUND: the upload was forgotten between a kill and a resume is not allowed —
            // acknowledged chunks are durable — so count it separately and let the check below see it.
            ledger.Fail("upload: " + up.status().ToString());
            break;
          }
          ledger.Count(Unavailable(up.status()) ? "upload_retries_unavailable" : "upload_retries_other");
          SleepMs(200);
        }
        if (!job) continue;
        ledger.AddJob(job);
        ledger.Count("uploads_committed");
        while (!stop_all.load()) {
          auto j = testutil::WaitJob(*c, job, 5000);
          if (!j.ok()) { SleepMs(200); continue; }
          const std::string st = (*j).value("state", "");
          if (st != "succeeded" && st != "failed" && st != "cancelled") continue;
          ledger.JobFinal(job, st);
          ledger.Count("jobs_" + st);
          if (st == "succeeded") {
            const uint32_t v = (*j).value("version", 0u);
            if (v == 0) { ledger.Fail("job " + std::to_string(job) + " succeeded without a version"); break; }
            for (int tries = 0; tries < 100 && !stop_all.load(); ++tries) {
              auto d = c->Call("show_version", {{"map", "site"}, {"version", v}});
              if (d.ok()) {
                if (d->result.value("job_id", int64_t{0}) != job)
                  ledger.Fail("version " + std::to_string(v) + " is not job " + std::to_string(job) + "'s");
                ledger.Ack(v, d->result);
                break;
              }
              SleepMs(200);
            }
          }
          break;
        }
      }
    });
  }

  // Status polling (an operator's dashboard) and live checks of final job states.
  threads.emplace_back([&] {
    auto c = Connect(endpoint, "soak-poller", 2000);
    std::mt19937 rng(opt.seed + 17);
    while (load_on()) {
      const char* verbs[] = {"stats", "list_jobs", "list_versions", "history", "job_status"};
      const char* verb = verbs[rng() % 5];
      json args = json::object();
      if (std::strcmp(verb, "list_versions") == 0 || std::strcmp(verb, "history") == 0) args["map"] = "site";
      int64_t job = 0;
      std::string final_state;
      if (std::strcmp(verb, "job_status") == 0) {
        auto jobs = ledger.jobs();
        if (jobs.empty()) continue;
        auto it = std::next(jobs.begin(), static_cast<long>(rng() % jobs.size()));
        job = it->first;
        final_state = it->second;
        args["job_id"] = job;
      }
      auto r = c->Call(verb, args);
      ledger.Count("polls");
      if (!r.ok()) {
        if (!Unavailable(r.status())) ledger.Fail(std::string(verb) + ": " + r.status().ToString());
        SleepMs(100);
        continue;
      }
      if (job && !final_state.empty() && r->result.value("state", "") != final_state)
        ledger.Fail("job " + std::to_string(job) + " was reported " + final_state + ", now " +
                    r->result.value("state", ""));
      SleepMs(20);
    }
  });

  // Exports of acknowledged versions: the same bytes every time.
  threads.emplace_back([&] {
    auto c = Connect(endpoint, "soak-exporter", 5000);
    std::mt19937 rng(opt.seed + 31);
    while (load_on()) {
      auto vs = ledger.AckedVersions();
      if (vs.empty()) { SleepMs(200); continue; }
      uint32_t v = vs[rng() % vs.size()];
      auto d = c->Call("export", {{"map", "site"}, {"version", v}, {"format", "pcd"}});
      if (!d.ok()) {
        if (!Unavailable(d.status())) ledger.Fail("export v" + std::to_string(v) + ": " + d.status().ToString());
        SleepMs(200);
        continue;
      }
      std::string sum = FetchExport(*c, d->result, chunk_bytes, &ledger);
      if (!sum.empty()) {
        ledger.ExportChecksum(v, sum);
        ledger.Count("exports");
      }
      SleepMs(300);
    }
  });

  // Rollbacks by an operator: the new version has its target's points.
  threads.emplace_back([&] {
    auto c = Connect(endpoint, "soak-operator", 5000);
    std::mt19937 rng(opt.seed + 47);
    while (load_on()) {
      SleepMs(2000 + static_cast<int>(rng() % 3000));
      auto vs = ledger.AckedVersions();
      if (vs.size() < 2) continue;
      uint32_t to = vs[rng() % vs.size()];
      auto r = c->Call("rollback", {{"map", "site"}, {"to_version", to}, {"message", "soak"}, {"author", "soak"}});
      if (!r.ok()) {
        if (!Unavailable(r.status())) ledger.Fail("rollback to " + std::to_string(to) + ": " + r.status().ToString());
        continue;
      }
      const uint32_t nv = r->result.value("version", 0u);
      auto d = c->Call("show_version", {{"map", "site"}, {"version", nv}});
      if (d.ok()) {
        ledger.Ack(nv, d->result, to);
        ledger.Count("rollbacks");
      }
    }
  });

  // Garbage: random multipart messages on a DEALER, random bytes on raw TCP connections.
  threads.emplace_back([&] {
    zmq::context_t ctx;
    std::mt19937 rng(opt.seed + 61);
    while (load_on()) {
      zmq::socket_t s(ctx, zmq::socket_type::dealer);
      s.set(zmq::sockopt::linger, 0);
      s.connect(endpoint);
      for (int m = 0; m < 20; ++m) {
        int frames = 1 + static_cast<int>(rng() % 6);
        for (int f = 0; f < frames; ++f) {
          std::string b(rng() % (f == 1 ? 64 : 4096), '\0');
          for (auto& ch : b) ch = static_cast<char>(rng());
          if (f == 0 && rng() % 2) b = "MAPKEEP1";
          if (f == 1 && rng() % 2) b = R"({"type":"upload_chunk","client":"g","seq":1,"upload_id":)" + b;
          (void)s.send(zmq::buffer(b), f + 1 < frames ? zmq::send_flags::sndmore | zmq::send_flags::dontwait
                                                      : zmq::send_flags::dontwait);
        }
      }
      ledger.Count("garbage_zmq_messages", 20);
      SleepMs(100);
    }
  });
  threads.emplace_back([&] {
    std::mt19937 rng(opt.seed + 73);
    while (load_on()) {
      int fd = socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      a.sin_port = htons(static_cast<uint16_t>(port));
      if (fd >= 0 && connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
        std::string b(rng() % 65536, '\0');
        for (auto& ch : b) ch = static_cast<char>(rng());
        if (rng() % 3 == 0 && b.size() > 10) { b[0] = static_cast<char>(0xff); b[9] = 0x7f; }  // a ZMTP-looking greeting
        (void)!send(fd, b.data(), b.size(), MSG_NOSIGNAL);
        ledger.Count("garbage_tcp_connections");
      }
      if (fd >= 0) close(fd);
      SleepMs(50);
    }
  });

  // RSS once a second; kill -9 and restart at random moments.
  std::vector<std::array<double, 3>> rss;  // t, pid, kB
  std::mt19937 krng(opt.seed + 89);
  std::uniform_real_distribution<double> kill_after(opt.kill_min_s, opt.kill_max_s);
  double next_kill = kill_after(krng), last_sample = -1;
  int last_report = 0;
  while (Clock::now() < load_end) {
    SleepMs(100);
    daemon.CheckAlive();
    double t = Now(t0);
    if (t - last_sample >= 1.0) {
      last_sample = t;
      pid_t p = daemon.pid();
      if (p > 0) rss.push_back({t, static_cast<double>(p), static_cast<double>(RssKb(p))});
    }
    if (daemon.pid() <= 0 || t >= next_kill) {
      if (daemon.pid() > 0) daemon.Stop(SIGKILL);
      if (!daemon.Start(endpoint)) break;
      next_kill = Now(t0) + kill_after(krng);
    }
    if (static_cast<int>(t) / 30 > last_report) {
      last_report = static_cast<int>(t) / 30;
      auto cnt = ledger.counts();
      std::printf("soak: %4.0f s  kills %d  committed %lld  succeeded %lld  exports %lld  rollbacks %lld  rss %.0f MB\n", t,
                  daemon.kills(), static_cast<long long>(cnt["uploads_committed"]),
                  static_cast<long long>(cnt["jobs_succeeded"]), static_cast<long long>(cnt["exports"]),
                  static_cast<long long>(cnt["rollbacks"]), rss.empty() ? 0.0 : rss.back()[2] / 1024.0);
      std::fflush(stdout);
    }
  }
  // Drain: no new work; in-flight uploads and jobs finish on a daemon that stays up.
  stop_load = true;
  if (daemon.pid() <= 0) daemon.Start(endpoint);
  auto drain_end = Clock::now() + std::chrono::seconds(120);
  std::thread drain_stop([&] {
    while (Clock::now() < drain_end && !stop_all.load()) SleepMs(100);
    stop_all = true;
  });
  for (auto& t : threads) t.join();
  stop_all = true;
  drain_stop.join();
  daemon.CheckAlive();
  // Every job the store knows must reach a final state.
  {
    auto c = Connect(endpoint, "soak-final", 3000);
    for (int i = 0; i < 600; ++i) {
      auto q = c->Call("list_jobs", {{"state", "queued"}});
      auto r = c->Call("list_jobs", {{"state", "running"}});
      if (q.ok() && r.ok() && q->result["jobs"].empty() && r->result["jobs"].empty()) break;
      SleepMs(100);
    }
  }
  const int term_status = daemon.Stop(SIGTERM);
  if (!(WIFEXITED(term_status) && WEXITSTATUS(term_status) == 0))
    ledger.Fail("mapkeepd did not exit cleanly on SIGTERM (wait status " + std::to_string(term_status) + ")");

  // ---- offline checks ----
  size_t versions_checked = 0, exports_checked = 0, rollbacks_checked = 0, jobs_total = 0;
  {
    auto st = storage::MapStore::Open(store);
    if (!st.ok()) {
      ledger.Fail("store does not open: " + st.status().ToString());
    } else {
      auto fsck = (*st)->Fsck(true);
      if (!fsck.ok()) ledger.Fail("fsck: " + fsck.status().ToString());
      else
        for (const auto& e : fsck->errors) ledger.Fail("fsck: " + e);
      for (const auto& [v, target] : ledger.rollbacks()) {
        auto a = (*st)->ReadVersion("site", v), b = (*st)->ReadVersion("site", target);
        if (!a.ok() || !b.ok()) { ledger.Fail("rollback version " + std::to_string(v) + " unreadable"); continue; }
        if (PointsHash(*a) != PointsHash(*b))
          ledger.Fail("rollback version " + std::to_string(v) + " differs from its target " + std::to_string(target));
        ++rollbacks_checked;
      }
    }
  }
  auto backend = daemon::OpenStoreBackend(store, json::object());
  if (!backend.ok()) {
    ledger.Fail("store backend does not open: " + backend.status().ToString());
  } else {
    auto& b = **backend;
    for (const auto& [v, doc] : ledger.acked()) {
      auto now = b.ShowVersion("site", v);
      if (!now.ok()) { ledger.Fail("acknowledged version " + std::to_string(v) + " lost: " + now.status().ToString()); continue; }
      if (Stable(*now) != Stable(doc))
        ledger.Fail("acknowledged version " + std::to_string(v) + " changed: " + Stable(doc).dump() + " -> " +
                    Stable(*now).dump());
      ++versions_checked;
    }
    for (const auto& [v, sum] : ledger.exports()) {
      std::string out = root + "/final_export.pcd";
      auto e = b.Export("site", v, std::nullopt, out);
      std::ifstream f(out, std::ios::binary);
      std::error_code ec;
      std::string bytes(static_cast<size_t>(fs::file_size(out, ec)), '\0');
      if (ec) bytes.clear();
      f.read(bytes.data(), static_cast<std::streamsize>(bytes.size()));
      if (!e.ok() || proto::Fnv1a64Hex(bytes) != sum)
        ledger.Fail("export of acknowledged version " + std::to_string(v) + " differs after the soak");
      ++exports_checked;
    }
    JobQuery q;
    q.limit = 1000000;
    auto jobs = b.ListJobs(q);
    if (!jobs.ok()) {
      ledger.Fail("list jobs: " + jobs.status().ToString());
    } else {
      jobs_total = jobs->size();
      std::map<int64_t, std::string> final_state;
      for (const auto& j : *jobs) {
        final_state[j.id] = j.state;
        if (!IsTerminalJobState(j.state)) ledger.Fail("job " + std::to_string(j.id) + " left " + j.state);
        // Every session of the mix is valid and nobody cancels: a failed job is a daemon bug.
        if (j.state == "failed") ledger.Fail("job " + std::to_string(j.id) + " failed: " + j.error);
      }
      for (const auto& [id, seen] : ledger.jobs()) {
        auto it = final_state.find(id);
        if (it == final_state.end()) { ledger.Fail("job " + std::to_string(id) + " lost"); continue; }
        if (!seen.empty() && it->second != seen)
          ledger.Fail("job " + std::to_string(id) + " was reported " + seen + ", store says " + it->second);
      }
      auto versions = b.ListVersions("site");
      std::map<int64_t, int> per_job;
      if (versions.ok())
        for (const auto& v : (*versions)["versions"]) {
          int64_t jid = v.value("job_id", int64_t{0});
          if (jid) ++per_job[jid];
        }
      for (const auto& j : *jobs) {
        const int n = per_job.count(j.id) ? per_job[j.id] : 0;
        if (j.state == kJobSucceeded && n != 1)
          ledger.Fail("succeeded job " + std::to_string(j.id) + " made " + std::to_string(n) + " versions");
        if (j.state != kJobSucceeded && n != 0)
          ledger.Fail(j.state + " job " + std::to_string(j.id) + " made " + std::to_string(n) + " versions");
      }
    }
  }

  // ---- RSS ----
  double peak_kb = 0;
  std::map<int, double> peak_per_life;
  int life = 0;
  double last_pid = -1;
  for (const auto& s : rss) {
    if (s[1] != last_pid) { ++life; last_pid = s[1]; }
    peak_kb = std::max(peak_kb, s[2]);
    peak_per_life[life] = std::max(peak_per_life[life], s[2]);
  }
  if (peak_kb / 1024.0 > opt.max_rss_mb)
    ledger.Fail("mapkeepd RSS reached " + std::to_string(peak_kb / 1024.0) + " MB (limit " +
                std::to_string(opt.max_rss_mb) + " MB)");
  if (!opt.rss_csv.empty()) {
    std::ofstream f(opt.rss_csv);
    f << "t_s,pid,rss_kb\n";
    for (const auto& s : rss) f << s[0] << "," << static_cast<long>(s[1]) << "," << static_cast<long>(s[2]) << "\n";
  }

  auto cnt = ledger.counts();
  auto failures = ledger.failures();
  json report = {{"seconds", opt.seconds},
                 {"upload_clients", opt.clients},
                 {"daemon_starts", daemon.starts()},
                 {"kill9", daemon.kills()},
                 {"counts", cnt},
                 {"jobs_in_store", jobs_total},
                 {"acknowledged_versions_checked", versions_checked},
                 {"exports_checked", exports_checked},
                 {"rollbacks_checked", rollbacks_checked},
                 {"rss_samples", rss.size()},
                 {"rss_peak_mb", peak_kb / 1024.0},
                 {"rss_first_mb", rss.empty() ? 0.0 : rss.front()[2] / 1024.0},
                 {"rss_last_mb", rss.empty() ? 0.0 : rss.back()[2] / 1024.0},
                 {"failures", failures}};
  json lives = json::array();
  for (const auto& [l, p] : peak_per_life) lives.push_back(p / 1024.0);
  report["rss_peak_mb_per_daemon_life"] = lives;
  if (!opt.report.empty()) std::ofstream(opt.report) << report.dump(2) << "\n";
  std::printf("%s\n", report.dump(2).c_str());
  std::printf("soak: %s (%zu failures)\n", failures.empty() ? "PASSED" : "FAILED", failures.size());
  if (failures.empty() && !opt.keep && opt.dir.empty()) fs::remove_all(root);
  return failures.empty() ? 0 : 1;
}

}  // namespace
}  // namespace mapkeep::soak

int main(int argc, char** argv) {
  mapkeep::soak::Options o;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) { std::fprintf(stderr, "mapkeep_soak: %s needs a value\n", a.c_str()); std::exit(2); }
      return argv[++i];
    };
    if (a == "--seconds") o.seconds = std::stoi(next());
    else if (a == "--clients") o.clients = std::stoi(next());
    else if (a == "--kill-min") o.kill_min_s = std::stod(next());
    else if (a == "--kill-max") o.kill_max_s = std::stod(next());
    else if (a == "--seed") o.seed = static_cast<uint32_t>(std::stoul(next()));
    else if (a == "--max-rss-mb") o.max_rss_mb = std::stod(next());
    else if (a == "--rss-csv") o.rss_csv = next();
    else if (a == "--report") o.report = next();
    else if (a == "--dir") o.dir = next();
    else if (a == "--daemon") o.daemon = next();
    else if (a == "--keep") o.keep = true;
    else {
      std::fprintf(stderr, "usage: mapkeep_soak [--seconds N] [--clients N] [--kill-min S] [--kill-max S] [--seed N]\n"
                           "                    [--max-rss-mb M] [--rss-csv FILE] [--report FILE] [--dir DIR]\n"
                           "                    [--daemon PATH] [--keep]\n");
      return 2;
    }
  }
  if (o.kill_min_s <= 0 || o.kill_max_s < o.kill_min_s || o.seconds <= 0 || o.clients <= 0) {
    std::fprintf(stderr, "mapkeep_soak: need --seconds > 0, --clients > 0, 0 < --kill-min <= --kill-max\n");
    return 2;
  }
  if (o.daemon.empty()) {
    // Next to this binary's build tree: <build>/tests/soak/mapkeep_soak ->
    // <build>/tests/daemon/mapkeepd_testnode (mapkeepd + the slow runner double).
    std::error_code ec;
    auto self = std::filesystem::read_symlink("/proc/self/exe", ec);
    o.daemon = (self.parent_path().parent_path() / "daemon" / "mapkeepd_testnode").string();
  }
  if (!std::filesystem::exists(o.daemon)) {
    std::fprintf(stderr, "mapkeep_soak: %s not found (give --daemon PATH)\n", o.daemon.c_str());
    return 2;
  }
  signal(SIGPIPE, SIG_IGN);
  return mapkeep::soak::Run(o);
}
