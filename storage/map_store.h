#pragma once
// MapStore: the versioned map store (issue 4; on-disk layout in docs/storage_format.md).
//
// A store is one directory: mapkeep.db (metadata, SQLite WAL), blobs/ (content-addressed,
// immutable blob files), sessions/ (raw uploads), tmp/ (per-instance temp files).
//
// Model. A map is cut into square tiles (tile_size_m, fixed at creation; 2D grid, z unbounded).
// A version is immutable and numbered 1, 2, ... per map, each the child of the previous one; its
// manifest says which blob holds each tile. Unchanged tiles share their blob with the parent,
// so a commit costs what it changes. Each version also carries a delta log: the points it
// removed (ProbPer-LiLo's delta map M_delta: obsolete structure, removed quasi-static objects)
// and the points it added, each with its change class, so any version is explained and diffed
// without recomputation.
//
// Several nodes (StoreOptions::postgres_conninfo): the metadata is in PostgreSQL and the
// directory (blobs/, sessions/, tmp/) is shared (NFS, CephFS); blob names are content hashes,
// so nodes writing the same blob write the same bytes, and every file goes temp -> fsync ->
// rename -> fsync(dir), which these file systems keep atomic.
//
// Crash safety. CommitVersion writes every new blob to tmp/, fsyncs it, renames it into blobs/,
// fsyncs the directories, and only then runs one metadata transaction (synchronous=FULL); it
// returns (acknowledges) after that transaction. A crash before the transaction leaves only
// unreferenced blobs (invisible; gc removes them after a grace period); one after leaves a
// complete version. Open() removes temp files of dead instances. Blob reads verify checksums:
// corrupt or missing blobs are reported as Corruption naming the blob and its use, never
// returned as data.
//
// Concurrency. MapStore is thread-safe. Any number of readers run while a writer commits;
// readers pin a version number and see exactly that version (versions are immutable and blobs
// of committed versions are never deleted). Commits to one map are serialized (in-process by a
// mutex, across processes by SQLite's write lock + the optimistic parent check); commits to
// different maps proceed in parallel up to the metadata transaction. Several processes may open
// the same store.

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <shared_mutex>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"
#include "storage/blob_format.h"
#include "storage/blob_store.h"
#include "storage/env.h"
#include "storage/metadata.h"

namespace mapkeep::storage {

struct StoreOptions {
  Env* env = nullptr;                 // nullptr = DefaultEnv(); not owned
  double default_tile_size_m = 25.0;  // used by CreateMap when tile_size_m <= 0
  EncodeOptions encode;               // tile/delta blob codec
  DecodeLimits limits;                // applied to every blob read
  int read_threads = 0;               // tile decode threads (0 = hardware concurrency)
  int64_t gc_grace_s = 3600;          // Gc removes unreferenced blobs older than this only
  int64_t session_retention_s = 0;    // 0 = sessions are kept forever
  uint64_t min_free_bytes = uint64_t{16} << 20;  // commits refuse (ResourceExhausted) below
  int busy_timeout_ms = 10000;        // SQLite busy timeout (other processes writing)
  /// Non-empty: the metadata lives in PostgreSQL (libpq conninfo) instead of <dir>/mapkeep.db,
  /// and <dir> is the blob/session directory shared by every node (issue 25). Gc then marks
  /// unreferenced blobs in the database and removes them at a later pass, once they have been
  /// marked for gc_grace_s (database clock) and are still unreferenced.
  std::string postgres_conninfo;
  PostgresOptions postgres;           // node id, job lease (used with postgres_conninfo only)
};

/// An axis-aligned box in the map frame's x-y plane (z unbounded), metres, inclusive.
struct BBox2d {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
};

/// Who/why of a new version (everything but the content).
struct VersionMeta {
  std::string author;
  std::string message;
  std::string session_id;
  int64_t job_id = 0;
  Isometry3d T_map_session = Isometry3d::Identity();
  /// Counts per change class; when unset they are counted from the delta logs' change field.
  std::optional<ClassCounts> class_counts;
};

/// The content of a commit: the tiles that change (tile -> its new full content, positions in
/// the map frame, every point inside the tile; an EMPTY cloud deletes the tile), and the delta
/// log. Tiles not listed are shared with the parent.
struct VersionUpdate {
  std::map<TileKey, PointCloud> tiles;
  PointCloud delta_removed;  // points removed relative to the parent (with `change` if known)
  PointCloud delta_added;    // points added relative to the parent
  VersionMeta meta;
};

struct CommitResult {
  uint32_t version = 0;
  uint64_t tiles_changed = 0;   // tiles added, modified or deleted
  uint64_t blobs_written = 0;   // new blob files (tiles + delta logs)
  uint64_t blobs_reused = 0;    // content already in the store (deduplicated)
  uint64_t bytes_written = 0;   // bytes of the new blob files
};

/// What a region-scoped job read (MapStore::ReadRegion, issue 22): the version, the tiles it
/// owns (the tile range of its box, whether a tile exists there or not), their manifest entries
/// at that version and all their points. CommitRegion commits against exactly this.
struct RegionRead {
  uint32_t version = 0;
  bool whole_map = false;            // read without a box: every tile of the map is owned
  TileRange range;                   // the owned tiles (whole_map: unused)
  std::vector<ManifestEntry> tiles;  // manifest of the owned tiles at `version`, sorted by key
  PointCloud cloud;                  // every point of those tiles (whole tiles), map frame
  uint64_t bytes = 0;                // blob bytes of those tiles
  bool Owns(const TileKey& k) const { return whole_map || range.Contains(k); }
};

/// Tile reads of a MapStore since it was opened (every ReadVersion / ReadTiles / ReadRegion /
/// Rollback tile; not delta logs or attachments): what tests and benches assert on.
struct TileReadCounters {
  uint64_t tiles = 0;
  uint64_t bytes = 0;  // blob file bytes
};

struct TileContent {
  TileKey key;
  PointCloud cloud;  // map frame
};

struct TileDiff {
  std::vector<TileKey> added;      // in b only
  std::vector<TileKey> removed;    // in a only
  std::vector<TileKey> modified;   // in both, different content
  uint64_t unchanged = 0;
};

struct DiffResult {
  uint32_t from = 0, to = 0;
  TileDiff tiles;
  /// Net point-level change from `from` to `to`, from the delta logs along the path (a point
  /// removed and re-added along the way cancels out). Clouds only when asked for.
  uint64_t points_added = 0;
  uint64_t points_removed = 0;
  ClassCounts added_by_class{};
  ClassCounts removed_by_class{};
  PointCloud added;
  PointCloud removed;
};

struct HistoryEntry {
  VersionRecord version;
  uint64_t tiles_changed = 0;        // in the region (whole map without bbox)
  uint64_t points_added = 0;         // delta-log points in the region
  uint64_t points_removed = 0;
  ClassCounts class_counts{};        // delta-log points in the region, per change class
};

struct FsckReport {
  uint64_t blobs_checked = 0;
  uint64_t bytes_checked = 0;
  uint64_t references = 0;
  std::vector<std::string> errors;        // corrupt/missing blobs, bad references, db problems
  std::vector<std::string> orphan_blobs;  // unreferenced blob ids (reclaimable by gc; not errors)
  uint64_t orphan_bytes = 0;
  std::vector<std::string> stale_tmp;     // temp entries of dead instances (removed at Open)
  bool ok() const { return errors.empty(); }
};

struct GcReport {
  uint64_t blobs_removed = 0;
  uint64_t bytes_removed = 0;
  uint64_t orphans_kept = 0;   // unreferenced but younger than the grace period
  uint64_t sessions_removed = 0;
};

class MapStore {
 public:
  /// Opens (creating when absent) the store in `dir`; runs recovery (stale temp files of dead
  /// instances are removed; uncommitted blobs are invisible and left to Gc).
  static Result<std::unique_ptr<MapStore>> Open(const std::string& dir,
                                                const StoreOptions& options = {});
  ~MapStore();
  MapStore(const MapStore&) = delete;
  MapStore& operator=(const MapStore&) = delete;

  const std::string& dir() const { return dir_; }
  MetadataStore* metadata() { return meta_.get(); }
  Env* env() { return env_; }

  // ---- maps ----
  /// tile_size_m <= 0: options.default_tile_size_m. InvalidArgument for a bad name
  /// ([A-Za-z0-9_.-], 1-128 chars); AlreadyExists when taken. The map has no version yet.
  Result<MapRecord> CreateMap(const std::string& name, double tile_size_m,
                              const std::string& frame = "map",
                              const std::string& metadata_json = "{}");
  Result<std::vector<MapRecord>> ListMaps();
  Result<MapRecord> GetMap(const std::string& name);

  // ---- versions ----
  Result<std::vector<VersionRecord>> ListVersions(const std::string& map);
  /// version 0 = head. NotFound when absent.
  Result<VersionRecord> GetVersion(const std::string& map, uint32_t version);
  /// 0 when the map has no version yet.
  Result<uint32_t> Head(const std::string& map);
  /// Manifest of a version (0 = head), optionally only tiles overlapping bbox.
  Result<std::vector<ManifestEntry>> GetManifest(const std::string& map, uint32_t version,
                                                 std::optional<BBox2d> bbox = std::nullopt);
  /// Tile covering map-frame (x, y).
  static TileKey TileOf(double x, double y, double tile_size_m);

  /// The whole version (0 = head) in the map frame, or only points inside bbox (reads only the
  /// overlapping tiles; decodes tiles in parallel). Tiles in key order, points in stored order.
  Result<PointCloud> ReadVersion(const std::string& map, uint32_t version,
                                 std::optional<BBox2d> bbox = std::nullopt);
  /// The given tiles of a version (0 = head); tiles absent from the version are omitted.
  Result<std::vector<TileContent>> ReadTiles(const std::string& map, uint32_t version,
                                             const std::vector<TileKey>& keys);
  /// The tiles of a version (0 = head) whose range overlaps bbox (the whole version without
  /// bbox), whole (points are not cropped to the box: a region commit rewrites whole tiles),
  /// decoded in parallel into one cloud, with the manifest entries they came from.
  Result<RegionRead> ReadRegion(const std::string& map, uint32_t version,
                                std::optional<BBox2d> bbox);
  /// The delta log of one version.
  Result<PointCloud> ReadDeltaAdded(const std::string& map, uint32_t version);
  Result<PointCloud> ReadDeltaRemoved(const std::string& map, uint32_t version);

  /// Commits a new version, child of `expected_parent` (0 for the first version). Fails with
  /// FailedPrecondition when the head moved (the caller redoes its work on the new head), with
  /// InvalidArgument when a tile cloud has points outside its tile or non-finite values, with
  /// ResourceExhausted when the disk is (nearly) full. On failure nothing is visible.
  Result<CommitResult> CommitVersion(const std::string& map, uint32_t expected_parent,
                                     const VersionUpdate& update);
  /// Tiles `cloud_map` (the whole new map) and commits only tiles whose content differs from
  /// the parent (tiles absent from the cloud are deleted). Delta logs as given.
  Result<CommitResult> CommitCloud(const std::string& map, uint32_t expected_parent,
                                   const PointCloud& cloud_map, const VersionMeta& meta,
                                   const PointCloud& delta_removed = {},
                                   const PointCloud& delta_added = {});
  /// Region-scoped commit (issue 22): `region_cloud` is the new content of the tiles `base`
  /// owns (every point must lie in an owned tile: InvalidArgument otherwise); only owned tiles
  /// whose content differs from `base` are written (an owned tile without points is deleted),
  /// every other tile of the manifest is left as it is. Optimistic concurrency per tile: when
  /// the head moved since base.version, the commit goes on the new head as long as every owned
  /// tile's manifest entry there equals base's (no tile added, removed or rewritten in the
  /// owned range); otherwise FailedPrecondition naming the tile (the caller redoes its work on
  /// the new head). Crash safety and the delta logs as CommitVersion.
  Result<CommitResult> CommitRegion(const std::string& map, const RegionRead& base,
                                    const PointCloud& region_cloud, const VersionMeta& meta,
                                    const PointCloud& delta_removed = {},
                                    const PointCloud& delta_added = {});
  /// Creates map `name` and commits `cloud_map` as version 1 (delta added = the cloud, change
  /// class newly_explored unless it has a change field). An existing map without versions (a
  /// failed earlier import) is re-used; AlreadyExists when the map has versions.
  Result<CommitResult> ImportMap(const std::string& name, const PointCloud& cloud_map,
                                 double tile_size_m, const VersionMeta& meta,
                                 const std::string& frame = "map",
                                 const std::string& metadata_json = "{}");
  /// Tile-level summary from the manifests and net point-level change from the delta logs,
  /// from version a to version b (either order). want_points: fill DiffResult::added/removed.
  Result<DiffResult> Diff(const std::string& map, uint32_t a, uint32_t b, bool want_points);
  /// Versions whose changed tiles intersect bbox (all versions without bbox), oldest first.
  Result<std::vector<HistoryEntry>> History(const std::string& map,
                                            std::optional<BBox2d> bbox = std::nullopt);
  /// A new version whose manifest equals version `to`'s (no tile blob is rewritten); its delta
  /// log is the exact point difference head -> to. History is never rewritten.
  Result<CommitResult> Rollback(const std::string& map, uint32_t to, const std::string& message,
                                const std::string& author);

  // ---- tags ----
  Status Tag(const std::string& map, uint32_t version, const std::string& label);
  Result<std::vector<TagRecord>> ListTags(const std::string& map);
  /// "12" or a tag label -> version number.
  Result<uint32_t> ResolveVersion(const std::string& map, const std::string& version_or_tag);

  // ---- integrity ----
  /// Verifies every referenced blob (exists, header + payload checksums, name == content
  /// hash), the metadata, and lists orphan blobs. verify_payloads=false checks existence and
  /// headers only.
  Result<FsckReport> Fsck(bool verify_payloads = true);
  /// Removes unreferenced blobs whose mtime is older than grace_s (options.gc_grace_s when
  /// negative) and expired sessions. Never removes a blob referenced by a committed version.
  Result<GcReport> Gc(int64_t grace_s = -1);

  // ---- sessions (raw uploads, kept so a job can be re-run) ----
  /// Stores bytes (e.g. a session archive); expected_checksum != 0 must equal XXH64(bytes)
  /// (Corruption otherwise). Idempotent: the same bytes give the same id.
  Result<SessionRecord> PutSession(std::span<const uint8_t> bytes, uint64_t expected_checksum,
                                   const std::string& robot = "");
  /// Copies a session directory (recursively) into the store.
  Result<SessionRecord> PutSessionDirectory(const std::string& src_dir,
                                            const std::string& robot = "");
  Result<SessionRecord> GetSession(const std::string& id);
  /// Absolute path of a stored session (file or directory).
  Result<std::string> SessionPath(const std::string& id);
  /// The bytes of a file session, checksum verified.
  Result<std::vector<uint8_t>> ReadSession(const std::string& id);

  // ---- jobs: the daemon's persistent queue (see JobRecord in metadata.h) ----
  /// Persists a queued job (durable when it returns) and returns its id.
  Result<int64_t> EnqueueJob(const JobRecord& job) { return meta_->EnqueueJob(job); }
  /// Atomically takes the oldest queued job, marks it running, increments attempts. nullopt
  /// when the queue is empty. Safe against concurrent claimers (threads and processes).
  Result<std::optional<JobRecord>> ClaimNextJob() { return meta_->ClaimNextJob(); }
  Status UpdateJob(int64_t id, const JobUpdate& u) { return meta_->UpdateJob(id, u); }
  Result<JobRecord> GetJob(int64_t id) { return meta_->GetJob(id); }
  Result<std::vector<JobRecord>> ListJobs(const JobFilter& f) { return meta_->ListJobs(f); }
  /// At daemon start: jobs left running by a dead process go back to queued (attempts kept).
  Result<int> RequeueRunningJobs() { return meta_->RequeueRunningJobs(); }

  // ---- attachments: named byte blobs per version (e.g. persistence history) ----
  Status PutAttachment(const std::string& map, uint32_t version, const std::string& name,
                       std::span<const uint8_t> bytes);
  Result<std::vector<uint8_t>> GetAttachment(const std::string& map, uint32_t version,
                                             const std::string& name);
  Result<std::vector<AttachmentRecord>> ListAttachments(const std::string& map, uint32_t version);

  TileReadCounters tile_reads() const {
    return {tiles_read_.load(std::memory_order_relaxed), bytes_read_.load(std::memory_order_relaxed)};
  }

  /// Path of a blob file (blobs/<2 hex>/<16 hex>.blob).
  std::string BlobPath(const std::string& blob_id) const;
  /// Where the blobs live (the directory implementation of blob_store.h).
  BlobStore* blobs() { return blobs_.get(); }

 private:
  MapStore(std::string dir, const StoreOptions& options, Env* env);
  Status Init();

  struct WrittenBlob {
    std::string id;
    uint64_t bytes = 0;
    bool reused = false;
  };
  /// Writes an encoded blob unless already present (then touches it); the caller syncs the
  /// batch (blobs_->Sync) before committing metadata.
  Result<WrittenBlob> WriteBlob(const std::vector<uint8_t>& encoded, BlobWriteBatch* batch);
  Result<std::vector<uint8_t>> ReadBlobFile(const std::string& blob_id, const std::string& what);
  /// Reads a blob file into *bytes; verify_name: check XXH64(file) == id (Corruption if not).
  Status ReadBlobInto(const std::string& blob_id, const std::string& what, bool verify_name,
                      std::vector<uint8_t>* bytes);
  Result<PointCloud> ReadPointBlob(const std::string& blob_id, const std::string& what);
  Result<std::vector<TileContent>> ReadEntries(const MapRecord& map, uint32_t version,
                                               const std::vector<ManifestEntry>& entries);
  /// Reads `entries` (tiles of one version) straight into one pre-sized cloud.
  Result<PointCloud> ReadConcatenated(const MapRecord& map, uint32_t version,
                                      const std::vector<ManifestEntry>& entries);
  Result<uint32_t> ResolveNumber(const MapRecord& map, uint32_t version);
  std::mutex& MapMutex(int64_t map_id);
  Result<CommitResult> CommitLocked(const MapRecord& map, uint32_t expected_parent,
                                    const VersionUpdate& update);
  Result<CommitResult> CommitChanges(const MapRecord& map, uint32_t expected_parent,
                                     std::vector<TileChange> changes,
                                     const std::vector<std::pair<TileKey, const PointCloud*>>& to_encode,
                                     const PointCloud& delta_removed, const PointCloud& delta_added,
                                     const VersionMeta& meta, uint32_t rollback_of);
  std::string TmpName();

  std::string dir_;
  StoreOptions options_;
  Env* env_;
  std::unique_ptr<MetadataStore> meta_;
  std::unique_ptr<BlobStore> blobs_;  // blobs/ below dir_ (blob_store.h)
  std::unique_ptr<FileLock> instance_lock_;
  std::string tmp_dir_;  // tmp/<instance>
  std::mutex maps_mu_;
  std::map<int64_t, std::unique_ptr<std::mutex>> map_mutexes_;
  std::shared_mutex gc_mu_;  // commits shared, gc exclusive
  std::mutex tmp_mu_;
  uint64_t tmp_counter_ = 0;
  std::atomic<uint64_t> tiles_read_{0}, bytes_read_{0};
};

/// Points of `a` whose exact position (float bits) is not in `b` (multiset semantics).
PointCloud PointDifference(const PointCloud& a, const PointCloud& b);

}  // namespace mapkeep::storage
