#pragma once
// DirBackend: a small file-based Backend (see backend.h) — one JSON record per job, per map and
// per version, each written temp -> fsync -> rename -> fsync dir, so every acknowledged record
// survives kill -9. Used when mapkeepd is built without storage::MapStore and by the daemon
// tests. Layout under dir: daemon/jobs/<id>.json, daemon/maps/<name>/map.json,
// daemon/maps/<name>/v<N>.json, sessions/<id>.mks.
// Map verbs without point data (history is the version list, diff/export: Unsupported).

#include <map>
#include <memory>
#include <mutex>

#include "daemon/backend.h"

namespace mapkeep::daemon {

class DirBackend final : public Backend {
 public:
  static Result<std::unique_ptr<DirBackend>> Open(const std::string& dir);

  Result<int64_t> EnqueueJob(const Job& job) override;
  Result<std::optional<Job>> ClaimNextJob() override;
  Status UpdateJob(int64_t id, const JobPatch& patch) override;
  Result<Job> GetJob(int64_t id) override;
  Result<std::vector<Job>> ListJobs(const JobQuery& q) override;
  Result<int> RequeueRunningJobs() override;

  Result<std::string> PutSession(const std::string& archive_path, const std::string& robot) override;
  Result<std::string> SessionPath(const std::string& session_id) override;

  Result<nlohmann::json> CreateMap(const std::string& name, double tile_size_m,
                                   const nlohmann::json& metadata) override;
  Result<nlohmann::json> ListMaps() override;
  Result<bool> MapExists(const std::string& name) override;
  Result<nlohmann::json> ListVersions(const std::string& map) override;
  Result<nlohmann::json> ShowVersion(const std::string& map, std::optional<uint32_t> version) override;
  Result<nlohmann::json> History(const std::string& map, std::optional<BBox> bbox) override;
  Result<nlohmann::json> Diff(const std::string& map, uint32_t a, uint32_t b,
                              const std::string& out_added, const std::string& out_removed) override;
  Result<nlohmann::json> Export(const std::string& map, std::optional<uint32_t> version,
                                std::optional<BBox> bbox, const std::string& out_path) override;
  Result<nlohmann::json> Rollback(const std::string& map, uint32_t to_version,
                                  const std::string& message, const std::string& author) override;
  Result<nlohmann::json> Tag(const std::string& map, uint32_t version, const std::string& label) override;
  Result<nlohmann::json> Stats() override;
  Result<uint32_t> VersionOfJob(const std::string& map, int64_t job_id) override;
  Result<uint32_t> CommitSessionAsIs(const std::string& map, int64_t job_id,
                                     const std::string& session_dir, const std::string& author) override;
  const std::string& dir() const override { return dir_; }

  /// Consistency check used by tests: every job record parses, versions of each map are
  /// 1..N without gaps, no two versions share a job id. Empty = clean.
  std::vector<std::string> Check();

 private:
  explicit DirBackend(std::string dir) : dir_(std::move(dir)) {}
  Status Load();
  Status SaveJob(const Job& j);
  Result<uint32_t> AppendVersion(const std::string& map, nlohmann::json v);

  struct MapState {
    nlohmann::json record;
    std::vector<nlohmann::json> versions;  // index = version - 1
  };
  std::string dir_;
  std::mutex mu_;
  std::map<int64_t, Job> jobs_;
  int64_t next_job_id_ = 1;
  std::map<std::string, MapState> maps_;
};

}  // namespace mapkeep::daemon
