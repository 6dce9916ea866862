#include "daemon/dir_backend.h"

#include <algorithm>
#include <filesystem>

#include "daemon/fs_util.h"
#include "proto/checksum.h"
#include "proto/session_archive.h"
#include "proto/wire.h"

namespace mapkeep::daemon {
namespace fs = std::filesystem;
using nlohmann::json;

bool IsTerminalJobState(const std::string& s) {
  return s == kJobSucceeded || s == kJobFailed || s == kJobCancelled;
}

json JobToJson(const Job& j) {
  return {{"job_id", j.id},
          {"map", j.map},
          {"session_id", j.session_id},
          {"state", j.state},
          {"stage", j.stage},
          {"progress", j.progress},
          {"attempts", j.attempts},
          {"error", j.error},
          {"upload_id", j.params.value("upload_id", "")},
          {"owner", j.params.value("owner", "")},
          {"version", j.version},
          {"created_us", j.created_us},
          {"updated_us", j.updated_us},
          {"result", j.result}};
}

namespace {

Job JobFromJson(const json& d) {
  Job j;
  j.id = d.value("job_id", int64_t{0});
  j.map = d.value("map", "");
  j.session_id = d.value("session_id", "");
  j.state = d.value("state", kJobQueued);
  j.stage = d.value("stage", "");
  j.progress = d.value("progress", 0.0);
  j.attempts = d.value("attempts", 0);
  j.error = d.value("error", "");
  j.params = d.value("params", json::object());
  j.result = d.value("result", json::object());
  j.version = d.value("version", 0u);
  j.created_us = d.value("created_us", int64_t{0});
  j.updated_us = d.value("updated_us", int64_t{0});
  return j;
}

json JobRecordJson(const Job& j) {
  json d = JobToJson(j);
  d["params"] = j.params;
  return d;
}

}  // namespace

Result<std::unique_ptr<DirBackend>> DirBackend::Open(const std::string& dir) {
  std::error_code ec;
  for (const char* sub : {"daemon/jobs", "daemon/maps", "sessions", "tmp"}) {
    fs::create_directories(fs::path(dir) / sub, ec);
    if (ec) return Status::IoError(dir + "/" + sub + ": " + ec.message());
  }
  std::unique_ptr<DirBackend> b(new DirBackend(fs::absolute(dir).string()));
  MAPKEEP_RETURN_IF_ERROR(b->Load());
  return b;
}

Status DirBackend::Load() {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(fs::path(dir_) / "daemon/jobs", ec)) {
    if (e.path().extension() != ".json") {
      fs::remove(e.path(), ec);  // leftover temp file of a crashed write
      continue;
    }
    MAPKEEP_ASSIGN_OR_RETURN(auto text, ReadWholeFile(e.path().string()));
    json d = json::parse(text, nullptr, false);
    if (d.is_discarded() || !d.is_object()) return Status::Corruption(e.path().string() + ": not a job record");
    Job j = JobFromJson(d);
    jobs_[j.id] = j;
    next_job_id_ = std::max(next_job_id_, j.id + 1);
  }
  for (const auto& m : fs::directory_iterator(fs::path(dir_) / "daemon/maps", ec)) {
    MAPKEEP_ASSIGN_OR_RETURN(auto text, ReadWholeFile((m.path() / "map.json").string()));
    MapState st;
    st.record = json::parse(text, nullptr, false);
    if (st.record.is_discarded()) return Status::Corruption(m.path().string() + "/map.json: not JSON");
    for (uint32_t v = 1;; ++v) {
      auto p = m.path() / ("v" + std::to_string(v) + ".json");
      if (!fs::exists(p)) break;
      MAPKEEP_ASSIGN_OR_RETURN(auto vt, ReadWholeFile(p.string()));
      json vj = json::parse(vt, nullptr, false);
      if (vj.is_discarded()) return Status::Corruption(p.string() + ": not JSON");
      st.versions.push_back(vj);
    }
    maps_[m.path().filename().string()] = std::move(st);
  }
  return Status::Ok();
}

Status DirBackend::SaveJob(const Job& j) {
  return AtomicWriteFile(dir_ + "/daemon/jobs/" + std::to_string(j.id) + ".json", JobRecordJson(j).dump());
}

Result<int64_t> DirBackend::EnqueueJob(const Job& job) {
  std::lock_guard lock(mu_);
  Job j = job;
  j.id = next_job_id_++;
  j.state = kJobQueued;
  j.created_us = j.updated_us = NowMicros();
  MAPKEEP_RETURN_IF_ERROR(SaveJob(j));
  jobs_[j.id] = j;
  return j.id;
}

Result<std::optional<Job>> DirBackend::ClaimNextJob() {
  std::lock_guard lock(mu_);
  for (auto& [id, j] : jobs_) {
    if (j.state != kJobQueued) continue;
    Job n = j;
    n.state = kJobRunning;
    n.attempts += 1;
    n.updated_us = NowMicros();
    MAPKEEP_RETURN_IF_ERROR(SaveJob(n));
    j = n;
    return std::optional<Job>(n);
  }
  return std::optional<Job>();
}

Status DirBackend::UpdateJob(int64_t id, const JobPatch& p) {
  std::lock_guard lock(mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return Status::NotFound("job " + std::to_string(id) + " not found");
  Job n = it->second;
  if (p.state) n.state = *p.state;
  if (p.stage) n.stage = *p.stage;
  if (p.progress) n.progress = *p.progress;
  if (p.error) n.error = *p.error;
  if (p.result) n.result = *p.result;
  if (p.version) n.version = *p.version;
  n.updated_us = NowMicros();
  // Progress-only updates need no fsync: they are a live view; state changes are durable.
  if (p.state || p.result || p.version || p.error) {
    MAPKEEP_RETURN_IF_ERROR(SaveJob(n));
  }
  it->second = n;
  return Status::Ok();
}

Result<Job> DirBackend::GetJob(int64_t id) {
  std::lock_guard lock(mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return Status::NotFound("job " + std::to_string(id) + " not found");
  return it->second;
}

Result<std::vector<Job>> DirBackend::ListJobs(const JobQuery& q) {
  std::lock_guard lock(mu_);
  std::vector<Job> out;
  for (auto it = jobs_.rbegin(); it != jobs_.rend() && out.size() < q.limit; ++it) {
    const Job& j = it->second;
    if (q.state && j.state != *q.state) continue;
    if (q.map && j.map != *q.map) continue;
    if (q.owner && j.params.value("owner", "") != *q.owner) continue;
    out.push_back(j);
  }
  return out;
}

Result<int> DirBackend::RequeueRunningJobs() {
  std::lock_guard lock(mu_);
  int n = 0;
  for (auto& [id, j] : jobs_) {
    if (j.state != kJobRunning) continue;
    Job c = j;
    c.state = kJobQueued;
    c.updated_us = NowMicros();
    MAPKEEP_RETURN_IF_ERROR(SaveJob(c));
    j = c;
    ++n;
  }
  return n;
}

Result<std::string> DirBackend::PutSession(const std::string& archive_path, const std::string& /*robot*/) {
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadWholeFile(archive_path));
  std::string id = "s" + proto::Fnv1a64Hex(bytes);
  std::string dst = dir_ + "/sessions/" + id + ".mks";
  if (!fs::exists(dst)) MAPKEEP_RETURN_IF_ERROR(AtomicWriteFile(dst, bytes));
  return id;
}

Result<std::string> DirBackend::SessionPath(const std::string& id) {
  std::string p = dir_ + "/sessions/" + id + ".mks";
  if (!fs::exists(p)) return Status::NotFound("session " + id + " not found");
  return p;
}

Result<json> DirBackend::CreateMap(const std::string& name, double tile_size_m, const json& metadata) {
  if (!proto::IsValidMapName(name)) return Status::InvalidArgument("bad map name '" + name + "'");
  std::lock_guard lock(mu_);
  if (maps_.count(name)) return Status::AlreadyExists("map '" + name + "' already exists");
  json rec = {{"name", name}, {"tile_size_m", tile_size_m > 0 ? tile_size_m : 25.0}, {"frame", "map"},
              {"metadata", metadata}, {"created_at", proto::NowIso8601()}, {"head", 0}, {"versions", 0}};
  std::error_code ec;
  fs::create_directories(fs::path(dir_) / "daemon/maps" / name, ec);
  if (ec) return Status::IoError(ec.message());
  MAPKEEP_RETURN_IF_ERROR(AtomicWriteFile(dir_ + "/daemon/maps/" + name + "/map.json", rec.dump()));
  maps_[name].record = rec;
  return rec;
}

Result<json> DirBackend::ListMaps() {
  std::lock_guard lock(mu_);
  json arr = json::array();
  for (const auto& [name, st] : maps_) {
    json r = st.record;
    r["head"] = st.versions.size();
    r["versions"] = st.versions.size();
    arr.push_back(r);
  }
  return json{{"maps", arr}};
}

Result<bool> DirBackend::MapExists(const std::string& name) {
  std::lock_guard lock(mu_);
  return maps_.count(name) > 0;
}

Result<json> DirBackend::ListVersions(const std::string& map) {
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  return json{{"map", map}, {"versions", it->second.versions}};
}

Result<json> DirBackend::ShowVersion(const std::string& map, std::optional<uint32_t> version) {
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  const auto& vs = it->second.versions;
  uint32_t v = version.value_or(static_cast<uint32_t>(vs.size()));
  if (v == 0 || v > vs.size()) return Status::NotFound("map '" + map + "' has no version " + std::to_string(v));
  return vs[v - 1];
}

Result<json> DirBackend::History(const std::string& map, std::optional<BBox>) { return ListVersions(map); }

Result<json> DirBackend::Diff(const std::string& map, uint32_t, uint32_t, const std::string&, const std::string&) {
  return Status::Unsupported("diff of map '" + map + "' needs the map store (this mapkeepd runs the file backend)");
}

Result<json> DirBackend::Export(const std::string& map, std::optional<uint32_t>, std::optional<BBox>, const std::string&) {
  return Status::Unsupported("export of map '" + map + "' needs the map store (this mapkeepd runs the file backend)");
}

Result<uint32_t> DirBackend::AppendVersion(const std::string& map, json v) {
  // mu_ held by the caller.
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  uint32_t n = static_cast<uint32_t>(it->second.versions.size()) + 1;
  v["map"] = map;
  v["version"] = n;
  v["parent"] = n - 1;
  v["created_at"] = proto::NowIso8601();
  MAPKEEP_RETURN_IF_ERROR(AtomicWriteFile(dir_ + "/daemon/maps/" + map + "/v" + std::to_string(n) + ".json", v.dump()));
  it->second.versions.push_back(v);
  return n;
}

Result<json> DirBackend::Rollback(const std::string& map, uint32_t to, const std::string& message,
                                  const std::string& author) {
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  if (to == 0 || to > it->second.versions.size())
    return Status::NotFound("map '" + map + "' has no version " + std::to_string(to));
  json v = {{"rollback_of", to}, {"message", message}, {"author", author}, {"job_id", 0},
            {"session_id", it->second.versions[to - 1].value("session_id", "")}};
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t n, AppendVersion(map, v));
  return it->second.versions[n - 1];
}

Result<json> DirBackend::Tag(const std::string& map, uint32_t version, const std::string& label) {
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  if (version == 0 || version > it->second.versions.size())
    return Status::NotFound("map '" + map + "' has no version " + std::to_string(version));
  json& tags = it->second.record["tags"];
  if (!tags.is_object()) tags = json::object();
  if (tags.contains(label)) return Status::AlreadyExists("tag '" + label + "' already exists in map '" + map + "'");
  tags[label] = version;
  MAPKEEP_RETURN_IF_ERROR(AtomicWriteFile(dir_ + "/daemon/maps/" + map + "/map.json", it->second.record.dump()));
  return json{{"map", map}, {"version", version}, {"label", label}};
}

Result<json> DirBackend::Stats() {
  std::lock_guard lock(mu_);
  size_t versions = 0;
  for (const auto& [n, st] : maps_) versions += st.versions.size();
  return json{{"backend", "dir"}, {"maps", maps_.size()}, {"versions", versions}, {"jobs", jobs_.size()}};
}

Result<uint32_t> DirBackend::VersionOfJob(const std::string& map, int64_t job_id) {
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  for (const auto& v : it->second.versions)
    if (v.value("job_id", int64_t{0}) == job_id) return v.value("version", 0u);
  return 0u;
}

Result<uint32_t> DirBackend::CommitSessionAsIs(const std::string& map, int64_t job_id,
                                               const std::string& session_dir, const std::string& author) {
  uint64_t files = 0, bytes = 0;
  std::error_code ec;
  for (const auto& e : fs::recursive_directory_iterator(session_dir, ec)) {
    if (!e.is_regular_file()) continue;
    ++files;
    bytes += e.file_size();
  }
  std::lock_guard lock(mu_);
  auto it = maps_.find(map);
  if (it == maps_.end()) return Status::NotFound("map '" + map + "' not found");
  for (const auto& v : it->second.versions)  // exactly once per job
    if (v.value("job_id", int64_t{0}) == job_id) return v.value("version", 0u);
  json v = {{"job_id", job_id}, {"author", author}, {"message", "session committed by job " + std::to_string(job_id)},
            {"session_files", files}, {"session_bytes", bytes}, {"rollback_of", 0}};
  return AppendVersion(map, v);
}

std::vector<std::string> DirBackend::Check() {
  std::lock_guard lock(mu_);
  std::vector<std::string> errors;
  for (const auto& [name, st] : maps_) {
    std::map<int64_t, uint32_t> by_job;
    for (size_t i = 0; i < st.versions.size(); ++i) {
      if (st.versions[i].value("version", 0u) != i + 1) errors.push_back(name + ": version numbering gap at " + std::to_string(i + 1));
      int64_t jid = st.versions[i].value("job_id", int64_t{0});
      if (jid != 0 && by_job.count(jid)) errors.push_back(name + ": job " + std::to_string(jid) + " committed twice");
      by_job[jid] = static_cast<uint32_t>(i + 1);
    }
  }
  return errors;
}

}  // namespace mapkeep::daemon
