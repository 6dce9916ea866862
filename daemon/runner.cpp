#include "daemon/runner.h"

#include <chrono>
#include <filesystem>
#include <thread>

#include "proto/session_archive.h"

namespace mapkeep::daemon {
namespace fs = std::filesystem;

namespace {

// ingest: unpack and validate the archive (session.json present, paths safe).
Status Ingest(JobContext& ctx, std::string* session_dir) {
  ctx.Progress("ingest", 0.0);
  *session_dir = ctx.work_dir + "/session";
  MAPKEEP_RETURN_IF_ERROR(proto::UnpackArchiveFile(ctx.session_archive, *session_dir));
  if (!fs::exists(*session_dir + "/session.json") && !fs::exists(*session_dir + "/map.ply") &&
      !fs::exists(*session_dir + "/map.pcd"))
    return Status::InvalidArgument("session has neither session.json nor a map file");
  ctx.Progress("ingest", 1.0);
  return Status::Ok();
}

Status CommitOnce(JobContext& ctx, const std::string& session_dir) {
  ctx.Progress("commit", 0.0);
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t existing, ctx.backend->VersionOfJob(ctx.job.map, ctx.job.id));
  if (existing != 0) {
    ctx.version = existing;  // committed before a crash: exactly once
    ctx.result["recovered_commit"] = true;
  } else {
    MAPKEEP_ASSIGN_OR_RETURN(ctx.version, ctx.backend->CommitSessionAsIs(ctx.job.map, ctx.job.id, session_dir,
                                                                         ctx.job.params.value("owner", "")));
  }
  ctx.result["version"] = ctx.version;
  ctx.Progress("commit", 1.0);
  return Status::Ok();
}

Status RunAsIs(JobContext& ctx) {
  std::string dir;
  MAPKEEP_RETURN_IF_ERROR(Ingest(ctx, &dir));
  if (ctx.Cancelled()) return Status::Cancelled("job cancelled");
  return CommitOnce(ctx, dir);
}

Status RunSynthetic(JobContext& ctx, int stage_ms) {
  std::string dir;
  MAPKEEP_RETURN_IF_ERROR(Ingest(ctx, &dir));
  for (const char* stage : kStages) {
    std::string s = stage;
    if (s == "ingest" || s == "commit") continue;
    if (ctx.Cancelled()) return Status::Cancelled("job cancelled before stage " + s);
    for (int step = 0; step < 4; ++step) {
      ctx.Progress(s, step / 4.0);
      // Simulated work, not synchronization.
      std::this_thread::sleep_for(std::chrono::milliseconds(stage_ms / 4));
    }
    ctx.Progress(s, 1.0);
  }
  if (ctx.Cancelled()) return Status::Cancelled("job cancelled before commit");
  return CommitOnce(ctx, dir);
}

}  // namespace

Result<JobRunner> MakeRunner(const nlohmann::json& pipeline) {
  std::string name = "as_is";
  if (pipeline.contains("runner")) {
    if (!pipeline["runner"].is_string()) return Status::InvalidArgument("pipeline.runner must be a string");
    name = pipeline["runner"].get<std::string>();
  }
  if (name == "as_is") return JobRunner(RunAsIs);
  if (name == "synthetic") {
    int ms = 100;
    if (pipeline.contains("stage_ms")) {
      if (!pipeline["stage_ms"].is_number_integer() || pipeline["stage_ms"].get<int64_t>() < 0 ||
          pipeline["stage_ms"].get<int64_t>() > 3600000) return Status::InvalidArgument("pipeline.stage_ms must be a non-negative integer");
      ms = pipeline["stage_ms"].get<int>();
    }
    return JobRunner([ms](JobContext& ctx) { return RunSynthetic(ctx, ms); });
  }
  return Status::InvalidArgument("pipeline.runner '" + name + "' is not known (as_is, synthetic)");
}

}  // namespace mapkeep::daemon
