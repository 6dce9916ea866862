// mapkeep demo [--keep DIR]: the whole system on a simulated site, one step after the other:
// simulate a 3-epoch block site; start mapkeepd on an embedded store in the demo directory;
// upload the epochs as a robot would (the real `mapkeep upload` / `mapkeep job --follow`
// commands, run as child processes so that the demo shows what a user types); print the
// version history and change counts; evaluate every version against the simulator's ground
// truth; write BEV renders of each version; stop the server.

// GCC 12 at -O3 reports a false "potential null pointer dereference" inside nlohmann's
// inlined string accessors in this file; the accessed values are checked before use.
#pragma GCC diagnostic ignored "-Wnull-dereference"

#include <netinet/in.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <memory>
#include <random>
#include <thread>

#include "client/cli.h"
#include "client/cmd_simulate.h"

namespace mapkeep::cli {
namespace {

struct DemoOptions {
  std::string keep;  // keep everything in this directory (else a temporary one, removed)
};

/// What the steps share.
struct DemoContext {
  const Globals* g = nullptr;
  std::string dir;             // working directory of the demo
  std::string sessions_dir;    // dir/sites/block: epoch_00, epoch_01, ...
  SimulateSummary site;        // filled by StepSimulate
  std::string self_exe;        // this mapkeep binary
  std::string server;          // tcp://127.0.0.1:PORT of the demo's mapkeepd
  pid_t server_pid = -1;
  std::vector<uint32_t> versions;  // committed by the uploads, in epoch order
  nlohmann::json report = nlohmann::json::object();  // --json: one entry per step
};

using StepFn = std::function<Status(DemoContext&)>;
struct Step {
  const char* name;
  StepFn fn;
};

// ---- step 1: a simulated block site, three epochs months apart ----
Status StepSimulate(DemoContext& ctx) {
  SimulateOptions o;
  o.preset = "block";
  o.seed = 42;
  o.epochs = 3;
  o.scans = 30;
  o.surface_spacing_m = 0.2;
  o.out = ctx.sessions_dir;
  Globals quiet = *ctx.g;
  quiet.json = true;  // no progress bar inside; the demo prints its own summary
  MAPKEEP_ASSIGN_OR_RETURN(ctx.site, SimulateSite(o, quiet));
  if (ctx.g->json) {
    ctx.report["simulate"] = SimulateSummaryJson(ctx.site);
  } else {
    PrintSimulateSummary(ctx.site, *ctx.g);
  }
  return Status::Ok();
}

// ---- helpers: child processes ----
std::string Quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

struct Output {
  int code = -1;
  std::string out;
};

// Runs this mapkeep binary with `args` (already quoted), capturing stdout; stderr passes
// through (progress bars) unless quiet.
Output RunSelf(const DemoContext& ctx, const std::string& args, bool show_command = true) {
  const std::string cmd = Quote(ctx.self_exe) + " --server " + ctx.server + " " + args;
  if (show_command && !ctx.g->json) std::cout << "$ mapkeep --server " << ctx.server << " " << args << "\n";
  Output o;
  FILE* p = popen((cmd + (ctx.g->json ? " 2>/dev/null" : "")).c_str(), "r");
  if (!p) return o;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = fread(buf.data(), 1, buf.size(), p)) > 0) o.out.append(buf.data(), n);
  const int st = pclose(p);
  o.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return o;
}

Result<nlohmann::json> RunSelfJson(const DemoContext& ctx, const std::string& args) {
  Output o = RunSelf(ctx, args + " --json", false);
  auto j = nlohmann::json::parse(o.out, nullptr, false);
  if (j.is_discarded()) return Status::Internal("mapkeep " + args + ": no JSON output (exit " + std::to_string(o.code) + ")");
  if (o.code != 0 || j.contains("error"))
    return Status::FailedPrecondition("mapkeep " + args + ": " + (j.contains("error") ? j["error"].dump() : o.out));
  return j;
}

int FreeLoopbackPort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return 0;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  int port = 0;
  if (bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0)
    port = ntohs(a.sin_port);
  close(fd);
  return port;
}

std::string FindMapkeepd(const std::string& self_exe) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::path(self_exe).parent_path();
  for (const fs::path& p : {dir / "mapkeepd", dir / ".." / "daemon" / "mapkeepd"}) {
    std::error_code ec;
    if (fs::is_regular_file(p, ec)) return fs::weakly_canonical(p, ec).string();
  }
  return "";
}

// ---- step 2: mapkeepd on an embedded store in the demo directory ----
Status StepStartServer(DemoContext& ctx) {
  namespace fs = std::filesystem;
  std::error_code ec;
  ctx.self_exe = fs::read_symlink("/proc/self/exe", ec).string();
  if (ctx.self_exe.empty()) return Status::Internal("cannot find this executable (/proc/self/exe)");
  const std::string daemon = FindMapkeepd(ctx.self_exe);
  if (daemon.empty())
    return Status::NotFound("mapkeepd not found next to " + ctx.self_exe + " (build it: scripts/setup)");
  const int port = FreeLoopbackPort(), events = FreeLoopbackPort();
  if (port == 0 || events == 0 || port == events) return Status::IoError("no free loopback port");
  ctx.server = "tcp://127.0.0.1:" + std::to_string(port);
  const std::string store_dir = (fs::path(ctx.dir) / "store").string();
  nlohmann::json config = {
      {"store", store_dir},
      {"backend", "store"},
      {"endpoints", {{"frontend", ctx.server}, {"events", "tcp://127.0.0.1:" + std::to_string(events)}}},
      {"workers", 2},
      {"pipeline", {{"runner", "pipeline"}}},
      {"log", {{"file", (fs::path(ctx.dir) / "mapkeepd.log").string()}, {"level", "info"}}}};
  const std::string config_path = (fs::path(ctx.dir) / "mapkeepd.json").string();
  {
    std::ofstream f(config_path);
    f << config.dump(2) << "\n";
    if (!f) return Status::IoError(config_path + ": cannot write the server config");
  }
  const std::string console = (fs::path(ctx.dir) / "mapkeepd.console").string();
  std::cout.flush();
  std::fflush(stdout);
  std::fflush(stderr);
  const pid_t pid = fork();
  if (pid < 0) return Status::IoError("fork failed");
  if (pid == 0) {
    FILE* f = std::freopen(console.c_str(), "w", stdout);
    if (f) std::freopen(console.c_str(), "a", stderr);
    execl(daemon.c_str(), daemon.c_str(), "--config", config_path.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  ctx.server_pid = pid;
  if (!ctx.g->json)
    std::cout << "mapkeepd (pid " << pid << ") on " << ctx.server << ", store " << store_dir
              << "\n";
  // Ready when it answers a stats request (finite wait).
  for (int i = 0; i < 100; ++i) {
    int st = 0;
    if (waitpid(pid, &st, WNOHANG) == pid) {
      ctx.server_pid = -1;
      return Status::Internal("mapkeepd exited at start; see " + console);
    }
    auto r = RunSelfJson(ctx, "stats");
    if (r.ok()) return Status::Ok();
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  return Status::Internal("mapkeepd did not answer within 20 s; see " + console);
}

// ---- step 3: a map, and each epoch uploaded as a robot would ----
Status StepUpload(DemoContext& ctx) {
  namespace fs = std::filesystem;
  auto created = RunSelf(ctx, "create-map block --tile-size 25");
  if (!ctx.g->json) std::cout << created.out;
  if (created.code != 0) return Status::Internal("create-map failed (exit " + std::to_string(created.code) + ")");
  nlohmann::json jobs = nlohmann::json::array();
  // The uploads go by a robot's name (the client name mapkeepd records as each version's
  // author; with CURVE it is the key's allow-list name).
  setenv("MAPKEEP_CLIENT_NAME", "robot-01", 1);
  if (!ctx.g->json) std::cout << "\nuploading as robot-01 (MAPKEEP_CLIENT_NAME)\n";
  for (int e = 0; e < 3; ++e) {
    char name[16];
    std::snprintf(name, sizeof(name), "epoch_%02d", e);
    const std::string dir = (fs::path(ctx.sessions_dir) / name).string();
    if (!ctx.g->json) std::cout << "\n";
    auto up = RunSelf(ctx, "upload --map block --follow " + Quote(dir));
    if (!ctx.g->json) std::cout << up.out;
    auto list = RunSelfJson(ctx, "jobs");
    if (!list.ok()) return list.status();
    // The newest job of the map tells how the upload ended.
    nlohmann::json last;
    const nlohmann::json& arr = list->contains("jobs") ? (*list)["jobs"] : *list;
    for (const auto& j : arr)
      if (last.is_null() || j.value("job_id", int64_t{0}) > last.value("job_id", int64_t{0})) last = j;
    jobs.push_back(last);
    if (last.value("state", std::string()) != "succeeded")
      return Status::FailedPrecondition(std::string(name) + ": job ended " + last.value("state", std::string("?")) +
                                        ": " + last.value("error", std::string("")));
    if (last.contains("version") && last["version"].is_number_unsigned())
      ctx.versions.push_back(last["version"].get<uint32_t>());
  }
  ctx.report["jobs"] = jobs;
  return Status::Ok();
}

// ---- step 4: history, change counts and a diff ----
Status StepHistory(DemoContext& ctx) {
  auto versions = RunSelf(ctx, "versions block");
  if (!ctx.g->json) std::cout << versions.out << "\n";
  if (versions.code != 0) return Status::Internal("versions failed");
  auto vj = RunSelfJson(ctx, "versions block");
  if (!vj.ok()) return vj.status();
  ctx.report["versions"] = *vj;
  if (ctx.versions.empty()) {
    const nlohmann::json& arr = vj->contains("versions") ? (*vj)["versions"] : *vj;
    for (const auto& v : arr)
      if (v.contains("version")) ctx.versions.push_back(v["version"].get<uint32_t>());
  }
  if (ctx.versions.size() >= 2) {
    const std::string a = std::to_string(ctx.versions[ctx.versions.size() - 2]);
    const std::string b = std::to_string(ctx.versions.back());
    auto diff = RunSelf(ctx, "diff block " + a + " " + b);
    if (!ctx.g->json) std::cout << diff.out;
  }
  return Status::Ok();
}

// ---- step 5: every version against the simulator's truth, and a BEV render of each ----
Status StepEvaluate(DemoContext& ctx) {
  namespace fs = std::filesystem;
  const fs::path renders = fs::path(ctx.dir) / "renders";
  std::error_code ec;
  fs::create_directories(renders, ec);
  Table t({"version", "epoch", "points", "removed_residue", "added_coverage", "unobserved_kept", "render"});
  nlohmann::json evals = nlohmann::json::array();
  for (size_t k = 0; k < ctx.versions.size() && k < 3; ++k) {
    const std::string v = std::to_string(ctx.versions[k]);
    const std::string pcd = (fs::path(ctx.dir) / ("version_" + v + ".pcd")).string();
    auto ex = RunSelfJson(ctx, "export block --version " + v + " --out " + Quote(pcd));
    if (!ex.ok()) return ex.status();
    char epoch[16];
    std::snprintf(epoch, sizeof(epoch), "epoch_%02zu", k);
    const std::string epoch_dir = (fs::path(ctx.sessions_dir) / epoch).string();
    std::string residue = "-", added = "-", kept = "-";
    nlohmann::json ej;
    if (k > 0) {
      char prev[16];
      std::snprintf(prev, sizeof(prev), "epoch_%02zu", k - 1);
      const std::string prior_pcd =
          (fs::path(ctx.dir) / ("version_" + std::to_string(ctx.versions[k - 1]) + ".pcd")).string();
      auto r = RunSelfJson(ctx, "evaluate --map " + Quote(pcd) + " --changes " + Quote(epoch_dir) + " --prior " +
                                    Quote(prior_pcd) + " --prior-gt " +
                                    Quote((fs::path(ctx.sessions_dir) / prev).string()));
      if (r.ok()) {
        ej = *r;
        auto num = [&](const char* key) {
          char b[32];
          if (!ej.contains(key) || !ej[key].is_number()) return std::string("-");
          std::snprintf(b, sizeof(b), "%.3f", ej[key].get<double>());
          return std::string(b);
        };
        residue = num("removed_residue");
        added = num("added_coverage");
        kept = num("unobserved_kept");
      } else {
        ej = {{"error", r.status().message()}};
      }
    }
    const std::string png = (renders / ("version_" + v + ".png")).string();
    // The first version is the first session as committed (no change classes yet).
    auto rr = RunSelf(ctx, "render " + Quote(pcd) + " --out " + Quote(png) + " --color " +
                               (k == 0 ? "height" : "change") + " --title " + Quote("version " + v),
                      false);
    evals.push_back({{"version", ctx.versions[k]}, {"epoch", k}, {"export", *ex}, {"changes", ej},
                     {"render", rr.code == 0 ? png : ""}});
    t.Row({v, std::to_string(k), ex->contains("points") ? (*ex)["points"].dump() : "?", residue, added, kept,
           rr.code == 0 ? png : "(render failed)"});
  }
  ctx.report["evaluation"] = evals;
  if (!ctx.g->json) {
    std::cout << "\nquality of each version against the simulator's ground truth (docs/metrics.md section 4):\n";
    t.Print();
  }
  return Status::Ok();
}

// ---- step 6: stop mapkeepd cleanly (SIGTERM) ----
Status StopServer(DemoContext& ctx) {
  if (ctx.server_pid <= 0) return Status::Ok();
  kill(ctx.server_pid, SIGTERM);
  for (int i = 0; i < 150; ++i) {
    int st = 0;
    if (waitpid(ctx.server_pid, &st, WNOHANG) == ctx.server_pid) {
      ctx.server_pid = -1;
      return Status::Ok();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  kill(ctx.server_pid, SIGKILL);
  waitpid(ctx.server_pid, nullptr, 0);
  ctx.server_pid = -1;
  return Status::Internal("mapkeepd did not stop within 30 s of SIGTERM (killed)");
}

const Step kSteps[] = {
    {"simulate a 3-epoch block site", StepSimulate},
    {"start mapkeepd on an embedded store", StepStartServer},
    {"upload the epochs as a robot would", StepUpload},
    {"version history and changes", StepHistory},
    {"evaluate and render every version", StepEvaluate},
    {"stop mapkeepd", StopServer},
};

std::string MakeTempDir() {
  std::error_code ec;
  const auto base = std::filesystem::temp_directory_path(ec);
  std::random_device rd;
  for (int i = 0; i < 100; ++i) {
    const auto p = base / ("mapkeep-demo-" + std::to_string(rd()));
    if (std::filesystem::create_directory(p, ec)) return p.string();
  }
  return "";
}

int RunDemo(const DemoOptions& o, const Globals& g) {
  DemoContext ctx;
  ctx.g = &g;
  const bool temporary = o.keep.empty();
  ctx.dir = temporary ? MakeTempDir() : o.keep;
  if (ctx.dir.empty()) return PrintError(g, Status::IoError("cannot create a temporary directory"));
  std::error_code ec;
  std::filesystem::create_directories(ctx.dir, ec);
  ctx.sessions_dir = (std::filesystem::path(ctx.dir) / "sites" / "block").string();
  int code = 0;
  int n = 0;
  for (const Step& step : kSteps) {
    ++n;
    if (!g.json)
      std::cout << "== step " << n << "/" << std::size(kSteps) << ": " << step.name << " ==\n";
    const Status st = step.fn(ctx);
    if (!st.ok()) {
      code = PrintError(g, st.WithContext(step.name));
      (void)StopServer(ctx);
      break;
    }
    if (!g.json) std::cout << "\n";
  }
  if (g.json) {
    ctx.report["dir"] = ctx.dir;
    ctx.report["kept"] = !temporary;
    ctx.report["ok"] = code == 0;
    PrintJson(ctx.report);
  } else if (!temporary) {
    std::cout << "demo files kept in " << ctx.dir << "\n";
  }
  if (temporary) std::filesystem::remove_all(ctx.dir, ec);
  return code;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("demo", "run the demo on a simulated site (temporary directory)");
  auto o = std::make_shared<DemoOptions>();
  cmd->add_option("--keep", o->keep, "keep the demo's files in DIR");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] { Exit(RunDemo(*o, g)); });
}

const Registration kReg("demo", Setup);

}  // namespace
}  // namespace mapkeep::cli
