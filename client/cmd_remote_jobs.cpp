// Remote job and server commands: jobs, job ID [--follow], cancel ID, stats.

#include <chrono>
#include <cstdio>
#include <thread>

#include "client/cmd_remote_client.h"

namespace mapkeep::cli {

using nlohmann::json;

namespace {

std::string Pct(double f) {
  char b[16];
  std::snprintf(b, sizeof b, "%.0f%%", 100.0 * f);
  return b;
}

void PrintJob(const json& j) {
  std::printf("job %lld  map %s  %s", static_cast<long long>(j.value("job_id", int64_t{0})), j.value("map", "").c_str(),
              j.value("state", "").c_str());
  if (!j.value("stage", "").empty()) std::printf("  stage %s %s", j.value("stage", "").c_str(), Pct(j.value("progress", 0.0)).c_str());
  if (j.value("version", 0) > 0) std::printf("  -> version %d", j.value("version", 0));
  std::printf("  attempts %d", j.value("attempts", 0));
  if (!j.value("error", "").empty()) std::printf("\n  error: %s", j.value("error", "").c_str());
  std::printf("\n");
}

bool Terminal(const std::string& s) { return s == "succeeded" || s == "failed" || s == "cancelled"; }

}  // namespace

/// Follows a job until it ends: live stage progress from the PUB events, a job_status poll
/// after any silence (events are lossy; the job table is the truth). Exit 0 when it succeeded.
int FollowJob(const Globals& g, proto::Client& c, int64_t job_id) {
  auto hello = c.Call("hello", {{"version", "0.1.0"}});
  if (!hello.ok()) return PrintError(g, hello.status());
  std::string events = hello->result.value("events_endpoint", "");
  auto opts = RemoteOptions(g);
  std::unique_ptr<proto::EventSubscriber> sub;
  if (!events.empty() && opts.ok()) {
    auto s = proto::EventSubscriber::Connect(events, {"job/" + std::to_string(job_id) + "/"}, *opts);
    if (s.ok()) sub = std::move(*s);
  }
  ProgressBar bar(g, "job " + std::to_string(job_id));
  json last;
  auto poll = [&]() -> Status {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, c.Call("job_status", {{"job_id", job_id}}));
    last = r.result;
    return Status::Ok();
  };
  if (auto st = poll(); !st.ok()) return PrintError(g, st);
  std::string printed_stage;
  while (!Terminal(last.value("state", ""))) {
    std::optional<proto::Event> e;
    if (sub) e = sub->Next(1000);
    if (e && e->type == "job") {
      for (const char* k : {"state", "stage", "progress", "error"})
        if (e->body.contains(k)) last[k] = e->body[k];
    } else {
      if (!sub) std::this_thread::sleep_for(std::chrono::milliseconds(500));  // polling interval without events
      if (auto st = poll(); !st.ok()) return PrintError(g, st);
    }
    std::string stage = last.value("stage", "");
    bar.Update(last.value("progress", 0.0), stage);
    if (!g.json && !g.quiet && stage != printed_stage && !stage.empty()) {
      printed_stage = stage;
      std::fprintf(stderr, "  stage %s\n", stage.c_str());
    }
  }
  bar.Finish();
  if (auto st = poll(); !st.ok()) return PrintError(g, st);
  if (g.json) PrintJson(last);
  else PrintJob(last);
  return last.value("state", "") == "succeeded" ? 0 : 1;
}

namespace {

struct JobsOpts {
  std::string map, state;
  int limit = 50;
};

int RunJobs(const JobsOpts& o, const Globals& g) {
  auto c = ConnectRemote(g);
  if (!c.ok()) return PrintError(g, c.status());
  json a = {{"limit", o.limit}};
  if (!o.map.empty()) a["map"] = o.map;
  if (!o.state.empty()) a["state"] = o.state;
  auto r = (*c)->Call("list_jobs", a);
  if (!r.ok()) return PrintError(g, r.status());
  if (g.json) {
    PrintJson(r->result);
    return 0;
  }
  Table t({"job", "map", "state", "stage", "progress", "version", "attempts", "owner", "error"});
  for (const auto& j : r->result["jobs"]) {
    t.Row({std::to_string(j.value("job_id", int64_t{0})), j.value("map", ""), j.value("state", ""), j.value("stage", ""),
           Pct(j.value("progress", 0.0)), std::to_string(j.value("version", 0)), std::to_string(j.value("attempts", 0)),
           j.value("owner", ""), j.value("error", "").substr(0, 60)});
  }
  t.Print();
  return 0;
}

struct JobOpts {
  int64_t id = 0;
  bool follow = false;
};

int RunJob(const JobOpts& o, const Globals& g) {
  auto c = ConnectRemote(g);
  if (!c.ok()) return PrintError(g, c.status());
  if (o.follow) return FollowJob(g, **c, o.id);
  auto r = (*c)->Call("job_status", {{"job_id", o.id}});
  if (!r.ok()) return PrintError(g, r.status());
  if (g.json) PrintJson(r->result);
  else PrintJob(r->result);
  return 0;
}

int RunCancel(int64_t id, const Globals& g) {
  auto c = ConnectRemote(g);
  if (!c.ok()) return PrintError(g, c.status());
  auto r = (*c)->Call("cancel_job", {{"job_id", id}});
  if (!r.ok()) return PrintError(g, r.status());
  if (g.json) PrintJson(r->result);
  else PrintJob(r->result);
  return 0;
}

int RunStats(const Globals& g) {
  auto c = ConnectRemote(g);
  if (!c.ok()) return PrintError(g, c.status());
  auto r = (*c)->Call("stats");
  if (!r.ok()) return PrintError(g, r.status());
  if (g.json) {
    PrintJson(r->result);
    return 0;
  }
  const json& s = r->result;
  Table t({"what", "value"});
  t.Row({"uptime", std::to_string(static_cast<int64_t>(s.value("uptime_s", 0.0))) + " s"});
  t.Row({"requests", std::to_string(s.value("requests", 0))});
  t.Row({"errors", std::to_string(s.value("errors", 0))});
  t.Row({"workers (busy)", std::to_string(s.value("workers", 0)) + " (" + std::to_string(s.value("busy_workers", 0)) + ")"});
  t.Row({"queue depth", std::to_string(s.value("queue_depth", 0))});
  for (auto it = s["jobs"].begin(); it != s["jobs"].end(); ++it) t.Row({"jobs " + it.key(), it.value().dump()});
  t.Row({"open uploads", std::to_string(s.value("uploads_open", 0))});
  t.Row({"free disk", HumanBytes(s.value("free_disk_bytes", 0.0))});
  t.Row({"encryption", s.value("curve", false) ? "CURVE" : "none (loopback only)"});
  t.Print();
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* jobs = app.add_subcommand("jobs", "list mapkeepd's jobs (--server)");
  jobs->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  auto jo = std::make_shared<JobsOpts>();
  jobs->add_option("--map", jo->map, "only this map");
  jobs->add_option("--state", jo->state, "queued, running, succeeded, failed or cancelled");
  jobs->add_option("--limit", jo->limit, "newest N")->capture_default_str();
  jobs->callback([jo, &g] { Exit(RunJobs(*jo, g)); });

  auto* job = app.add_subcommand("job", "show one job (--follow: live stage progress)");
  job->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  auto o = std::make_shared<JobOpts>();
  job->add_option("id", o->id, "job id")->required();
  job->add_flag("--follow", o->follow, "follow until the job ends");
  job->callback([o, &g] { Exit(RunJob(*o, g)); });

  auto* cancel = app.add_subcommand("cancel", "cancel a queued or running job (operator)");
  cancel->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  auto cid = std::make_shared<int64_t>(0);
  cancel->add_option("id", *cid, "job id")->required();
  cancel->callback([cid, &g] { Exit(RunCancel(*cid, g)); });

  auto* stats = app.add_subcommand("stats", "mapkeepd's counters: requests, jobs, queue, disk");
  stats->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  stats->callback([&g] { Exit(RunStats(g)); });
}
const Registration kReg("remote-02-jobs", Setup);

}  // namespace
}  // namespace mapkeep::cli
