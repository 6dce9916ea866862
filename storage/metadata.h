#pragma once
// MetadataStore: the store's metadata (maps, versions, manifests, tags, sessions, jobs,
// attachments) behind an interface, so that a PostgreSQL backend can replace the SQLite one
// (OpenSqliteMetadata) for multi-node deployments. Blob bytes never go through it.
//
// Contract for every implementation:
//  - Each call is atomic (one transaction); CommitVersion in particular makes the version, its
//    manifest changes and its stats visible all at once or not at all, durably (SQLite: WAL,
//    synchronous=FULL) before it returns OK.
//  - Versions of a map form a line 1, 2, 3, ...: CommitVersion fails with FailedPrecondition
//    when the map's head is not `expected_parent` (optimistic concurrency).
//  - Manifests are stored as validity ranges: a row (tile, blob, from_version, to_version)
//    means the tile holds `blob` in versions from_version <= v < to_version
//    (to_version = kLiveVersion while it is in the head). A commit therefore touches only the
//    rows of the tiles it changes.
//  - Thread-safe: calls may come from any thread (the SQLite implementation serializes them on
//    one connection; cross-process access is handled by SQLite's locking + busy timeout; the
//    PostgreSQL one keeps a connection pool and lets the server's row locks order them).
//  - Times are microseconds since the Unix epoch.

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::storage {

inline constexpr uint32_t kLiveVersion = 0x7FFFFFFF;

/// A tile of the map's 2D grid: it covers [ix*s, (ix+1)*s) x [iy*s, (iy+1)*s) x all z, with
/// s = the map's tile size; its origin (for blob deltas) is (ix*s, iy*s, 0).
struct TileKey {
  int32_t ix = 0;
  int32_t iy = 0;
  friend bool operator==(const TileKey&, const TileKey&) = default;
  friend auto operator<=>(const TileKey&, const TileKey&) = default;
};

/// An inclusive range of tile indices (for bbox queries).
struct TileRange {
  int32_t ix0 = 0, iy0 = 0, ix1 = -1, iy1 = -1;
  bool Contains(const TileKey& k) const {
    return k.ix >= ix0 && k.ix <= ix1 && k.iy >= iy0 && k.iy <= iy1;
  }
};

struct MapRecord {
  int64_t id = 0;
  std::string name;
  std::string frame;          // description of the map frame (e.g. "site ENU, origin ...")
  double tile_size_m = 25.0;
  int64_t created_us = 0;
  std::string metadata_json;  // free-form JSON object text (site, CRS, notes), opaque here
};

/// Counts per ChangeClass (index = ChangeClass value).
using ClassCounts = std::array<uint64_t, kNumChangeClasses>;

struct VersionRecord {
  int64_t map_id = 0;
  uint32_t version = 0;
  uint32_t parent = 0;        // 0 for the first version
  int64_t created_us = 0;
  std::string session_id;     // "" when not made from a session
  int64_t job_id = 0;         // 0 when not made by a job
  std::string author;         // robot or operator
  std::string message;
  Isometry3d T_map_session = Isometry3d::Identity();
  // statistics
  uint64_t num_points = 0;    // points in the whole version
  uint64_t num_tiles = 0;     // tiles in the whole version
  uint64_t tiles_changed = 0; // tiles added, modified or deleted relative to the parent
  uint64_t points_added = 0;  // points in the delta log "added"
  uint64_t points_removed = 0;
  ClassCounts class_counts{};
  std::string delta_added_blob;    // blob id ("" = empty)
  std::string delta_removed_blob;  // blob id ("" = empty)
  uint32_t rollback_of = 0;   // the version this one restores (0 = not a rollback)
};

struct ManifestEntry {
  TileKey key;
  std::string blob;   // blob id (16 hex digits)
  uint64_t points = 0;
  uint64_t bytes = 0; // blob file size
};

/// One manifest row: the tile held `blob` in versions [from_version, to_version).
struct ManifestRange {
  ManifestEntry entry;
  uint32_t from_version = 0;
  uint32_t to_version = kLiveVersion;
};

/// A tile change of a commit: blob empty = the tile is deleted.
struct TileChange {
  TileKey key;
  std::string blob;
  uint64_t points = 0;
  uint64_t bytes = 0;
};

struct TagRecord {
  std::string label;
  uint32_t version = 0;
  int64_t created_us = 0;
};

struct SessionRecord {
  std::string id;             // "s" + 16 hex digits of the content checksum
  std::string path;           // relative to the store root ("sessions/<id>.bin" or dir)
  bool is_directory = false;
  uint64_t bytes = 0;
  uint64_t checksum = 0;      // XXH64 of the bytes (directory: of the sorted file list+bytes)
  int64_t created_us = 0;
  int64_t expires_us = 0;     // 0 = kept forever; PruneSessions removes it after this time
  std::string robot;
};

enum class JobState { kQueued, kRunning, kSucceeded, kFailed, kCancelled };
const char* JobStateName(JobState s);
std::optional<JobState> ParseJobState(const std::string& s);

struct JobRecord {
  int64_t id = 0;
  std::string kind;           // e.g. "process-session"
  std::string map;            // map name
  std::string session_id;
  std::string params_json;    // opaque to the store
  JobState state = JobState::kQueued;
  std::string stage;          // current stage name ("align", ...)
  double progress = 0.0;      // [0, 1] within the job
  int attempts = 0;           // number of times it was claimed
  std::string error;          // last error message
  std::string result_json;    // opaque to the store
  uint32_t version = 0;       // the map version it committed (0 = none)
  int64_t created_us = 0;
  int64_t updated_us = 0;
};

/// Fields UpdateJob changes: each optional is applied when set.
struct JobUpdate {
  std::optional<JobState> state;
  std::optional<std::string> stage;
  std::optional<double> progress;
  std::optional<std::string> error;
  std::optional<std::string> result_json;
  std::optional<uint32_t> version;
  std::optional<int> attempts;
};

struct JobFilter {
  std::optional<JobState> state;
  std::optional<std::string> map;
  size_t limit = 1000;        // newest first
};

struct AttachmentRecord {
  std::string name;
  uint32_t version = 0;
  std::string blob;
  uint64_t bytes = 0;         // size of the attached bytes (uncompressed)
  int64_t created_us = 0;
};

/// Where a referenced blob is used (fsck reports).
struct BlobReference {
  std::string blob;
  std::string where;          // "map site v3 tile (2,-1)", "map site v3 delta added", ...
};

class MetadataStore {
 public:
  virtual ~MetadataStore() = default;

  // ---- maps ----
  /// AlreadyExists when the name is taken. Returns the id.
  virtual Result<int64_t> CreateMap(const MapRecord& map) = 0;
  virtual Result<std::vector<MapRecord>> ListMaps() = 0;
  /// NotFound naming the map.
  virtual Result<MapRecord> GetMap(const std::string& name) = 0;

  // ---- versions ----
  virtual Result<std::vector<VersionRecord>> ListVersions(int64_t map_id) = 0;
  virtual Result<VersionRecord> GetVersion(int64_t map_id, uint32_t version) = 0;
  /// 0 when the map has no version yet.
  virtual Result<uint32_t> Head(int64_t map_id) = 0;
  /// The manifest of `version`, restricted to `range` when set, sorted by key.
  virtual Result<std::vector<ManifestEntry>> GetManifest(int64_t map_id, uint32_t version,
                                                         std::optional<TileRange> range) = 0;
  /// Manifest rows of tiles in `range` (all tiles when unset), any version.
  virtual Result<std::vector<ManifestRange>> GetManifestRanges(int64_t map_id,
                                                               std::optional<TileRange> range) = 0;
  /// Atomically: checks head == expected_parent (FailedPrecondition otherwise), inserts the
  /// version (number expected_parent + 1, filled into the returned record's `version`), closes
  /// the rows of changed tiles and opens rows for the new blobs.
  virtual Result<uint32_t> CommitVersion(int64_t map_id, uint32_t expected_parent,
                                         const VersionRecord& version,
                                         const std::vector<TileChange>& changes) = 0;

  // ---- tags ----
  /// AlreadyExists when the label is taken in this map.
  virtual Status AddTag(int64_t map_id, const std::string& label, uint32_t version) = 0;
  virtual Result<std::vector<TagRecord>> ListTags(int64_t map_id) = 0;

  // ---- sessions ----
  virtual Status InsertSession(const SessionRecord& session) = 0;
  virtual Result<SessionRecord> GetSession(const std::string& id) = 0;
  virtual Result<std::vector<SessionRecord>> ListSessions() = 0;
  virtual Status DeleteSession(const std::string& id) = 0;

  // ---- jobs ----
  virtual Result<int64_t> EnqueueJob(const JobRecord& job) = 0;
  virtual Result<std::optional<JobRecord>> ClaimNextJob() = 0;
  virtual Status UpdateJob(int64_t id, const JobUpdate& update) = 0;
  virtual Result<JobRecord> GetJob(int64_t id) = 0;
  virtual Result<std::vector<JobRecord>> ListJobs(const JobFilter& filter) = 0;
  /// At a node's start: its jobs left running by its previous run go back to queued (attempts
  /// kept). SQLite (one machine): every running job. PostgreSQL (several nodes): the jobs this
  /// node held, and any whose lease expired; never a live node's job.
  virtual Result<int> RequeueRunningJobs() = 0;
  /// Heartbeat of a running job claimed by this node: extends its lease (PostgreSQL) so that no
  /// other node re-queues it. FailedPrecondition when the job is no longer this node's running
  /// job (its lease expired and it was re-queued or claimed elsewhere): the caller must stop
  /// working on it and not record its end. SQLite has no leases: always Ok.
  virtual Status RenewJobLease(int64_t /*id*/) { return Status::Ok(); }

  // ---- attachments ----
  /// Replaces an attachment of the same (map, version, name).
  virtual Status PutAttachment(int64_t map_id, const AttachmentRecord& a) = 0;
  virtual Result<AttachmentRecord> GetAttachment(int64_t map_id, uint32_t version,
                                                 const std::string& name) = 0;
  virtual Result<std::vector<AttachmentRecord>> ListAttachments(int64_t map_id,
                                                                uint32_t version) = 0;

  // ---- integrity ----
  /// Every blob referenced by any committed row (manifests, delta logs, attachments).
  virtual Result<std::vector<BlobReference>> AllBlobReferences() = 0;
  /// Backend self-check (SQLite: PRAGMA integrity_check); empty = fine.
  virtual Result<std::vector<std::string>> CheckIntegrity() = 0;

  // ---- garbage collection across nodes (mark in the database, sweep after a grace period) ----
  /// True when the blob marks below are implemented (PostgreSQL). Without them (SQLite) MapStore
  /// collects by file modification time, as it always did.
  virtual bool HasBlobMarks() const { return false; }
  /// Records `unreferenced` (blobs on disk that no committed row references) as marked now,
  /// keeping the time of an existing mark; drops the marks of every other blob.
  virtual Status MarkBlobs(const std::vector<std::string>& /*unreferenced*/) {
    return Status::Unsupported("blob marks");
  }
  /// For each blob marked at least `grace_s` seconds ago (database clock) and still
  /// unreferenced: removes its mark and calls remove(blob) in one transaction that holds the
  /// mark's row lock, so that a concurrent UnmarkBlob (a writer re-using the blob) waits for it
  /// and then finds the file gone. Returns how many were removed.
  virtual Result<uint64_t> SweepBlobs(int64_t /*grace_s*/,
                                      const std::function<Status(const std::string&)>& /*remove*/) {
    return Status::Unsupported("blob marks");
  }
  /// Called by a writer before it writes or re-uses blob `id`: drops its mark (waiting for a
  /// sweep of it in progress).
  virtual Status UnmarkBlob(const std::string& /*id*/) { return Status::Ok(); }

  // ---- monitoring ----
  /// Event counters kept by the backend (PostgreSQL: "lease_expiries"); empty for SQLite.
  virtual Result<std::vector<std::pair<std::string, int64_t>>> Counters() {
    return std::vector<std::pair<std::string, int64_t>>{};
  }
};

struct SqliteOptions {
  int busy_timeout_ms = 10000;
};

/// Opens (creating when absent) the SQLite metadata database at `path`, in WAL mode with
/// synchronous=FULL, and migrates its schema (schema_version table).
Result<std::unique_ptr<MetadataStore>> OpenSqliteMetadata(const std::string& path,
                                                          const SqliteOptions& options = {});

struct PostgresOptions {
  /// This node's name in the jobs it claims (jobs.owner). It should stay the same across
  /// restarts of a node (RequeueRunningJobs re-queues its own jobs at once); empty = host name.
  std::string node_id;
  /// A claimed job is this node's for lease_s seconds (database clock), renewed by
  /// RenewJobLease; after that any node's ClaimNextJob re-queues it.
  double lease_s = 30.0;
  /// Connections kept open (calls beyond this wait for a free one).
  int max_connections = 8;
};

/// Connects to PostgreSQL (libpq conninfo, e.g. "host=db port=5432 dbname=mapkeep user=mapkeep")
/// and creates or checks the schema (schema_version table; concurrent first starts of several
/// nodes are serialized by an advisory lock). The same contract as the SQLite store; every call
/// is one transaction at READ COMMITTED, commits serialized per map by the map row's lock.
/// Thread-safe (a small connection pool). A lost connection is re-opened on the next call.
Result<std::unique_ptr<MetadataStore>> OpenPostgresMetadata(const std::string& conninfo,
                                                            const PostgresOptions& options = {});

}  // namespace mapkeep::storage
