// SQLite implementation of MetadataStore (schema: docs/storage_format.md, "mapkeep.db").
// One connection, serialized by a mutex: calls are short (blob I/O happens outside), so this
// keeps many concurrent readers cheap while avoiding SQLite's per-thread connection rules.
// Prepared statements are cached per SQL text.

#include <sqlite3.h>

#include <chrono>
#include <cstring>
#include <mutex>
#include <unordered_map>

#include "storage/metadata.h"

namespace mapkeep::storage {

const char* JobStateName(JobState s) {
  switch (s) {
    case JobState::kQueued: return "queued";
    case JobState::kRunning: return "running";
    case JobState::kSucceeded: return "succeeded";
    case JobState::kFailed: return "failed";
    case JobState::kCancelled: return "cancelled";
  }
  return "?";
}

std::optional<JobState> ParseJobState(const std::string& s) {
  for (JobState j : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                     JobState::kCancelled}) {
    if (s == JobStateName(j)) return j;
  }
  return std::nullopt;
}

namespace {

constexpr int kSchemaVersion = 1;

const char* kSchema = R"SQL(
CREATE TABLE IF NOT EXISTS schema_version(version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS maps(
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  frame TEXT NOT NULL,
  tile_size_m REAL NOT NULL,
  created_us INTEGER NOT NULL,
  metadata TEXT NOT NULL,
  head INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS versions(
  map_id INTEGER NOT NULL REFERENCES maps(id),
  version INTEGER NOT NULL,
  parent INTEGER NOT NULL,
  created_us INTEGER NOT NULL,
  session_id TEXT NOT NULL,
  job_id INTEGER NOT NULL,
  author TEXT NOT NULL,
  message TEXT NOT NULL,
  t_map_session BLOB NOT NULL,
  num_points INTEGER NOT NULL,
  num_tiles INTEGER NOT NULL,
  tiles_changed INTEGER NOT NULL,
  points_added INTEGER NOT NULL,
  points_removed INTEGER NOT NULL,
  class_counts BLOB NOT NULL,
  delta_added_blob TEXT NOT NULL,
  delta_removed_blob TEXT NOT NULL,
  rollback_of INTEGER NOT NULL,
  PRIMARY KEY(map_id, version)) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS manifests(
  map_id INTEGER NOT NULL,
  tx INTEGER NOT NULL,
  ty INTEGER NOT NULL,
  from_version INTEGER NOT NULL,
  to_version INTEGER NOT NULL,
  blob TEXT NOT NULL,
  points INTEGER NOT NULL,
  bytes INTEGER NOT NULL,
  PRIMARY KEY(map_id, tx, ty, from_version)) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS manifests_by_to ON manifests(map_id, to_version);
CREATE TABLE IF NOT EXISTS tags(
  map_id INTEGER NOT NULL,
  label TEXT NOT NULL,
  version INTEGER NOT NULL,
  created_us INTEGER NOT NULL,
  PRIMARY KEY(map_id, label));
CREATE TABLE IF NOT EXISTS sessions(
  id TEXT PRIMARY KEY,
  path TEXT NOT NULL,
  is_directory INTEGER NOT NULL,
  bytes INTEGER NOT NULL,
  checksum INTEGER NOT NULL,
  created_us INTEGER NOT NULL,
  expires_us INTEGER NOT NULL,
  robot TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs(
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  kind TEXT NOT NULL,
  map TEXT NOT NULL,
  session_id TEXT NOT NULL,
  params TEXT NOT NULL,
  state TEXT NOT NULL,
  stage TEXT NOT NULL,
  progress REAL NOT NULL,
  attempts INTEGER NOT NULL,
  error TEXT NOT NULL,
  result TEXT NOT NULL,
  version INTEGER NOT NULL,
  created_us INTEGER NOT NULL,
  updated_us INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs(state, id);
CREATE TABLE IF NOT EXISTS attachments(
  map_id INTEGER NOT NULL,
  version INTEGER NOT NULL,
  name TEXT NOT NULL,
  blob TEXT NOT NULL,
  bytes INTEGER NOT NULL,
  created_us INTEGER NOT NULL,
  PRIMARY KEY(map_id, version, name));
)SQL";

int64_t NowUs() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// A prepared statement bound for one use; reset on destruction.
class Stmt {
 public:
  Stmt(sqlite3* db, sqlite3_stmt* s) : db_(db), s_(s) {}
  ~Stmt() {
    if (s_ != nullptr) {
      sqlite3_reset(s_);
      sqlite3_clear_bindings(s_);
    }
  }
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  Stmt(Stmt&& o) noexcept : db_(o.db_), s_(o.s_) { o.s_ = nullptr; }

  Stmt& Bind(int i, int64_t v) { sqlite3_bind_int64(s_, i, v); return *this; }
  Stmt& Bind(int i, double v) { sqlite3_bind_double(s_, i, v); return *this; }
  Stmt& Bind(int i, const std::string& v) {
    sqlite3_bind_text(s_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  Stmt& BindBlob(int i, const void* p, size_t n) {
    sqlite3_bind_blob(s_, i, p, static_cast<int>(n), SQLITE_TRANSIENT);
    return *this;
  }
  /// true = a row is available; false = done. Errors in *status.
  bool Step(Status* status) {
    const int rc = sqlite3_step(s_);
    if (rc == SQLITE_ROW) return true;
    if (rc != SQLITE_DONE) {
      *status = Status::IoError(std::string("sqlite: ") + sqlite3_errmsg(db_));
    }
    return false;
  }
  Status Run() {
    Status st;
    while (Step(&st)) {
    }
    return st;
  }
  int64_t Int(int c) const { return sqlite3_column_int64(s_, c); }
  double Real(int c) const { return sqlite3_column_double(s_, c); }
  std::string Text(int c) const {
    const unsigned char* t = sqlite3_column_text(s_, c);
    return t ? std::string(reinterpret_cast<const char*>(t),
                           static_cast<size_t>(sqlite3_column_bytes(s_, c)))
             : std::string();
  }
  std::string Blob(int c) const {
    const void* b = sqlite3_column_blob(s_, c);
    return b ? std::string(static_cast<const char*>(b),
                           static_cast<size_t>(sqlite3_column_bytes(s_, c)))
             : std::string();
  }

 private:
  sqlite3* db_;
  sqlite3_stmt* s_;
};

constexpr const char* kVersionCols =
    "map_id, version, parent, created_us, session_id, job_id, author, message, t_map_session, "
    "num_points, num_tiles, tiles_changed, points_added, points_removed, class_counts, "
    "delta_added_blob, delta_removed_blob, rollback_of";

constexpr const char* kJobCols =
    "id, kind, map, session_id, params, state, stage, progress, attempts, error, result, version, "
    "created_us, updated_us";

class SqliteMetadata : public MetadataStore {
 public:
  explicit SqliteMetadata(sqlite3* db) : db_(db) {}
  ~SqliteMetadata() override {
    for (auto& [sql, s] : cache_) sqlite3_finalize(s);
    sqlite3_close(db_);
  }

  Status Init() {
    std::lock_guard lock(mu_);
    MAPKEEP_RETURN_IF_ERROR(Exec("PRAGMA journal_mode=WAL"));
    MAPKEEP_RETURN_IF_ERROR(Exec("PRAGMA synchronous=FULL"));
    MAPKEEP_RETURN_IF_ERROR(Exec("PRAGMA foreign_keys=ON"));
    MAPKEEP_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
    Status s = ExecScript(kSchema);
    if (s.ok()) {
      auto q = Prepare("SELECT version FROM schema_version");
      if (!q.ok()) s = q.status();
      else {
        Status st;
        if (q->Step(&st)) {
          const int64_t v = q->Int(0);
          if (v != kSchemaVersion) {
            s = Status::Unsupported("mapkeep.db schema version " + std::to_string(v) +
                                    " (this build knows " + std::to_string(kSchemaVersion) + ")");
          }
        } else if (st.ok()) {
          auto ins = Prepare("INSERT INTO schema_version(version) VALUES (?)");
          s = ins.ok() ? ins->Bind(1, int64_t{kSchemaVersion}).Run() : ins.status();
        } else {
          s = st;
        }
      }
    }
    if (!s.ok()) {
      (void)Exec("ROLLBACK");
      return s;
    }
    return Exec("COMMIT");
  }

  // ---- maps ----
  Result<int64_t> CreateMap(const MapRecord& m) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT INTO maps(name, frame, tile_size_m, "
                                             "created_us, metadata, head) VALUES (?,?,?,?,?,0)"));
    s.Bind(1, m.name).Bind(2, m.frame).Bind(3, m.tile_size_m).Bind(4, m.created_us).Bind(5, m.metadata_json);
    Status st = s.Run();
    if (!st.ok()) {
      if (sqlite3_extended_errcode(db_) == SQLITE_CONSTRAINT_UNIQUE) {
        return Status::AlreadyExists("map '" + m.name + "' already exists");
      }
      return st;
    }
    return static_cast<int64_t>(sqlite3_last_insert_rowid(db_));
  }

  Result<std::vector<MapRecord>> ListMaps() override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT id, name, frame, tile_size_m, created_us, "
                                             "metadata FROM maps ORDER BY name"));
    std::vector<MapRecord> out;
    Status st;
    while (s.Step(&st)) out.push_back(ReadMap(s));
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Result<MapRecord> GetMap(const std::string& name) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT id, name, frame, tile_size_m, created_us, "
                                             "metadata FROM maps WHERE name = ?"));
    s.Bind(1, name);
    Status st;
    if (s.Step(&st)) return ReadMap(s);
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("no map named '" + name + "'");
  }

  // ---- versions ----
  Result<std::vector<VersionRecord>> ListVersions(int64_t map_id) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(std::string("SELECT ") + kVersionCols +
                                             " FROM versions WHERE map_id = ? ORDER BY version"));
    s.Bind(1, map_id);
    std::vector<VersionRecord> out;
    Status st;
    while (s.Step(&st)) out.push_back(ReadVersion(s));
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Result<VersionRecord> GetVersion(int64_t map_id, uint32_t version) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(std::string("SELECT ") + kVersionCols +
                                             " FROM versions WHERE map_id = ? AND version = ?"));
    s.Bind(1, map_id).Bind(2, int64_t{version});
    Status st;
    if (s.Step(&st)) return ReadVersion(s);
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("version " + std::to_string(version) + " does not exist");
  }

  Result<uint32_t> Head(int64_t map_id) override {
    std::lock_guard lock(mu_);
    return HeadLocked(map_id);
  }

  Result<std::vector<ManifestEntry>> GetManifest(int64_t map_id, uint32_t version,
                                                 std::optional<TileRange> range) override {
    std::lock_guard lock(mu_);
    std::string sql =
        "SELECT tx, ty, blob, points, bytes FROM manifests WHERE map_id = ? AND from_version <= ? "
        "AND to_version > ?";
    if (range) sql += " AND tx BETWEEN ? AND ? AND ty BETWEEN ? AND ?";
    sql += " ORDER BY tx, ty";
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(sql));
    s.Bind(1, map_id).Bind(2, int64_t{version}).Bind(3, int64_t{version});
    if (range) {
      s.Bind(4, int64_t{range->ix0}).Bind(5, int64_t{range->ix1});
      s.Bind(6, int64_t{range->iy0}).Bind(7, int64_t{range->iy1});
    }
    std::vector<ManifestEntry> out;
    Status st;
    while (s.Step(&st)) {
      ManifestEntry e;
      e.key = {static_cast<int32_t>(s.Int(0)), static_cast<int32_t>(s.Int(1))};
      e.blob = s.Text(2);
      e.points = static_cast<uint64_t>(s.Int(3));
      e.bytes = static_cast<uint64_t>(s.Int(4));
      out.push_back(std::move(e));
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Result<std::vector<ManifestRange>> GetManifestRanges(int64_t map_id,
                                                       std::optional<TileRange> range) override {
    std::lock_guard lock(mu_);
    std::string sql =
        "SELECT tx, ty, blob, points, bytes, from_version, to_version FROM manifests WHERE "
        "map_id = ?";
    if (range) sql += " AND tx BETWEEN ? AND ? AND ty BETWEEN ? AND ?";
    sql += " ORDER BY from_version, tx, ty";
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(sql));
    s.Bind(1, map_id);
    if (range) {
      s.Bind(2, int64_t{range->ix0}).Bind(3, int64_t{range->ix1});
      s.Bind(4, int64_t{range->iy0}).Bind(5, int64_t{range->iy1});
    }
    std::vector<ManifestRange> out;
    Status st;
    while (s.Step(&st)) {
      ManifestRange r;
      r.entry.key = {static_cast<int32_t>(s.Int(0)), static_cast<int32_t>(s.Int(1))};
      r.entry.blob = s.Text(2);
      r.entry.points = static_cast<uint64_t>(s.Int(3));
      r.entry.bytes = static_cast<uint64_t>(s.Int(4));
      r.from_version = static_cast<uint32_t>(s.Int(5));
      r.to_version = static_cast<uint32_t>(s.Int(6));
      out.push_back(std::move(r));
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Result<uint32_t> CommitVersion(int64_t map_id, uint32_t expected_parent,
                                 const VersionRecord& v,
                                 const std::vector<TileChange>& changes) override {
    std::lock_guard lock(mu_);
    MAPKEEP_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
    Result<uint32_t> r = CommitLocked(map_id, expected_parent, v, changes);
    if (!r.ok()) {
      (void)Exec("ROLLBACK");
      return r;
    }
    Status c = Exec("COMMIT");
    if (!c.ok()) {
      (void)Exec("ROLLBACK");
      return c;
    }
    return r;
  }

  // ---- tags ----
  Status AddTag(int64_t map_id, const std::string& label, uint32_t version) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT INTO tags(map_id, label, version, "
                                             "created_us) VALUES (?,?,?,?)"));
    s.Bind(1, map_id).Bind(2, label).Bind(3, int64_t{version}).Bind(4, NowUs());
    Status st = s.Run();
    if (!st.ok() && sqlite3_extended_errcode(db_) == SQLITE_CONSTRAINT_PRIMARYKEY) {
      return Status::AlreadyExists("tag '" + label + "' already exists");
    }
    return st;
  }

  Result<std::vector<TagRecord>> ListTags(int64_t map_id) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT label, version, created_us FROM tags WHERE "
                                             "map_id = ? ORDER BY version, label"));
    s.Bind(1, map_id);
    std::vector<TagRecord> out;
    Status st;
    while (s.Step(&st)) {
      out.push_back({s.Text(0), static_cast<uint32_t>(s.Int(1)), s.Int(2)});
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  // ---- sessions ----
  Status InsertSession(const SessionRecord& r) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT OR REPLACE INTO sessions(id, path, "
                                             "is_directory, bytes, checksum, created_us, "
                                             "expires_us, robot) VALUES (?,?,?,?,?,?,?,?)"));
    s.Bind(1, r.id).Bind(2, r.path).Bind(3, int64_t{r.is_directory}).Bind(4, static_cast<int64_t>(r.bytes));
    s.Bind(5, static_cast<int64_t>(r.checksum)).Bind(6, r.created_us).Bind(7, r.expires_us).Bind(8, r.robot);
    return s.Run();
  }
  Result<SessionRecord> GetSession(const std::string& id) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT id, path, is_directory, bytes, checksum, "
                                             "created_us, expires_us, robot FROM sessions WHERE id = ?"));
    s.Bind(1, id);
    Status st;
    if (s.Step(&st)) return ReadSession(s);
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("no session '" + id + "'");
  }
  Result<std::vector<SessionRecord>> ListSessions() override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT id, path, is_directory, bytes, checksum, "
                                             "created_us, expires_us, robot FROM sessions ORDER BY created_us"));
    std::vector<SessionRecord> out;
    Status st;
    while (s.Step(&st)) out.push_back(ReadSession(s));
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }
  Status DeleteSession(const std::string& id) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("DELETE FROM sessions WHERE id = ?"));
    return s.Bind(1, id).Run();
  }

  // ---- jobs ----
  Result<int64_t> EnqueueJob(const JobRecord& j) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT INTO jobs(kind, map, session_id, params, "
                                             "state, stage, progress, attempts, error, result, "
                                             "version, created_us, updated_us) VALUES "
                                             "(?,?,?,?,'queued','',0,0,'','',0,?,?)"));
    const int64_t now = NowUs();
    s.Bind(1, j.kind).Bind(2, j.map).Bind(3, j.session_id).Bind(4, j.params_json).Bind(5, now).Bind(6, now);
    MAPKEEP_RETURN_IF_ERROR(s.Run());
    return static_cast<int64_t>(sqlite3_last_insert_rowid(db_));
  }

  Result<std::optional<JobRecord>> ClaimNextJob() override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(
        auto s, Prepare(std::string("UPDATE jobs SET state = 'running', attempts = attempts + 1, "
                                    "updated_us = ? WHERE id = (SELECT id FROM jobs WHERE state = "
                                    "'queued' ORDER BY id LIMIT 1) RETURNING ") + kJobCols));
    s.Bind(1, NowUs());
    Status st;
    std::optional<JobRecord> out;
    if (s.Step(&st)) {
      out = ReadJob(s);
      while (s.Step(&st)) {
      }
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Status UpdateJob(int64_t id, const JobUpdate& u) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(
        auto s, Prepare("UPDATE jobs SET state = COALESCE(?, state), stage = COALESCE(?, stage), "
                        "progress = COALESCE(?, progress), error = COALESCE(?, error), "
                        "result = COALESCE(?, result), version = COALESCE(?, version), "
                        "attempts = COALESCE(?, attempts), updated_us = ? WHERE id = ?"));
    if (u.state) s.Bind(1, std::string(JobStateName(*u.state)));
    if (u.stage) s.Bind(2, *u.stage);
    if (u.progress) s.Bind(3, *u.progress);
    if (u.error) s.Bind(4, *u.error);
    if (u.result_json) s.Bind(5, *u.result_json);
    if (u.version) s.Bind(6, int64_t{*u.version});
    if (u.attempts) s.Bind(7, int64_t{*u.attempts});
    s.Bind(8, NowUs()).Bind(9, id);
    MAPKEEP_RETURN_IF_ERROR(s.Run());
    if (sqlite3_changes(db_) == 0) return Status::NotFound("no job " + std::to_string(id));
    return Status::Ok();
  }

  Result<JobRecord> GetJob(int64_t id) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(std::string("SELECT ") + kJobCols +
                                             " FROM jobs WHERE id = ?"));
    s.Bind(1, id);
    Status st;
    if (s.Step(&st)) return ReadJob(s);
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("no job " + std::to_string(id));
  }

  Result<std::vector<JobRecord>> ListJobs(const JobFilter& f) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(std::string("SELECT ") + kJobCols +
                                             " FROM jobs WHERE (?1 IS NULL OR state = ?1) AND "
                                             "(?2 IS NULL OR map = ?2) ORDER BY id DESC LIMIT ?3"));
    if (f.state) s.Bind(1, std::string(JobStateName(*f.state)));
    if (f.map) s.Bind(2, *f.map);
    s.Bind(3, static_cast<int64_t>(f.limit));
    std::vector<JobRecord> out;
    Status st;
    while (s.Step(&st)) out.push_back(ReadJob(s));
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  Result<int> RequeueRunningJobs() override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("UPDATE jobs SET state = 'queued', stage = '', "
                                             "progress = 0, updated_us = ? WHERE state = 'running'"));
    MAPKEEP_RETURN_IF_ERROR(s.Bind(1, NowUs()).Run());
    return sqlite3_changes(db_);
  }

  // ---- attachments ----
  Status PutAttachment(int64_t map_id, const AttachmentRecord& a) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT OR REPLACE INTO attachments(map_id, version, "
                                             "name, blob, bytes, created_us) VALUES (?,?,?,?,?,?)"));
    s.Bind(1, map_id).Bind(2, int64_t{a.version}).Bind(3, a.name).Bind(4, a.blob);
    s.Bind(5, static_cast<int64_t>(a.bytes)).Bind(6, a.created_us);
    return s.Run();
  }
  Result<AttachmentRecord> GetAttachment(int64_t map_id, uint32_t version,
                                         const std::string& name) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT name, version, blob, bytes, created_us FROM "
                                             "attachments WHERE map_id = ? AND version = ? AND name = ?"));
    s.Bind(1, map_id).Bind(2, int64_t{version}).Bind(3, name);
    Status st;
    if (s.Step(&st)) return ReadAttachment(s);
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("no attachment '" + name + "' on version " + std::to_string(version));
  }
  Result<std::vector<AttachmentRecord>> ListAttachments(int64_t map_id, uint32_t version) override {
    std::lock_guard lock(mu_);
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT name, version, blob, bytes, created_us FROM "
                                             "attachments WHERE map_id = ? AND version = ? ORDER BY name"));
    s.Bind(1, map_id).Bind(2, int64_t{version});
    std::vector<AttachmentRecord> out;
    Status st;
    while (s.Step(&st)) out.push_back(ReadAttachment(s));
    MAPKEEP_RETURN_IF_ERROR(st);
    return out;
  }

  // ---- integrity ----
  Result<std::vector<BlobReference>> AllBlobReferences() override {
    std::lock_guard lock(mu_);
    std::vector<BlobReference> out;
    {
      MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(
          "SELECT m.blob, maps.name, m.from_version, m.tx, m.ty FROM manifests m JOIN maps ON "
          "maps.id = m.map_id"));
      Status st;
      while (s.Step(&st)) {
        out.push_back({s.Text(0), "map " + s.Text(1) + " v" + std::to_string(s.Int(2)) +
                                      " tile (" + std::to_string(s.Int(3)) + "," +
                                      std::to_string(s.Int(4)) + ")"});
      }
      MAPKEEP_RETURN_IF_ERROR(st);
    }
    {
      MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(
          "SELECT v.delta_added_blob, v.delta_removed_blob, maps.name, v.version FROM versions v "
          "JOIN maps ON maps.id = v.map_id"));
      Status st;
      while (s.Step(&st)) {
        const std::string where = "map " + s.Text(2) + " v" + std::to_string(s.Int(3));
        if (!s.Text(0).empty()) out.push_back({s.Text(0), where + " delta added"});
        if (!s.Text(1).empty()) out.push_back({s.Text(1), where + " delta removed"});
      }
      MAPKEEP_RETURN_IF_ERROR(st);
    }
    {
      MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(
          "SELECT a.blob, maps.name, a.version, a.name FROM attachments a JOIN maps ON maps.id = "
          "a.map_id"));
      Status st;
      while (s.Step(&st)) {
        out.push_back({s.Text(0), "map " + s.Text(1) + " v" + std::to_string(s.Int(2)) +
                                      " attachment " + s.Text(3)});
      }
      MAPKEEP_RETURN_IF_ERROR(st);
    }
    return out;
  }

  Result<std::vector<std::string>> CheckIntegrity() override {
    std::lock_guard lock(mu_);
    std::vector<std::string> problems;
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("PRAGMA integrity_check"));
    Status st;
    while (s.Step(&st)) {
      const std::string line = s.Text(0);
      if (line != "ok") problems.push_back("mapkeep.db: " + line);
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    // Versions must be a gap-free line 1..head per map.
    MAPKEEP_ASSIGN_OR_RETURN(auto q, Prepare(
        "SELECT maps.name, maps.head, COUNT(v.version), COALESCE(MAX(v.version), 0) FROM maps "
        "LEFT JOIN versions v ON v.map_id = maps.id GROUP BY maps.id"));
    while (q.Step(&st)) {
      if (q.Int(1) != q.Int(2) || q.Int(1) != q.Int(3)) {
        problems.push_back("map " + q.Text(0) + ": head " + std::to_string(q.Int(1)) + " but " +
                           std::to_string(q.Int(2)) + " versions (max " +
                           std::to_string(q.Int(3)) + ")");
      }
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return problems;
  }

 private:
  Status Exec(const char* sql) {
    char* err = nullptr;
    if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
      std::string m = std::string("sqlite: ") + sql + ": " + (err ? err : "?");
      sqlite3_free(err);
      return Status::IoError(m);
    }
    return Status::Ok();
  }
  Status ExecScript(const char* sql) { return Exec(sql); }

  Result<Stmt> Prepare(const std::string& sql) {
    auto it = cache_.find(sql);
    if (it == cache_.end()) {
      sqlite3_stmt* s = nullptr;
      if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) {
        return Status::Internal(std::string("sqlite prepare: ") + sqlite3_errmsg(db_) + ": " + sql);
      }
      it = cache_.emplace(sql, s).first;
    }
    return Stmt(db_, it->second);
  }

  Result<uint32_t> HeadLocked(int64_t map_id) {
    MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("SELECT head FROM maps WHERE id = ?"));
    s.Bind(1, map_id);
    Status st;
    if (s.Step(&st)) return static_cast<uint32_t>(s.Int(0));
    MAPKEEP_RETURN_IF_ERROR(st);
    return Status::NotFound("no map with id " + std::to_string(map_id));
  }

  Result<uint32_t> CommitLocked(int64_t map_id, uint32_t expected_parent, const VersionRecord& v,
                                const std::vector<TileChange>& changes) {
    MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, HeadLocked(map_id));
    if (head != expected_parent) {
      return Status::FailedPrecondition("the map's head moved: it is version " +
                                        std::to_string(head) + ", the commit expected " +
                                        std::to_string(expected_parent));
    }
    const uint32_t number = head + 1;
    {
      MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare(std::string("INSERT INTO versions(") + kVersionCols +
                                               ") VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)"));
      double T[16];
      Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> T_view(T);
      T_view = v.T_map_session.matrix();
      uint64_t counts[kNumChangeClasses];
      for (int i = 0; i < kNumChangeClasses; ++i) counts[i] = v.class_counts[i];
      s.Bind(1, map_id).Bind(2, int64_t{number}).Bind(3, int64_t{head}).Bind(4, v.created_us);
      s.Bind(5, v.session_id).Bind(6, v.job_id).Bind(7, v.author).Bind(8, v.message);
      s.BindBlob(9, T, sizeof(T));
      s.Bind(10, static_cast<int64_t>(v.num_points)).Bind(11, static_cast<int64_t>(v.num_tiles));
      s.Bind(12, static_cast<int64_t>(v.tiles_changed)).Bind(13, static_cast<int64_t>(v.points_added));
      s.Bind(14, static_cast<int64_t>(v.points_removed)).BindBlob(15, counts, sizeof(counts));
      s.Bind(16, v.delta_added_blob).Bind(17, v.delta_removed_blob).Bind(18, int64_t{v.rollback_of});
      MAPKEEP_RETURN_IF_ERROR(s.Run());
    }
    for (const TileChange& c : changes) {
      {
        MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("UPDATE manifests SET to_version = ? WHERE "
                                                 "map_id = ? AND tx = ? AND ty = ? AND to_version = ?"));
        s.Bind(1, int64_t{number}).Bind(2, map_id).Bind(3, int64_t{c.key.ix}).Bind(4, int64_t{c.key.iy});
        s.Bind(5, int64_t{kLiveVersion});
        MAPKEEP_RETURN_IF_ERROR(s.Run());
      }
      if (!c.blob.empty()) {
        MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("INSERT INTO manifests(map_id, tx, ty, "
                                                 "from_version, to_version, blob, points, bytes) "
                                                 "VALUES (?,?,?,?,?,?,?,?)"));
        s.Bind(1, map_id).Bind(2, int64_t{c.key.ix}).Bind(3, int64_t{c.key.iy}).Bind(4, int64_t{number});
        s.Bind(5, int64_t{kLiveVersion}).Bind(6, c.blob).Bind(7, static_cast<int64_t>(c.points));
        s.Bind(8, static_cast<int64_t>(c.bytes));
        MAPKEEP_RETURN_IF_ERROR(s.Run());
      }
    }
    {
      MAPKEEP_ASSIGN_OR_RETURN(auto s, Prepare("UPDATE maps SET head = ? WHERE id = ?"));
      MAPKEEP_RETURN_IF_ERROR(s.Bind(1, int64_t{number}).Bind(2, map_id).Run());
    }
    return number;
  }

  static MapRecord ReadMap(const Stmt& s) {
    MapRecord m;
    m.id = s.Int(0);
    m.name = s.Text(1);
    m.frame = s.Text(2);
    m.tile_size_m = s.Real(3);
    m.created_us = s.Int(4);
    m.metadata_json = s.Text(5);
    return m;
  }

  static VersionRecord ReadVersion(const Stmt& s) {
    VersionRecord v;
    v.map_id = s.Int(0);
    v.version = static_cast<uint32_t>(s.Int(1));
    v.parent = static_cast<uint32_t>(s.Int(2));
    v.created_us = s.Int(3);
    v.session_id = s.Text(4);
    v.job_id = s.Int(5);
    v.author = s.Text(6);
    v.message = s.Text(7);
    const std::string T = s.Blob(8);
    if (T.size() == 16 * sizeof(double)) {
      double m[16];
      std::memcpy(m, T.data(), sizeof(m));
      v.T_map_session.matrix() = Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(m);
    }
    v.num_points = static_cast<uint64_t>(s.Int(9));
    v.num_tiles = static_cast<uint64_t>(s.Int(10));
    v.tiles_changed = static_cast<uint64_t>(s.Int(11));
    v.points_added = static_cast<uint64_t>(s.Int(12));
    v.points_removed = static_cast<uint64_t>(s.Int(13));
    const std::string counts = s.Blob(14);
    if (counts.size() == kNumChangeClasses * sizeof(uint64_t)) {
      std::memcpy(v.class_counts.data(), counts.data(), counts.size());
    }
    v.delta_added_blob = s.Text(15);
    v.delta_removed_blob = s.Text(16);
    v.rollback_of = static_cast<uint32_t>(s.Int(17));
    return v;
  }

  static SessionRecord ReadSession(const Stmt& s) {
    SessionRecord r;
    r.id = s.Text(0);
    r.path = s.Text(1);
    r.is_directory = s.Int(2) != 0;
    r.bytes = static_cast<uint64_t>(s.Int(3));
    r.checksum = static_cast<uint64_t>(s.Int(4));
    r.created_us = s.Int(5);
    r.expires_us = s.Int(6);
    r.robot = s.Text(7);
    return r;
  }

  static JobRecord ReadJob(const Stmt& s) {
    JobRecord j;
    j.id = s.Int(0);
    j.kind = s.Text(1);
    j.map = s.Text(2);
    j.session_id = s.Text(3);
    j.params_json = s.Text(4);
    j.state = ParseJobState(s.Text(5)).value_or(JobState::kFailed);
    j.stage = s.Text(6);
    j.progress = s.Real(7);
    j.attempts = static_cast<int>(s.Int(8));
    j.error = s.Text(9);
    j.result_json = s.Text(10);
    j.version = static_cast<uint32_t>(s.Int(11));
    j.created_us = s.Int(12);
    j.updated_us = s.Int(13);
    return j;
  }

  static AttachmentRecord ReadAttachment(const Stmt& s) {
    AttachmentRecord a;
    a.name = s.Text(0);
    a.version = static_cast<uint32_t>(s.Int(1));
    a.blob = s.Text(2);
    a.bytes = static_cast<uint64_t>(s.Int(3));
    a.created_us = s.Int(4);
    return a;
  }

  std::mutex mu_;
  sqlite3* db_;
  std::unordered_map<std::string, sqlite3_stmt*> cache_;
};

}  // namespace

Result<std::unique_ptr<MetadataStore>> OpenSqliteMetadata(const std::string& path,
                                                          const SqliteOptions& options) {
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(path.c_str(), &db,
                                 SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                                 nullptr);
  if (rc != SQLITE_OK) {
    std::string m = path + ": cannot open: " + (db ? sqlite3_errmsg(db) : "out of memory");
    sqlite3_close(db);
    return Status::IoError(m);
  }
  sqlite3_busy_timeout(db, options.busy_timeout_ms);
  auto store = std::make_unique<SqliteMetadata>(db);
  MAPKEEP_RETURN_IF_ERROR(store->Init().WithContext(path));
  return std::unique_ptr<MetadataStore>(std::move(store));
}

}  // namespace mapkeep::storage
