#pragma once
// The job runner: one function that runs a job's stages (ARCHITECTURE.md "One upload, end to
// end") for a worker. The daemon calls it with a JobContext; the pipeline (core/pipeline) is
// wired in MakeRunner() once it lands. Contract for every runner:
//  - report stages and progress through ctx.Progress(stage, fraction);
//  - check ctx.Cancelled() at stage boundaries and return Status::Cancelled when set (the
//    worker then marks the job cancelled, or re-queues it when the server is shutting down);
//  - commit idempotently per job id: first ask ctx.backend.VersionOfJob(map, job.id); a job
//    re-run after a crash must not create a second version;
//  - when the store reports that the head moved (FailedPrecondition on commit), redo the
//    change/update stages on the new head and commit again;
//  - set ctx.result (JSON summary) and ctx.version (the committed version, 0 = none).

#include <atomic>
#include <functional>
#include <string>

#include <nlohmann/json.hpp>

#include "core/common/status.h"
#include "daemon/backend.h"

namespace mapkeep::daemon {

struct JobContext {
  Job job;
  Backend* backend = nullptr;
  std::string session_archive;  // the stored archive (read-only)
  std::string work_dir;         // private scratch directory (removed after the job)
  std::function<void(const std::string& stage, double fraction)> progress;
  std::function<bool()> cancelled;
  nlohmann::json result = nlohmann::json::object();
  uint32_t version = 0;

  void Progress(const std::string& stage, double fraction) {
    if (progress) progress(stage, fraction);
  }
  bool Cancelled() const { return cancelled && cancelled(); }
};

using JobRunner = std::function<Status(JobContext&)>;

/// From the config's "pipeline" object: {"runner": "as_is"} (ingest = unpack + validate, then
/// commit the session as the new version; "pipeline"/"auto" are in backend_factory.h).
/// Unknown runner names are an InvalidArgument. (Test doubles, e.g. a runner whose stages take
/// a set time, live under tests/daemon and are given to DaemonMain or Server::Start directly.)
Result<JobRunner> MakeRunner(const nlohmann::json& pipeline);

/// The as_is runner's steps, for runners built on them: ingest unpacks ctx.session_archive
/// into work_dir/session and checks it is a session (stage "ingest"); commit commits it as the
/// map's new version exactly once per job (stage "commit"; a version of this job already in the
/// store is returned instead).
Status IngestSession(JobContext& ctx, std::string* session_dir);
Status CommitSessionOnce(JobContext& ctx, const std::string& session_dir);

/// The stages every runner reports, in order.
inline constexpr const char* kStages[] = {"ingest", "align", "session_map", "persistence", "change", "update", "commit"};

}  // namespace mapkeep::daemon
