#include "daemon/runner.h"

#include <filesystem>

#include "proto/session_archive.h"

namespace mapkeep::daemon {
namespace fs = std::filesystem;

Status IngestSession(JobContext& ctx, std::string* session_dir) {
  ctx.Progress("ingest", 0.0);
  *session_dir = ctx.work_dir + "/session";
  MAPKEEP_RETURN_IF_ERROR(proto::UnpackArchiveFile(ctx.session_archive, *session_dir));
  if (!fs::exists(*session_dir + "/session.json") && !fs::exists(*session_dir + "/map.ply") &&
      !fs::exists(*session_dir + "/map.pcd"))
    return Status::InvalidArgument("session has neither session.json nor a map file");
  ctx.Progress("ingest", 1.0);
  return Status::Ok();
}

Status CommitSessionOnce(JobContext& ctx, const std::string& session_dir) {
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

namespace {

Status RunAsIs(JobContext& ctx) {
  std::string dir;
  MAPKEEP_RETURN_IF_ERROR(IngestSession(ctx, &dir));
  if (ctx.Cancelled()) return Status::Cancelled("job cancelled");
  return CommitSessionOnce(ctx, dir);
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
    return Status::InvalidArgument("pipeline.runner 'synthetic' (a sleeping test runner) was removed from mapkeepd: "
                                   "use 'pipeline' or 'as_is'");
  }
  return Status::InvalidArgument("pipeline.runner '" + name + "' is not known (pipeline, as_is, auto)");
}

}  // namespace mapkeep::daemon
