#pragma once
// Backend: what mapkeepd needs from the map store — the persistent job queue, durable session
// storage and the map verbs as JSON documents (the reply schemas of docs/protocol.md, equal to
// LocalMapService's). Implemented by StoreBackend (daemon/store_backend.cpp) over
// storage::MapStore, on SQLite (one machine) or on PostgreSQL + a shared directory (several
// nodes, issue 25); the daemon's tests run on it too.
//
// Thread safety: every method may be called from any thread (the frontend and the workers).
// Durability: EnqueueJob, PutSession and UpdateJob are durable when they return OK.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/common/status.h"

namespace mapkeep::daemon {

/// Job states (docs/protocol.md "Job document").
inline constexpr const char* kJobQueued = "queued";
inline constexpr const char* kJobRunning = "running";
inline constexpr const char* kJobSucceeded = "succeeded";
inline constexpr const char* kJobFailed = "failed";
inline constexpr const char* kJobCancelled = "cancelled";
bool IsTerminalJobState(const std::string& state);

struct Job {
  int64_t id = 0;
  std::string map;
  std::string session_id;
  std::string state = kJobQueued;
  std::string stage;
  double progress = 0.0;
  int attempts = 0;
  std::string error;
  nlohmann::json params = nlohmann::json::object();  // upload_id, owner, role, ...
  nlohmann::json result = nlohmann::json::object();
  uint32_t version = 0;  // committed version (0 = none)
  int64_t created_us = 0;
  int64_t updated_us = 0;
};

/// The job document of the protocol.
nlohmann::json JobToJson(const Job& j);

struct JobPatch {
  std::optional<std::string> state;
  std::optional<std::string> stage;
  std::optional<double> progress;
  std::optional<std::string> error;
  std::optional<nlohmann::json> result;
  std::optional<uint32_t> version;
};

struct JobQuery {
  std::optional<std::string> state;
  std::optional<std::string> map;
  std::optional<std::string> owner;  // params.owner
  size_t limit = 100;                // newest first
};

using BBox = std::array<double, 4>;  // x0 y0 x1 y1, map frame, metres

class Backend {
 public:
  virtual ~Backend() = default;

  // ---- jobs ----
  virtual Result<int64_t> EnqueueJob(const Job& job) = 0;
  /// Atomically the oldest queued job -> running (attempts + 1); nullopt when none.
  virtual Result<std::optional<Job>> ClaimNextJob() = 0;
  virtual Status UpdateJob(int64_t id, const JobPatch& patch) = 0;
  virtual Result<Job> GetJob(int64_t id) = 0;
  virtual Result<std::vector<Job>> ListJobs(const JobQuery& q) = 0;
  /// At start: running jobs of a dead process back to queued. Returns how many.
  virtual Result<int> RequeueRunningJobs() = 0;
  /// Heartbeat of a job this process runs (several nodes: extends its lease). FailedPrecondition
  /// when the job was taken away (lease expired): stop working on it, do not record its end.
  virtual Status RenewJobLease(int64_t /*id*/) { return Status::Ok(); }

  // ---- sessions ----
  /// Moves/copies the complete archive file into the store durably; returns the session id.
  virtual Result<std::string> PutSession(const std::string& archive_path, const std::string& robot) = 0;
  /// Absolute path of a stored session archive.
  virtual Result<std::string> SessionPath(const std::string& session_id) = 0;

  // ---- map verbs (JSON documents as LocalMapService returns them) ----
  virtual Result<nlohmann::json> CreateMap(const std::string& name, double tile_size_m,
                                           const nlohmann::json& metadata) = 0;
  virtual Result<nlohmann::json> ListMaps() = 0;
  virtual Result<bool> MapExists(const std::string& name) = 0;
  virtual Result<nlohmann::json> ListVersions(const std::string& map) = 0;
  virtual Result<nlohmann::json> ShowVersion(const std::string& map, std::optional<uint32_t> version) = 0;
  virtual Result<nlohmann::json> History(const std::string& map, std::optional<BBox> bbox) = 0;
  /// out_added/out_removed: when non-empty, the point-level delta is written there.
  virtual Result<nlohmann::json> Diff(const std::string& map, uint32_t a, uint32_t b,
                                      const std::string& out_added, const std::string& out_removed) = 0;
  virtual Result<nlohmann::json> Export(const std::string& map, std::optional<uint32_t> version,
                                        std::optional<BBox> bbox, const std::string& out_path) = 0;
  virtual Result<nlohmann::json> Rollback(const std::string& map, uint32_t to_version,
                                          const std::string& message, const std::string& author) = 0;
  virtual Result<nlohmann::json> Tag(const std::string& map, uint32_t version, const std::string& label) = 0;
  virtual Result<nlohmann::json> Stats() = 0;

  /// The version committed by `job_id` in `map`, 0 when none: a re-run job (after a crash)
  /// checks this before committing so that it never creates a second version.
  virtual Result<uint32_t> VersionOfJob(const std::string& map, int64_t job_id) = 0;
  /// Commits the session (unpacked in session_dir) as the map's new version, made by job_id,
  /// without alignment (the as_is runner; the real pipeline commits through the store).
  virtual Result<uint32_t> CommitSessionAsIs(const std::string& map, int64_t job_id,
                                             const std::string& session_dir,
                                             const std::string& author) = 0;

  /// The directory of the store (uploads and exports live below it).
  virtual const std::string& dir() const = 0;
};

}  // namespace mapkeep::daemon
