// PostgreSQL implementation of MetadataStore (issue 25: several mapkeepd nodes sharing one
// store). Same tables and semantics as sqlite_metadata.cpp (docs/storage_format.md), plus:
//  - jobs.owner / jobs.lease_until: a claimed job belongs to one node until its lease (database
//    clock) runs out; RenewJobLease is the heartbeat; any node's ClaimNextJob re-queues jobs
//    whose lease expired, so a node killed mid-job loses nothing;
//  - versions_one_per_job: a unique index on versions(job_id) (job_id <> 0), so that a job whose
//    lease expired while its node was merely slow can never commit a second version;
//  - gc_marks: blobs marked unreferenced by a gc pass, swept by a later pass after the grace
//    period under the mark's row lock (MetadataStore::SweepBlobs);
//  - counters: lease_expiries (monitoring, deploy/MULTINODE.md).
//
// libpq (the C API) directly, wrapped in a few RAII types below, rather than libpqxx 6.4: the
// store needs a dozen parameterised statements and transactions, which libpq does in ~150 lines
// of wrapper; libpqxx would add a C++ library with exceptions to a layer that returns Status.
//
// Every call is one transaction at READ COMMITTED. CommitVersion takes the map row's lock
// (SELECT ... FOR UPDATE) before it checks the head, which serializes commits to one map across
// nodes; ClaimNextJob uses SELECT ... FOR UPDATE SKIP LOCKED so that claimers never wait for
// each other. Text ordering uses COLLATE "C" (byte order, as SQLite).

#include <libpq-fe.h>
#include <unistd.h>

#include <cctype>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>

#include "storage/metadata.h"

namespace mapkeep::storage {
namespace {

constexpr int kSchemaVersion = 1;
constexpr int64_t kSchemaLockKey = 0x6d61706b656570;  // "mapkeep": serializes schema creation

const char* kSchema = R"SQL(
CREATE TABLE IF NOT EXISTS schema_version(version INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS maps(
  id BIGSERIAL PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  frame TEXT NOT NULL,
  tile_size_m DOUBLE PRECISION NOT NULL,
  created_us BIGINT NOT NULL,
  metadata TEXT NOT NULL,
  head BIGINT NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS versions(
  map_id BIGINT NOT NULL REFERENCES maps(id),
  version BIGINT NOT NULL,
  parent BIGINT NOT NULL,
  created_us BIGINT NOT NULL,
  session_id TEXT NOT NULL,
  job_id BIGINT NOT NULL,
  author TEXT NOT NULL,
  message TEXT NOT NULL,
  t_map_session TEXT NOT NULL,
  num_points BIGINT NOT NULL,
  num_tiles BIGINT NOT NULL,
  tiles_changed BIGINT NOT NULL,
  points_added BIGINT NOT NULL,
  points_removed BIGINT NOT NULL,
  class_counts TEXT NOT NULL,
  delta_added_blob TEXT NOT NULL,
  delta_removed_blob TEXT NOT NULL,
  rollback_of BIGINT NOT NULL,
  PRIMARY KEY(map_id, version));
CREATE UNIQUE INDEX IF NOT EXISTS versions_one_per_job ON versions(job_id) WHERE job_id <> 0;
CREATE TABLE IF NOT EXISTS manifests(
  map_id BIGINT NOT NULL,
  tx INTEGER NOT NULL,
  ty INTEGER NOT NULL,
  from_version BIGINT NOT NULL,
  to_version BIGINT NOT NULL,
  blob TEXT NOT NULL,
  points BIGINT NOT NULL,
  bytes BIGINT NOT NULL,
  PRIMARY KEY(map_id, tx, ty, from_version));
CREATE INDEX IF NOT EXISTS manifests_by_to ON manifests(map_id, to_version);
CREATE INDEX IF NOT EXISTS manifests_by_blob ON manifests(blob);
CREATE TABLE IF NOT EXISTS tags(
  map_id BIGINT NOT NULL,
  label TEXT NOT NULL,
  version BIGINT NOT NULL,
  created_us BIGINT NOT NULL,
  PRIMARY KEY(map_id, label));
CREATE TABLE IF NOT EXISTS sessions(
  id TEXT PRIMARY KEY,
  path TEXT NOT NULL,
  is_directory BOOLEAN NOT NULL,
  bytes BIGINT NOT NULL,
  checksum BIGINT NOT NULL,
  created_us BIGINT NOT NULL,
  expires_us BIGINT NOT NULL,
  robot TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS jobs(
  id BIGSERIAL PRIMARY KEY,
  kind TEXT NOT NULL,
  map TEXT NOT NULL,
  session_id TEXT NOT NULL,
  params TEXT NOT NULL,
  state TEXT NOT NULL,
  stage TEXT NOT NULL,
  progress DOUBLE PRECISION NOT NULL,
  attempts INTEGER NOT NULL,
  error TEXT NOT NULL,
  result TEXT NOT NULL,
  version BIGINT NOT NULL,
  created_us BIGINT NOT NULL,
  updated_us BIGINT NOT NULL,
  owner TEXT NOT NULL DEFAULT '',
  lease_until TIMESTAMPTZ);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs(state, id);
CREATE TABLE IF NOT EXISTS attachments(
  map_id BIGINT NOT NULL,
  version BIGINT NOT NULL,
  name TEXT NOT NULL,
  blob TEXT NOT NULL,
  bytes BIGINT NOT NULL,
  created_us BIGINT NOT NULL,
  PRIMARY KEY(map_id, version, name));
CREATE TABLE IF NOT EXISTS gc_marks(
  blob TEXT PRIMARY KEY,
  marked_at TIMESTAMPTZ NOT NULL);
CREATE TABLE IF NOT EXISTS counters(
  name TEXT PRIMARY KEY,
  value BIGINT NOT NULL);
)SQL";

int64_t NowUs() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// ---- RAII over libpq ----

struct ResultDeleter {
  void operator()(PGresult* r) const { PQclear(r); }
};
using PgResult = std::unique_ptr<PGresult, ResultDeleter>;
struct ConnDeleter {
  void operator()(PGconn* c) const { PQfinish(c); }
};
using PgConn = std::unique_ptr<PGconn, ConnDeleter>;

/// Text-format statement parameters ($1, $2, ...); Null() binds SQL NULL.
class Params {
 public:
  Params& Add(int64_t v) { return Put(std::to_string(v)); }
  Params& Add(uint32_t v) { return Put(std::to_string(v)); }
  Params& Add(int v) { return Put(std::to_string(v)); }
  Params& Add(double v) {
    char buf[40];
    std::snprintf(buf, sizeof(buf), "%.17g", v);
    return Put(buf);
  }
  Params& Add(const std::string& v) { return Put(v); }
  Params& Add(const char* v) { return Put(v); }
  Params& Add(bool v) { return Put(v ? "true" : "false"); }
  template <class T>
  Params& AddOpt(const std::optional<T>& v) {
    if (v) return Add(*v);
    values_.emplace_back();
    null_.push_back(true);
    return *this;
  }
  int size() const { return static_cast<int>(values_.size()); }
  std::vector<const char*> Pointers() const {
    std::vector<const char*> p(values_.size());
    for (size_t i = 0; i < values_.size(); ++i) p[i] = null_[i] ? nullptr : values_[i].c_str();
    return p;
  }

 private:
  Params& Put(std::string s) {
    values_.push_back(std::move(s));
    null_.push_back(false);
    return *this;
  }
  std::vector<std::string> values_;
  std::vector<bool> null_;
};

/// Rows of a PGresult, read as text.
class Rows {
 public:
  explicit Rows(PgResult r) : r_(std::move(r)) {}
  int size() const { return PQntuples(r_.get()); }
  bool IsNull(int row, int col) const { return PQgetisnull(r_.get(), row, col) != 0; }
  std::string Text(int row, int col) const {
    return std::string(PQgetvalue(r_.get(), row, col),
                       static_cast<size_t>(PQgetlength(r_.get(), row, col)));
  }
  int64_t Int(int row, int col) const {
    return std::strtoll(PQgetvalue(r_.get(), row, col), nullptr, 10);
  }
  double Real(int row, int col) const {
    return std::strtod(PQgetvalue(r_.get(), row, col), nullptr);
  }
  bool Bool(int row, int col) const { return PQgetvalue(r_.get(), row, col)[0] == 't'; }
  /// Rows changed by an UPDATE/DELETE/INSERT.
  int64_t Affected() const {
    const char* n = PQcmdTuples(r_.get());
    return n && *n ? std::strtoll(n, nullptr, 10) : 0;
  }

 private:
  PgResult r_;
};

/// One connection in use: statements with the SQLSTATE of the last failure kept.
class Conn {
 public:
  explicit Conn(PGconn* c) : c_(c) {}
  Result<Rows> Exec(const std::string& sql, const Params& p = Params()) {
    sqlstate_.clear();
    const auto ptrs = p.Pointers();
    PgResult r(PQexecParams(c_, sql.c_str(), p.size(), nullptr, ptrs.data(), nullptr, nullptr, 0));
    const ExecStatusType st = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
    if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK) {
      const char* code = r ? PQresultErrorField(r.get(), PG_DIAG_SQLSTATE) : nullptr;
      sqlstate_ = code ? code : "";
      std::string msg = r ? PQresultErrorMessage(r.get()) : PQerrorMessage(c_);
      while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
      return Status::IoError("postgres: " + msg);
    }
    return Rows(std::move(r));
  }
  Status Run(const std::string& sql, const Params& p = Params()) { return Exec(sql, p).status(); }
  /// Several statements without parameters (the schema): the simple query protocol.
  Status Script(const char* sql) {
    PgResult r(PQexec(c_, sql));
    if (!r || PQresultStatus(r.get()) != PGRES_COMMAND_OK) {
      std::string msg = r ? PQresultErrorMessage(r.get()) : PQerrorMessage(c_);
      while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
      return Status::IoError("postgres: schema: " + msg);
    }
    return Status::Ok();
  }
  bool UniqueViolation() const { return sqlstate_ == "23505"; }
  bool Broken() const { return PQstatus(c_) != CONNECTION_OK; }

 private:
  PGconn* c_;
  std::string sqlstate_;
};

/// A small pool of connections; Acquire waits for a free one when max are in use.
class Pool {
 public:
  Pool(std::string conninfo, int max) : conninfo_(std::move(conninfo)), max_(std::max(1, max)) {}

  class Handle {
   public:
    Handle(Pool* pool, PgConn c) : pool_(pool), c_(std::move(c)), conn_(c_.get()) {}
    Handle(Handle&& o) noexcept : pool_(o.pool_), c_(std::move(o.c_)), conn_(c_.get()) {
      o.pool_ = nullptr;
    }
    ~Handle() {
      if (pool_) pool_->Release(std::move(c_));
    }
    Conn& operator*() { return conn_; }
    Conn* operator->() { return &conn_; }

   private:
    Pool* pool_;
    PgConn c_;
    Conn conn_;
  };

  Result<Handle> Acquire() {
    std::unique_lock lock(mu_);
    cv_.wait(lock, [&] { return !idle_.empty() || open_ < max_; });
    if (!idle_.empty()) {
      PgConn c = std::move(idle_.back());
      idle_.pop_back();
      if (PQstatus(c.get()) == CONNECTION_OK) return Handle(this, std::move(c));
      --open_;  // broken (server restarted): replaced below
    }
    ++open_;
    lock.unlock();
    PgConn c(PQconnectdb(conninfo_.c_str()));
    if (!c || PQstatus(c.get()) != CONNECTION_OK) {
      std::string msg = c ? PQerrorMessage(c.get()) : "out of memory";
      while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
      lock.lock();
      --open_;
      cv_.notify_one();
      return Status::IoError("postgres: cannot connect (" + Redacted() + "): " + msg);
    }
    // Quiet notices ("relation already exists, skipping") instead of printing them to stderr.
    PQsetNoticeProcessor(
        c.get(), [](void*, const char*) {}, nullptr);
    return Handle(this, std::move(c));
  }

  /// conninfo without its password (for error messages).
  std::string Redacted() const {
    std::string out;
    size_t i = 0;
    while (i < conninfo_.size()) {
      size_t j = conninfo_.find(' ', i);
      if (j == std::string::npos) j = conninfo_.size();
      std::string kv = conninfo_.substr(i, j - i);
      if (kv.rfind("password=", 0) == 0) kv = "password=***";
      if (!kv.empty()) out += (out.empty() ? "" : " ") + kv;
      i = j + 1;
    }
    return out;
  }

 private:
  void Release(PgConn c) {
    std::lock_guard lock(mu_);
    if (c && PQstatus(c.get()) == CONNECTION_OK && PQtransactionStatus(c.get()) == PQTRANS_IDLE) {
      idle_.push_back(std::move(c));
    } else {
      --open_;
    }
    cv_.notify_one();
  }

  std::string conninfo_;
  int max_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<PgConn> idle_;
  int open_ = 0;
};

std::string MatrixText(const Isometry3d& T) {
  std::string s;
  char buf[40];
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      std::snprintf(buf, sizeof(buf), "%.17g", T.matrix()(r, c));
      s += (s.empty() ? "" : " ") + std::string(buf);
    }
  return s;
}

Isometry3d ParseMatrix(const std::string& s) {
  Isometry3d T = Isometry3d::Identity();
  const char* p = s.c_str();
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) {
    char* end = nullptr;
    m(i / 4, i % 4) = std::strtod(p, &end);
    if (end == p) return T;
    p = end;
  }
  T.matrix() = m;
  return T;
}

std::string CountsText(const ClassCounts& c) {
  std::string s;
  for (size_t i = 0; i < c.size(); ++i) s += (i ? " " : "") + std::to_string(c[i]);
  return s;
}

ClassCounts ParseCounts(const std::string& s) {
  ClassCounts c{};
  const char* p = s.c_str();
  for (size_t i = 0; i < c.size(); ++i) {
    char* end = nullptr;
    c[i] = std::strtoull(p, &end, 10);
    if (end == p) break;
    p = end;
  }
  return c;
}

constexpr const char* kVersionCols =
    "map_id, version, parent, created_us, session_id, job_id, author, message, t_map_session, "
    "num_points, num_tiles, tiles_changed, points_added, points_removed, class_counts, "
    "delta_added_blob, delta_removed_blob, rollback_of";

constexpr const char* kJobCols =
    "id, kind, map, session_id, params, state, stage, progress, attempts, error, result, version, "
    "created_us, updated_us";

constexpr const char* kSessionCols =
    "id, path, is_directory, bytes, checksum, created_us, expires_us, robot";

MapRecord ReadMap(const Rows& r, int i) {
  MapRecord m;
  m.id = r.Int(i, 0);
  m.name = r.Text(i, 1);
  m.frame = r.Text(i, 2);
  m.tile_size_m = r.Real(i, 3);
  m.created_us = r.Int(i, 4);
  m.metadata_json = r.Text(i, 5);
  return m;
}

VersionRecord ReadVersion(const Rows& r, int i) {
  VersionRecord v;
  v.map_id = r.Int(i, 0);
  v.version = static_cast<uint32_t>(r.Int(i, 1));
  v.parent = static_cast<uint32_t>(r.Int(i, 2));
  v.created_us = r.Int(i, 3);
  v.session_id = r.Text(i, 4);
  v.job_id = r.Int(i, 5);
  v.author = r.Text(i, 6);
  v.message = r.Text(i, 7);
  v.T_map_session = ParseMatrix(r.Text(i, 8));
  v.num_points = static_cast<uint64_t>(r.Int(i, 9));
  v.num_tiles = static_cast<uint64_t>(r.Int(i, 10));
  v.tiles_changed = static_cast<uint64_t>(r.Int(i, 11));
  v.points_added = static_cast<uint64_t>(r.Int(i, 12));
  v.points_removed = static_cast<uint64_t>(r.Int(i, 13));
  v.class_counts = ParseCounts(r.Text(i, 14));
  v.delta_added_blob = r.Text(i, 15);
  v.delta_removed_blob = r.Text(i, 16);
  v.rollback_of = static_cast<uint32_t>(r.Int(i, 17));
  return v;
}

SessionRecord ReadSession(const Rows& r, int i) {
  SessionRecord s;
  s.id = r.Text(i, 0);
  s.path = r.Text(i, 1);
  s.is_directory = r.Bool(i, 2);
  s.bytes = static_cast<uint64_t>(r.Int(i, 3));
  s.checksum = static_cast<uint64_t>(r.Int(i, 4));
  s.created_us = r.Int(i, 5);
  s.expires_us = r.Int(i, 6);
  s.robot = r.Text(i, 7);
  return s;
}

JobRecord ReadJob(const Rows& r, int i) {
  JobRecord j;
  j.id = r.Int(i, 0);
  j.kind = r.Text(i, 1);
  j.map = r.Text(i, 2);
  j.session_id = r.Text(i, 3);
  j.params_json = r.Text(i, 4);
  j.state = ParseJobState(r.Text(i, 5)).value_or(JobState::kFailed);
  j.stage = r.Text(i, 6);
  j.progress = r.Real(i, 7);
  j.attempts = static_cast<int>(r.Int(i, 8));
  j.error = r.Text(i, 9);
  j.result_json = r.Text(i, 10);
  j.version = static_cast<uint32_t>(r.Int(i, 11));
  j.created_us = r.Int(i, 12);
  j.updated_us = r.Int(i, 13);
  return j;
}

AttachmentRecord ReadAttachment(const Rows& r, int i) {
  AttachmentRecord a;
  a.name = r.Text(i, 0);
  a.version = static_cast<uint32_t>(r.Int(i, 1));
  a.blob = r.Text(i, 2);
  a.bytes = static_cast<uint64_t>(r.Int(i, 3));
  a.created_us = r.Int(i, 4);
  return a;
}

class PostgresMetadata : public MetadataStore {
 public:
  PostgresMetadata(const std::string& conninfo, const PostgresOptions& o)
      : pool_(conninfo, o.max_connections), node_(o.node_id), lease_s_(o.lease_s) {
    if (node_.empty()) {
      char host[256] = {0};
      if (gethostname(host, sizeof(host) - 1) != 0) std::strcpy(host, "node");
      node_ = host;
    }
  }

  Status Init() {
    return InTx([&](Conn& c) -> Status {
             MAPKEEP_RETURN_IF_ERROR(
                 c.Run("SELECT pg_advisory_xact_lock($1)", Params().Add(kSchemaLockKey)));
             MAPKEEP_RETURN_IF_ERROR(c.Script(kSchema));
             MAPKEEP_ASSIGN_OR_RETURN(Rows r, c.Exec("SELECT version FROM schema_version"));
             if (r.size() == 0) {
               return c.Run("INSERT INTO schema_version(version) VALUES ($1)",
                            Params().Add(kSchemaVersion));
             }
             if (r.Int(0, 0) != kSchemaVersion) {
               return Status::Unsupported("postgres schema version " + r.Text(0, 0) +
                                          " (this build knows " + std::to_string(kSchemaVersion) +
                                          ")");
             }
             return Status::Ok();
           })
        .WithContext(pool_.Redacted());
  }

  // ---- maps ----
  Result<int64_t> CreateMap(const MapRecord& m) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto h, pool_.Acquire());
    auto r = h->Exec(
        "INSERT INTO maps(name, frame, tile_size_m, created_us, metadata, head) VALUES "
        "($1,$2,$3,$4,$5,0) RETURNING id",
        Params()
            .Add(m.name)
            .Add(m.frame)
            .Add(m.tile_size_m)
            .Add(m.created_us)
            .Add(m.metadata_json));
    if (!r.ok()) {
      if (h->UniqueViolation()) return Status::AlreadyExists("map '" + m.name + "' already exists");
      return r.status();
    }
    return r->Int(0, 0);
  }

  Result<std::vector<MapRecord>> ListMaps() override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("SELECT id, name, frame, tile_size_m, created_us, metadata FROM maps "
                      "ORDER BY name COLLATE \"C\""));
    std::vector<MapRecord> out;
    for (int i = 0; i < r.size(); ++i) out.push_back(ReadMap(r, i));
    return out;
  }

  Result<MapRecord> GetMap(const std::string& name) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("SELECT id, name, frame, tile_size_m, created_us, metadata FROM maps "
                      "WHERE name = $1",
                      Params().Add(name)));
    if (r.size() == 0) return Status::NotFound("no map named '" + name + "'");
    return ReadMap(r, 0);
  }

  // ---- versions ----
  Result<std::vector<VersionRecord>> ListVersions(int64_t map_id) override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r, Query(std::string("SELECT ") + kVersionCols +
                                               " FROM versions WHERE map_id = $1 ORDER BY version",
                                           Params().Add(map_id)));
    std::vector<VersionRecord> out;
    for (int i = 0; i < r.size(); ++i) out.push_back(ReadVersion(r, i));
    return out;
  }

  Result<VersionRecord> GetVersion(int64_t map_id, uint32_t version) override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r, Query(std::string("SELECT ") + kVersionCols +
                                               " FROM versions WHERE map_id = $1 AND version = $2",
                                           Params().Add(map_id).Add(version)));
    if (r.size() == 0)
      return Status::NotFound("version " + std::to_string(version) + " does not exist");
    return ReadVersion(r, 0);
  }

  Result<uint32_t> Head(int64_t map_id) override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r,
                             Query("SELECT head FROM maps WHERE id = $1", Params().Add(map_id)));
    if (r.size() == 0) return Status::NotFound("no map with id " + std::to_string(map_id));
    return static_cast<uint32_t>(r.Int(0, 0));
  }

  Result<std::vector<ManifestEntry>> GetManifest(int64_t map_id, uint32_t version,
                                                 std::optional<TileRange> range) override {
    std::string sql =
        "SELECT tx, ty, blob, points, bytes FROM manifests WHERE map_id = $1 AND from_version <= "
        "$2 "
        "AND to_version > $2";
    Params p;
    p.Add(map_id).Add(version);
    if (range) {
      sql += " AND tx BETWEEN $3 AND $4 AND ty BETWEEN $5 AND $6";
      p.Add(range->ix0).Add(range->ix1).Add(range->iy0).Add(range->iy1);
    }
    sql += " ORDER BY tx, ty";
    MAPKEEP_ASSIGN_OR_RETURN(Rows r, Query(sql, p));
    std::vector<ManifestEntry> out(static_cast<size_t>(r.size()));
    for (int i = 0; i < r.size(); ++i) {
      ManifestEntry& e = out[static_cast<size_t>(i)];
      e.key = {static_cast<int32_t>(r.Int(i, 0)), static_cast<int32_t>(r.Int(i, 1))};
      e.blob = r.Text(i, 2);
      e.points = static_cast<uint64_t>(r.Int(i, 3));
      e.bytes = static_cast<uint64_t>(r.Int(i, 4));
    }
    return out;
  }

  Result<std::vector<ManifestRange>> GetManifestRanges(int64_t map_id,
                                                       std::optional<TileRange> range) override {
    std::string sql =
        "SELECT tx, ty, blob, points, bytes, from_version, to_version FROM manifests WHERE map_id "
        "= $1";
    Params p;
    p.Add(map_id);
    if (range) {
      sql += " AND tx BETWEEN $2 AND $3 AND ty BETWEEN $4 AND $5";
      p.Add(range->ix0).Add(range->ix1).Add(range->iy0).Add(range->iy1);
    }
    sql += " ORDER BY from_version, tx, ty";
    MAPKEEP_ASSIGN_OR_RETURN(Rows r, Query(sql, p));
    std::vector<ManifestRange> out(static_cast<size_t>(r.size()));
    for (int i = 0; i < r.size(); ++i) {
      ManifestRange& m = out[static_cast<size_t>(i)];
      m.entry.key = {static_cast<int32_t>(r.Int(i, 0)), static_cast<int32_t>(r.Int(i, 1))};
      m.entry.blob = r.Text(i, 2);
      m.entry.points = static_cast<uint64_t>(r.Int(i, 3));
      m.entry.bytes = static_cast<uint64_t>(r.Int(i, 4));
      m.from_version = static_cast<uint32_t>(r.Int(i, 5));
      m.to_version = static_cast<uint32_t>(r.Int(i, 6));
    }
    return out;
  }

  Result<uint32_t> CommitVersion(int64_t map_id, uint32_t expected_parent, const VersionRecord& v,
                                 const std::vector<TileChange>& changes) override {
    uint32_t number = 0;
    bool job_committed = false;
    Status st = InTx([&](Conn& c) -> Status {
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows h, c.Exec("SELECT head FROM maps WHERE id = $1 FOR UPDATE", Params().Add(map_id)));
      if (h.size() == 0) return Status::NotFound("no map with id " + std::to_string(map_id));
      const auto head = static_cast<uint32_t>(h.Int(0, 0));
      if (head != expected_parent) {
        return Status::FailedPrecondition("the map's head moved: it is version " +
                                          std::to_string(head) + ", the commit expected " +
                                          std::to_string(expected_parent));
      }
      number = head + 1;
      Params p;
      p.Add(map_id)
          .Add(number)
          .Add(head)
          .Add(v.created_us)
          .Add(v.session_id)
          .Add(v.job_id)
          .Add(v.author);
      p.Add(v.message).Add(MatrixText(v.T_map_session)).Add(static_cast<int64_t>(v.num_points));
      p.Add(static_cast<int64_t>(v.num_tiles)).Add(static_cast<int64_t>(v.tiles_changed));
      p.Add(static_cast<int64_t>(v.points_added)).Add(static_cast<int64_t>(v.points_removed));
      p.Add(CountsText(v.class_counts))
          .Add(v.delta_added_blob)
          .Add(v.delta_removed_blob)
          .Add(v.rollback_of);
      auto ins =
          c.Exec(std::string("INSERT INTO versions(") + kVersionCols +
                     ") VALUES ($1,$2,$3,$4,$5,$6,$7,$8,$9,$10,$11,$12,$13,$14,$15,$16,$17,$18)",
                 p);
      if (!ins.ok()) {
        if (c.UniqueViolation() && v.job_id != 0) job_committed = true;
        return ins.status();
      }
      for (const TileChange& ch : changes) {
        MAPKEEP_RETURN_IF_ERROR(
            c.Run("UPDATE manifests SET to_version = $1 WHERE map_id = $2 AND tx = $3 AND "
                  "ty = $4 AND to_version = $5",
                  Params().Add(number).Add(map_id).Add(ch.key.ix).Add(ch.key.iy).Add(
                      static_cast<int64_t>(kLiveVersion))));
        if (!ch.blob.empty()) {
          MAPKEEP_RETURN_IF_ERROR(
              c.Run("INSERT INTO manifests(map_id, tx, ty, from_version, to_version, blob, "
                    "points, bytes) VALUES ($1,$2,$3,$4,$5,$6,$7,$8)",
                    Params()
                        .Add(map_id)
                        .Add(ch.key.ix)
                        .Add(ch.key.iy)
                        .Add(number)
                        .Add(static_cast<int64_t>(kLiveVersion))
                        .Add(ch.blob)
                        .Add(static_cast<int64_t>(ch.points))
                        .Add(static_cast<int64_t>(ch.bytes))));
        }
      }
      return c.Run("UPDATE maps SET head = $1 WHERE id = $2", Params().Add(number).Add(map_id));
    });
    if (job_committed) {
      return Status::AlreadyExists("job " + std::to_string(v.job_id) +
                                   " has committed a version already");
    }
    MAPKEEP_RETURN_IF_ERROR(st);
    return number;
  }

  // ---- tags ----
  Status AddTag(int64_t map_id, const std::string& label, uint32_t version) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto h, pool_.Acquire());
    Status st = h->Run("INSERT INTO tags(map_id, label, version, created_us) VALUES ($1,$2,$3,$4)",
                       Params().Add(map_id).Add(label).Add(version).Add(NowUs()));
    if (!st.ok() && h->UniqueViolation())
      return Status::AlreadyExists("tag '" + label + "' already exists");
    return st;
  }

  Result<std::vector<TagRecord>> ListTags(int64_t map_id) override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r,
                             Query("SELECT label, version, created_us FROM tags WHERE map_id = $1 "
                                   "ORDER BY version, label COLLATE \"C\"",
                                   Params().Add(map_id)));
    std::vector<TagRecord> out;
    for (int i = 0; i < r.size(); ++i)
      out.push_back({r.Text(i, 0), static_cast<uint32_t>(r.Int(i, 1)), r.Int(i, 2)});
    return out;
  }

  // ---- sessions ----
  Status InsertSession(const SessionRecord& s) override {
    return Query(
               "INSERT INTO sessions(id, path, is_directory, bytes, checksum, created_us, "
               "expires_us, robot) "
               "VALUES ($1,$2,$3,$4,$5,$6,$7,$8) ON CONFLICT (id) DO UPDATE SET path = "
               "EXCLUDED.path, "
               "is_directory = EXCLUDED.is_directory, bytes = EXCLUDED.bytes, checksum = "
               "EXCLUDED.checksum, "
               "created_us = EXCLUDED.created_us, expires_us = EXCLUDED.expires_us, robot = "
               "EXCLUDED.robot",
               Params()
                   .Add(s.id)
                   .Add(s.path)
                   .Add(s.is_directory)
                   .Add(static_cast<int64_t>(s.bytes))
                   .Add(static_cast<int64_t>(s.checksum))
                   .Add(s.created_us)
                   .Add(s.expires_us)
                   .Add(s.robot))
        .status();
  }
  Result<SessionRecord> GetSession(const std::string& id) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query(std::string("SELECT ") + kSessionCols + " FROM sessions WHERE id = $1",
                      Params().Add(id)));
    if (r.size() == 0) return Status::NotFound("no session '" + id + "'");
    return ReadSession(r, 0);
  }
  Result<std::vector<SessionRecord>> ListSessions() override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r, Query(std::string("SELECT ") + kSessionCols +
                                           " FROM sessions ORDER BY created_us, id COLLATE \"C\""));
    std::vector<SessionRecord> out;
    for (int i = 0; i < r.size(); ++i) out.push_back(ReadSession(r, i));
    return out;
  }
  Status DeleteSession(const std::string& id) override {
    return Query("DELETE FROM sessions WHERE id = $1", Params().Add(id)).status();
  }

  // ---- jobs ----
  Result<int64_t> EnqueueJob(const JobRecord& j) override {
    const int64_t now = NowUs();
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r,
        Query("INSERT INTO jobs(kind, map, session_id, params, state, stage, progress, "
              "attempts, error, result, version, created_us, updated_us) VALUES "
              "($1,$2,$3,$4,'queued','',0,0,'','',0,$5,$5) RETURNING id",
              Params().Add(j.kind).Add(j.map).Add(j.session_id).Add(j.params_json).Add(now)));
    return r.Int(0, 0);
  }

  Result<std::optional<JobRecord>> ClaimNextJob() override {
    std::optional<JobRecord> out;
    MAPKEEP_RETURN_IF_ERROR(InTx([&](Conn& c) -> Status {
      MAPKEEP_RETURN_IF_ERROR(RequeueExpired(c));
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows r,
          c.Exec(std::string(
                     "UPDATE jobs SET state = 'running', attempts = attempts + 1, owner = $1, "
                     "lease_until = now() + make_interval(secs => $2), updated_us = $3 WHERE id = "
                     "(SELECT id FROM jobs WHERE state = 'queued' ORDER BY id LIMIT 1 FOR UPDATE "
                     "SKIP LOCKED) RETURNING ") +
                     kJobCols,
                 Params().Add(node_).Add(lease_s_).Add(NowUs())));
      if (r.size() > 0) out = ReadJob(r, 0);
      return Status::Ok();
    }));
    return out;
  }

  Status UpdateJob(int64_t id, const JobUpdate& u) override {
    std::optional<std::string> state;
    if (u.state) state = JobStateName(*u.state);
    std::optional<int64_t> version;
    if (u.version) version = int64_t{*u.version};
    Params p;
    p.AddOpt(state)
        .AddOpt(u.stage)
        .AddOpt(u.progress)
        .AddOpt(u.error)
        .AddOpt(u.result_json)
        .AddOpt(version);
    p.AddOpt(u.attempts).Add(NowUs()).Add(id);
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("UPDATE jobs SET state = COALESCE($1, state), stage = COALESCE($2, stage), "
                      "progress = COALESCE($3, progress), error = COALESCE($4, error), "
                      "result = COALESCE($5, result), version = COALESCE($6, version), "
                      "attempts = COALESCE($7, attempts), updated_us = $8 WHERE id = $9",
                      p));
    if (r.Affected() == 0) return Status::NotFound("no job " + std::to_string(id));
    return Status::Ok();
  }

  Result<JobRecord> GetJob(int64_t id) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r,
        Query(std::string("SELECT ") + kJobCols + " FROM jobs WHERE id = $1", Params().Add(id)));
    if (r.size() == 0) return Status::NotFound("no job " + std::to_string(id));
    return ReadJob(r, 0);
  }

  Result<std::vector<JobRecord>> ListJobs(const JobFilter& f) override {
    std::optional<std::string> state;
    if (f.state) state = JobStateName(*f.state);
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query(std::string("SELECT ") + kJobCols +
                          " FROM jobs WHERE ($1::text IS NULL OR state = $1) AND ($2::text IS "
                          "NULL OR map = $2) ORDER BY id DESC LIMIT $3",
                      Params().AddOpt(state).AddOpt(f.map).Add(static_cast<int64_t>(f.limit))));
    std::vector<JobRecord> out;
    for (int i = 0; i < r.size(); ++i) out.push_back(ReadJob(r, i));
    return out;
  }

  Result<int> RequeueRunningJobs() override {
    int n = 0;
    MAPKEEP_RETURN_IF_ERROR(InTx([&](Conn& c) -> Status {
      MAPKEEP_RETURN_IF_ERROR(RequeueExpired(c, &n));
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows r, c.Exec("UPDATE jobs SET state = 'queued', stage = '', progress = 0, owner = '', "
                         "updated_us = $1 WHERE state = 'running' AND owner = $2",
                         Params().Add(NowUs()).Add(node_)));
      n += static_cast<int>(r.Affected());
      return Status::Ok();
    }));
    return n;
  }

  Status RenewJobLease(int64_t id) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("UPDATE jobs SET lease_until = now() + make_interval(secs => $1) WHERE "
                      "id = $2 AND state = 'running' AND owner = $3",
                      Params().Add(lease_s_).Add(id).Add(node_)));
    if (r.Affected() == 0) {
      return Status::FailedPrecondition("job " + std::to_string(id) +
                                        " is no longer running on node '" + node_ +
                                        "' (its lease expired)");
    }
    return Status::Ok();
  }

  // ---- attachments ----
  Status PutAttachment(int64_t map_id, const AttachmentRecord& a) override {
    return Query(
               "INSERT INTO attachments(map_id, version, name, blob, bytes, created_us) VALUES "
               "($1,$2,$3,$4,$5,$6) "
               "ON CONFLICT (map_id, version, name) DO UPDATE SET blob = EXCLUDED.blob, bytes = "
               "EXCLUDED.bytes, "
               "created_us = EXCLUDED.created_us",
               Params()
                   .Add(map_id)
                   .Add(a.version)
                   .Add(a.name)
                   .Add(a.blob)
                   .Add(static_cast<int64_t>(a.bytes))
                   .Add(a.created_us))
        .status();
  }
  Result<AttachmentRecord> GetAttachment(int64_t map_id, uint32_t version,
                                         const std::string& name) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("SELECT name, version, blob, bytes, created_us FROM attachments WHERE "
                      "map_id = $1 AND version = $2 AND name = $3",
                      Params().Add(map_id).Add(version).Add(name)));
    if (r.size() == 0)
      return Status::NotFound("no attachment '" + name + "' on version " + std::to_string(version));
    return ReadAttachment(r, 0);
  }
  Result<std::vector<AttachmentRecord>> ListAttachments(int64_t map_id, uint32_t version) override {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, Query("SELECT name, version, blob, bytes, created_us FROM attachments WHERE "
                      "map_id = $1 AND version = $2 ORDER BY name COLLATE \"C\"",
                      Params().Add(map_id).Add(version)));
    std::vector<AttachmentRecord> out;
    for (int i = 0; i < r.size(); ++i) out.push_back(ReadAttachment(r, i));
    return out;
  }

  // ---- integrity ----
  Result<std::vector<BlobReference>> AllBlobReferences() override {
    std::vector<BlobReference> out;
    MAPKEEP_RETURN_IF_ERROR(InTx([&](Conn& c) -> Status {
      // One snapshot for the three queries.
      MAPKEEP_RETURN_IF_ERROR(c.Run("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ"));
      out.clear();
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows m, c.Exec("SELECT m.blob, maps.name, m.from_version, m.tx, m.ty FROM manifests m "
                         "JOIN maps ON maps.id = m.map_id"));
      for (int i = 0; i < m.size(); ++i) {
        out.push_back({m.Text(i, 0), "map " + m.Text(i, 1) + " v" + m.Text(i, 2) + " tile (" +
                                         m.Text(i, 3) + "," + m.Text(i, 4) + ")"});
      }
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows v, c.Exec("SELECT v.delta_added_blob, v.delta_removed_blob, maps.name, v.version "
                         "FROM versions v JOIN maps ON maps.id = v.map_id"));
      for (int i = 0; i < v.size(); ++i) {
        const std::string where = "map " + v.Text(i, 2) + " v" + v.Text(i, 3);
        if (!v.Text(i, 0).empty()) out.push_back({v.Text(i, 0), where + " delta added"});
        if (!v.Text(i, 1).empty()) out.push_back({v.Text(i, 1), where + " delta removed"});
      }
      MAPKEEP_ASSIGN_OR_RETURN(
          Rows a, c.Exec("SELECT a.blob, maps.name, a.version, a.name FROM attachments a JOIN "
                         "maps ON maps.id = a.map_id"));
      for (int i = 0; i < a.size(); ++i) {
        out.push_back({a.Text(i, 0), "map " + a.Text(i, 1) + " v" + a.Text(i, 2) + " attachment " +
                                         a.Text(i, 3)});
      }
      return Status::Ok();
    }));
    return out;
  }

  Result<std::vector<std::string>> CheckIntegrity() override {
    std::vector<std::string> problems;
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows q, Query("SELECT maps.name, maps.head, COUNT(v.version), COALESCE(MAX(v.version), 0) "
                      "FROM maps LEFT JOIN versions v ON v.map_id = maps.id GROUP BY maps.id"));
    for (int i = 0; i < q.size(); ++i) {
      if (q.Int(i, 1) != q.Int(i, 2) || q.Int(i, 1) != q.Int(i, 3)) {
        problems.push_back("map " + q.Text(i, 0) + ": head " + q.Text(i, 1) + " but " +
                           q.Text(i, 2) + " versions (max " + q.Text(i, 3) + ")");
      }
    }
    // A tile is live at most once per version: no two overlapping ranges of one tile.
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows o, Query("SELECT maps.name, a.tx, a.ty, a.from_version, b.from_version FROM "
                      "manifests a JOIN manifests b ON a.map_id = b.map_id AND a.tx = b.tx AND "
                      "a.ty = b.ty AND a.from_version < b.from_version AND a.to_version > "
                      "b.from_version JOIN maps ON maps.id = a.map_id LIMIT 100"));
    for (int i = 0; i < o.size(); ++i) {
      problems.push_back("map " + o.Text(i, 0) + " tile (" + o.Text(i, 1) + "," + o.Text(i, 2) +
                         "): rows from v" + o.Text(i, 3) + " and v" + o.Text(i, 4) + " overlap");
    }
    return problems;
  }

  // ---- gc marks ----
  bool HasBlobMarks() const override { return true; }

  Status MarkBlobs(const std::vector<std::string>& unreferenced) override {
    std::string array = "{";
    for (size_t i = 0; i < unreferenced.size(); ++i) {
      for (char ch : unreferenced[i]) {
        if (!std::isxdigit(static_cast<unsigned char>(ch))) {
          return Status::InvalidArgument("gc: '" + unreferenced[i] + "' is not a blob id");
        }
      }
      array += (i ? "," : "") + unreferenced[i];
    }
    array += "}";
    return InTx([&](Conn& c) -> Status {
      MAPKEEP_RETURN_IF_ERROR(
          c.Run("DELETE FROM gc_marks WHERE NOT (blob = ANY($1::text[]))", Params().Add(array)));
      return c.Run(
          "INSERT INTO gc_marks(blob, marked_at) SELECT unnest($1::text[]), now() ON CONFLICT "
          "(blob) DO NOTHING",
          Params().Add(array));
    });
  }

  Result<uint64_t> SweepBlobs(int64_t grace_s,
                              const std::function<Status(const std::string&)>& remove) override {
    const double grace = static_cast<double>(std::max<int64_t>(grace_s, 0));
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows due,
        Query("SELECT blob FROM gc_marks WHERE marked_at <= now() - make_interval(secs => $1) "
              "ORDER BY blob",
              Params().Add(grace)));
    uint64_t removed = 0;
    for (int i = 0; i < due.size(); ++i) {
      const std::string blob = due.Text(i, 0);
      MAPKEEP_RETURN_IF_ERROR(InTx([&](Conn& c) -> Status {
        MAPKEEP_ASSIGN_OR_RETURN(
            Rows d, c.Exec("DELETE FROM gc_marks WHERE blob = $1 AND marked_at <= now() - "
                           "make_interval(secs => $2) RETURNING blob",
                           Params().Add(blob).Add(grace)));
        if (d.size() == 0) return Status::Ok();  // re-used meanwhile
        MAPKEEP_ASSIGN_OR_RETURN(
            Rows ref, c.Exec("SELECT EXISTS(SELECT 1 FROM manifests WHERE blob = $1) OR EXISTS("
                             "SELECT 1 FROM versions WHERE delta_added_blob = $1 OR "
                             "delta_removed_blob = $1) OR EXISTS(SELECT 1 FROM attachments "
                             "WHERE blob = $1)",
                             Params().Add(blob)));
        if (ref.Bool(0, 0)) return Status::Ok();  // committed since it was marked
        MAPKEEP_RETURN_IF_ERROR(remove(blob));
        ++removed;
        return Status::Ok();
      }));
    }
    return removed;
  }

  Status UnmarkBlob(const std::string& id) override {
    return Query("DELETE FROM gc_marks WHERE blob = $1", Params().Add(id)).status();
  }

  Result<std::vector<std::pair<std::string, int64_t>>> Counters() override {
    MAPKEEP_ASSIGN_OR_RETURN(Rows r,
                             Query("SELECT name, value FROM counters ORDER BY name COLLATE \"C\""));
    std::vector<std::pair<std::string, int64_t>> out;
    for (int i = 0; i < r.size(); ++i) out.emplace_back(r.Text(i, 0), r.Int(i, 1));
    return out;
  }

 private:
  /// One statement in its own (implicit) transaction.
  Result<Rows> Query(const std::string& sql, const Params& p = Params()) {
    MAPKEEP_ASSIGN_OR_RETURN(auto h, pool_.Acquire());
    return h->Exec(sql, p);
  }

  /// BEGIN; f(conn); COMMIT (ROLLBACK when f fails). A pooled connection found broken at BEGIN
  /// (the server restarted) is replaced once; nothing is retried after BEGIN succeeded.
  Status InTx(const std::function<Status(Conn&)>& f) {
    for (int attempt = 0;; ++attempt) {
      MAPKEEP_ASSIGN_OR_RETURN(auto h, pool_.Acquire());
      Status b = h->Run("BEGIN");
      if (!b.ok()) {
        if (h->Broken() && attempt == 0) continue;
        return b;
      }
      Status s = f(*h);
      if (!s.ok()) {
        (void)h->Run("ROLLBACK");
        return s;
      }
      Status c = h->Run("COMMIT");
      if (!c.ok()) (void)h->Run("ROLLBACK");
      return c;
    }
  }

  /// Running jobs whose lease ran out go back to queued (attempts kept), counted in
  /// counters.lease_expiries. SKIP LOCKED: claimers never wait for each other here.
  Status RequeueExpired(Conn& c, int* count = nullptr) {
    MAPKEEP_ASSIGN_OR_RETURN(
        Rows r, c.Exec("UPDATE jobs SET state = 'queued', stage = '', progress = 0, owner = '', "
                       "updated_us = $1 WHERE id IN (SELECT id FROM jobs WHERE state = 'running' "
                       "AND lease_until < now() FOR UPDATE SKIP LOCKED)",
                       Params().Add(NowUs())));
    const int64_t n = r.Affected();
    if (count) *count += static_cast<int>(n);
    if (n == 0) return Status::Ok();
    return c.Run(
        "INSERT INTO counters(name, value) VALUES ('lease_expiries', $1) ON CONFLICT (name) DO "
        "UPDATE SET "
        "value = counters.value + EXCLUDED.value",
        Params().Add(n));
  }

  Pool pool_;
  std::string node_;
  double lease_s_;
};

}  // namespace

Result<std::unique_ptr<MetadataStore>> OpenPostgresMetadata(const std::string& conninfo,
                                                            const PostgresOptions& options) {
  if (conninfo.empty()) return Status::InvalidArgument("postgres: conninfo is empty");
  if (!(options.lease_s > 0)) return Status::InvalidArgument("postgres: lease_s must be positive");
  auto store = std::make_unique<PostgresMetadata>(conninfo, options);
  MAPKEEP_RETURN_IF_ERROR(store->Init());
  return std::unique_ptr<MetadataStore>(std::move(store));
}

}  // namespace mapkeep::storage
