#include "storage/map_store.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <random>
#include <set>
#include <thread>
#include <unordered_map>
#include <unordered_set>

#include "storage/hash.h"

namespace mapkeep::storage {
namespace {

bool ValidName(const std::string& name) {
  if (name.empty() || name.size() > 128) return false;
  for (char c : name) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.')) {
      return false;
    }
  }
  return name != "." && name != "..";
}

TileRange RangeOf(const BBox2d& b, double s) {
  const double x0 = std::min(b.x0, b.x1), x1 = std::max(b.x0, b.x1);
  const double y0 = std::min(b.y0, b.y1), y1 = std::max(b.y0, b.y1);
  auto idx = [s](double v) {
    return static_cast<int32_t>(std::clamp(std::floor(v / s), -2.0e9, 2.0e9));
  };
  return {idx(x0), idx(y0), idx(x1), idx(y1)};
}

bool InBox(const Eigen::Vector3f& p, const BBox2d& b) {
  const double x0 = std::min(b.x0, b.x1), x1 = std::max(b.x0, b.x1);
  const double y0 = std::min(b.y0, b.y1), y1 = std::max(b.y0, b.y1);
  return p.x() >= x0 && p.x() <= x1 && p.y() >= y0 && p.y() <= y1;
}

Eigen::Vector3d TileOrigin(const TileKey& k, double s) {
  return {static_cast<double>(k.ix) * s, static_cast<double>(k.iy) * s, 0.0};
}

Eigen::Vector3d DeltaOrigin(const PointCloud& c) {
  if (c.empty()) return Eigen::Vector3d::Zero();
  const Eigen::AlignedBox3f b = c.Bounds();
  return b.min().cast<double>().array().floor().matrix();
}

std::string TileName(const TileKey& k) {
  return "(" + std::to_string(k.ix) + "," + std::to_string(k.iy) + ")";
}

void CountClasses(const PointCloud& c, ClassCounts* counts) {
  for (uint8_t v : c.change) {
    if (v < kNumChangeClasses) (*counts)[v]++;
  }
}

struct PosKey {
  uint32_t x, y, z;
  bool operator==(const PosKey&) const = default;
};
struct PosKeyHash {
  size_t operator()(const PosKey& k) const {
    return static_cast<size_t>(Hash64(&k, sizeof(k)));
  }
};
PosKey KeyOf(const Eigen::Vector3f& p) {
  PosKey k;
  std::memcpy(&k.x, &p.x(), 4);
  std::memcpy(&k.y, &p.y(), 4);
  std::memcpy(&k.z, &p.z(), 4);
  return k;
}

// Runs fn(i) for i in [0, n) on up to `threads` threads; returns the first error.
template <typename Fn>
Status ParallelTasks(size_t n, int threads, Fn&& fn) {
  size_t t = threads > 0 ? static_cast<size_t>(threads)
                         : std::max(1u, std::thread::hardware_concurrency());
  t = std::min(t, n);
  std::atomic<size_t> next{0};
  std::mutex mu;
  Status first;
  auto worker = [&] {
    for (;;) {
      const size_t i = next.fetch_add(1);
      if (i >= n) return;
      Status s = fn(i);
      if (!s.ok()) {
        std::lock_guard lock(mu);
        if (first.ok()) first = s;
        next.store(n);
      }
    }
  };
  if (t <= 1) {
    worker();
    return first;
  }
  std::vector<std::thread> pool;
  for (size_t k = 1; k < t; ++k) pool.emplace_back(worker);
  worker();
  for (auto& th : pool) th.join();
  return first;
}

}  // namespace

PointCloud PointDifference(const PointCloud& a, const PointCloud& b) {
  std::unordered_map<PosKey, uint32_t, PosKeyHash> count;
  count.reserve(b.size());
  for (const auto& p : b.points) count[KeyOf(p)]++;
  std::vector<uint8_t> keep(a.size(), 1);
  for (size_t i = 0; i < a.size(); ++i) {
    auto it = count.find(KeyOf(a.points[i]));
    if (it != count.end() && it->second > 0) {
      it->second--;
      keep[i] = 0;
    }
  }
  return a.Filter(keep);
}

// ---------------------------------------------------------------------------------------------

MapStore::MapStore(std::string dir, const StoreOptions& options, Env* env)
    : dir_(std::move(dir)), options_(options), env_(env) {}

MapStore::~MapStore() {
  if (!tmp_dir_.empty()) (void)env_->RemoveDirRecursive(tmp_dir_);
  if (instance_lock_) {
    instance_lock_.reset();
    (void)env_->RemoveFile(tmp_dir_ + ".lock");
  }
}

Result<std::unique_ptr<MapStore>> MapStore::Open(const std::string& dir,
                                                 const StoreOptions& options) {
  if (dir.empty()) return Status::InvalidArgument("store directory is empty");
  Env* env = options.env ? options.env : DefaultEnv();
  std::string d = dir;
  while (d.size() > 1 && d.back() == '/') d.pop_back();
  std::unique_ptr<MapStore> store(new MapStore(d, options, env));
  MAPKEEP_RETURN_IF_ERROR(store->Init().WithContext(d));
  return store;
}

Status MapStore::Init() {
  MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(dir_));
  MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(dir_ + "/sessions"));
  MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(dir_ + "/tmp"));
  // Blobs in <dir>/blobs (a fresh layout is synced, with <dir> itself); temp files in this
  // instance's tmp/ directory (set below, before any write).
  MAPKEEP_ASSIGN_OR_RETURN(blobs_, OpenDirBlobStore(env_, dir_, [this] { return TmpName(); }));
  if (!options_.postgres_conninfo.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(meta_, OpenPostgresMetadata(options_.postgres_conninfo, options_.postgres));
  } else {
    SqliteOptions so;
    so.busy_timeout_ms = options_.busy_timeout_ms;
    MAPKEEP_ASSIGN_OR_RETURN(meta_, OpenSqliteMetadata(dir_ + "/mapkeep.db", so));
  }

  // Recovery: temp directories whose owner (flock on <dir>.lock) is gone.
  const std::string tmp = dir_ + "/tmp";
  MAPKEEP_ASSIGN_OR_RETURN(auto entries, env_->ListDir(tmp));
  for (const std::string& e : entries) {
    const std::string path = tmp + "/" + e;
    if (e.size() > 5 && e.compare(e.size() - 5, 5, ".lock") == 0) continue;
    auto lock = env_->TryLockFile(path + ".lock");
    if (!lock.ok()) continue;  // a live instance owns it
    if (env_->IsDirectory(path)) MAPKEEP_RETURN_IF_ERROR(env_->RemoveDirRecursive(path));
    else MAPKEEP_RETURN_IF_ERROR(env_->RemoveFile(path));
    (void)env_->RemoveFile(path + ".lock");
  }
  // Lone lock files (dir already gone): remove when unowned.
  MAPKEEP_ASSIGN_OR_RETURN(entries, env_->ListDir(tmp));
  for (const std::string& e : entries) {
    if (!(e.size() > 5 && e.compare(e.size() - 5, 5, ".lock") == 0)) continue;
    const std::string path = tmp + "/" + e;
    if (env_->FileExists(path.substr(0, path.size() - 5))) continue;
    auto mtime = env_->FileModTime(path);
    if (!mtime.ok() || env_->NowMicros() / 1000000 - *mtime < 60) continue;
    auto lock = env_->TryLockFile(path);
    if (lock.ok()) (void)env_->RemoveFile(path);
  }

  // This instance's temp directory.
  std::random_device rd;
  const std::string name = "i" + std::to_string(::getpid()) + "-" +
                           HashToHex((static_cast<uint64_t>(rd()) << 32) ^ rd() ^
                                     static_cast<uint64_t>(env_->NowMicros()));
  tmp_dir_ = tmp + "/" + name;
  MAPKEEP_ASSIGN_OR_RETURN(instance_lock_, env_->TryLockFile(tmp_dir_ + ".lock"));
  MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(tmp_dir_));
  return Status::Ok();
}

std::string MapStore::TmpName() {
  std::lock_guard lock(tmp_mu_);
  return tmp_dir_ + "/" + std::to_string(++tmp_counter_) + ".tmp";
}

std::string MapStore::BlobPath(const std::string& blob_id) const {
  return blobs_->Locate(blob_id);
}

std::mutex& MapStore::MapMutex(int64_t map_id) {
  std::lock_guard lock(maps_mu_);
  auto& m = map_mutexes_[map_id];
  if (!m) m = std::make_unique<std::mutex>();
  return *m;
}

TileKey MapStore::TileOf(double x, double y, double s) {
  return {static_cast<int32_t>(std::floor(x / s)), static_cast<int32_t>(std::floor(y / s))};
}

// ---- maps ----

Result<MapRecord> MapStore::CreateMap(const std::string& name, double tile_size_m,
                                      const std::string& frame, const std::string& metadata_json) {
  if (!ValidName(name)) {
    return Status::InvalidArgument("map name '" + name +
                                   "' is invalid (1-128 characters of A-Z a-z 0-9 _ . -)");
  }
  MapRecord m;
  m.name = name;
  m.frame = frame;
  m.tile_size_m = tile_size_m > 0 ? tile_size_m : options_.default_tile_size_m;
  if (!std::isfinite(m.tile_size_m) || m.tile_size_m < 0.1 || m.tile_size_m > 100000) {
    return Status::InvalidArgument("tile size " + std::to_string(tile_size_m) +
                                   " m is out of range [0.1, 100000]");
  }
  m.created_us = env_->NowMicros();
  m.metadata_json = metadata_json.empty() ? "{}" : metadata_json;
  MAPKEEP_ASSIGN_OR_RETURN(m.id, meta_->CreateMap(m));
  return m;
}

Result<std::vector<MapRecord>> MapStore::ListMaps() { return meta_->ListMaps(); }
Result<MapRecord> MapStore::GetMap(const std::string& name) { return meta_->GetMap(name); }

// ---- versions ----

Result<std::vector<VersionRecord>> MapStore::ListVersions(const std::string& map) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  return meta_->ListVersions(m.id);
}

Result<uint32_t> MapStore::ResolveNumber(const MapRecord& map, uint32_t version) {
  if (version != 0) return version;
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, meta_->Head(map.id));
  if (head == 0) return Status::NotFound("map '" + map.name + "' has no version yet");
  return head;
}

Result<VersionRecord> MapStore::GetVersion(const std::string& map, uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t v, ResolveNumber(m, version));
  auto r = meta_->GetVersion(m.id, v);
  if (!r.ok()) return r.status().WithContext("map '" + map + "'");
  return r;
}

Result<uint32_t> MapStore::Head(const std::string& map) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  return meta_->Head(m.id);
}

Result<std::vector<ManifestEntry>> MapStore::GetManifest(const std::string& map, uint32_t version,
                                                         std::optional<BBox2d> bbox) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t v, ResolveNumber(m, version));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, v).status());
  std::optional<TileRange> range;
  if (bbox) range = RangeOf(*bbox, m.tile_size_m);
  return meta_->GetManifest(m.id, v, range);
}

Result<std::vector<uint8_t>> MapStore::ReadBlobFile(const std::string& blob_id,
                                                    const std::string& what) {
  std::vector<uint8_t> bytes;
  MAPKEEP_RETURN_IF_ERROR(ReadBlobInto(blob_id, what, /*verify_name=*/true, &bytes));
  return bytes;
}

Status MapStore::ReadBlobInto(const std::string& blob_id, const std::string& what,
                              bool verify_name, std::vector<uint8_t>* bytes) {
  uint64_t h;
  if (!HexToHash(blob_id, &h)) {
    return Status::Corruption(what + ": blob id '" + blob_id + "' is malformed");
  }
  Status st = blobs_->ReadInto(blob_id, options_.limits.max_uncompressed_bytes + kBlobHeaderSize, bytes);
  if (!st.ok()) {
    if (st.code() == StatusCode::kNotFound) {
      return Status::Corruption(what + ": blob " + blob_id + " is missing (" + blobs_->Locate(blob_id) + ")");
    }
    return st.WithContext(what + ": blob " + blob_id);
  }
  if (verify_name && Hash64(bytes->data(), bytes->size()) != h) {
    // Distinguish the likely cause for the message.
    Status v = VerifyBlob(bytes->data(), bytes->size(), options_.limits);
    return Status::Corruption(what + ": blob " + blob_id + " is corrupt: " +
                              (v.ok() ? std::string("content does not match its name")
                                      : v.message()));
  }
  return Status::Ok();
}

Result<PointCloud> MapStore::ReadPointBlob(const std::string& blob_id, const std::string& what) {
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadBlobFile(blob_id, what));
  auto cloud = DecodePointBlob(bytes.data(), bytes.size(), options_.limits);
  if (!cloud.ok()) return cloud.status().WithContext(what + ": blob " + blob_id);
  return cloud;
}

Result<std::vector<TileContent>> MapStore::ReadEntries(const MapRecord& map, uint32_t version,
                                                       const std::vector<ManifestEntry>& entries) {
  std::vector<TileContent> out(entries.size());
  MAPKEEP_RETURN_IF_ERROR(ParallelTasks(entries.size(), options_.read_threads, [&](size_t i) {
    const ManifestEntry& e = entries[i];
    auto cloud = ReadPointBlob(e.blob, "map " + map.name + " v" + std::to_string(version) +
                                           " tile " + TileName(e.key));
    if (!cloud.ok()) return cloud.status();
    if (cloud->size() != e.points) {
      return Status::Corruption("map " + map.name + " tile " + TileName(e.key) + ": blob has " +
                                std::to_string(cloud->size()) + " points, manifest says " +
                                std::to_string(e.points));
    }
    out[i].key = e.key;
    out[i].cloud = std::move(cloud).value();
    return Status::Ok();
  }));
  uint64_t bytes = 0;
  for (const auto& e : entries) bytes += e.bytes;
  tiles_read_.fetch_add(entries.size(), std::memory_order_relaxed);
  bytes_read_.fetch_add(bytes, std::memory_order_relaxed);
  return out;
}

Result<PointCloud> MapStore::ReadConcatenated(const MapRecord& map, uint32_t v,
                                              const std::vector<ManifestEntry>& entries) {
  // Pass 1 reads each blob's header (field mask, point count); pass 2 reads
  // it again into a re-used per-thread buffer, verifies it fully and decodes it straight into
  // its slice of one pre-sized cloud (no per-tile clouds, no concatenation copy, no fresh
  // pages per tile; first touch of memory is expensive on VMs).
  std::vector<FieldMask> masks(entries.size(), 0);
  const std::string prefix = "map " + map.name + " v" + std::to_string(v) + " tile ";
  MAPKEEP_RETURN_IF_ERROR(ParallelTasks(entries.size(), options_.read_threads, [&](size_t i) {
    thread_local std::vector<uint8_t> buf;
    const ManifestEntry& e = entries[i];
    const std::string what = prefix + TileName(e.key);
    Status rs = ReadBlobInto(e.blob, what, /*verify_name=*/false, &buf);
    if (!rs.ok()) return rs;
    auto h = ParseBlobHeader(buf.data(), buf.size(), options_.limits);
    if (!h.ok()) return h.status().WithContext(what + ": blob " + e.blob);
    if (h->kind != BlobKind::kPoints || h->point_count != e.points) {
      return Status::Corruption(what + ": blob " + e.blob + " has " +
                                std::to_string(h->point_count) + " points, manifest says " +
                                std::to_string(e.points));
    }
    masks[i] = h->field_mask;
    return Status::Ok();
  }));
  FieldMask mask = 0;
  size_t total = 0;
  std::vector<size_t> offsets(entries.size());
  for (size_t i = 0; i < entries.size(); ++i) {
    mask |= masks[i];
    offsets[i] = total;
    total += entries[i].points;
  }
  PointCloud out(total);
  out.AddFields(mask);
  MAPKEEP_RETURN_IF_ERROR(ParallelTasks(entries.size(), options_.read_threads, [&](size_t i) {
    thread_local std::vector<uint8_t> buf;
    const std::string what = prefix + TileName(entries[i].key);
    Status rs = ReadBlobInto(entries[i].blob, what, /*verify_name=*/true, &buf);
    if (!rs.ok()) return rs;
    auto h = ParseBlobHeader(buf.data(), buf.size(), options_.limits);
    if (!h.ok() || h->point_count != entries[i].points || h->field_mask != masks[i]) {
      return Status::Corruption(what + ": blob " + entries[i].blob + " changed while reading");
    }
    Status st = DecodePointBlobInto(buf.data(), buf.size(), options_.limits, &out, offsets[i]);
    if (!st.ok()) return st.WithContext(what + ": blob " + entries[i].blob);
    return Status::Ok();
  }));
  uint64_t bytes = 0;
  for (const auto& e : entries) bytes += e.bytes;
  tiles_read_.fetch_add(entries.size(), std::memory_order_relaxed);
  bytes_read_.fetch_add(bytes, std::memory_order_relaxed);
  return out;
}

Result<RegionRead> MapStore::ReadRegion(const std::string& map, uint32_t version,
                                        std::optional<BBox2d> bbox) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t v, ResolveNumber(m, version));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, v).status().WithContext("map '" + map + "'"));
  RegionRead r;
  r.version = v;
  r.whole_map = !bbox;
  std::optional<TileRange> range;
  if (bbox) {
    for (double c : {bbox->x0, bbox->y0, bbox->x1, bbox->y1})
      if (!std::isfinite(c)) return Status::InvalidArgument("map '" + map + "': region box is not finite");
    r.range = RangeOf(*bbox, m.tile_size_m);
    range = r.range;
  }
  MAPKEEP_ASSIGN_OR_RETURN(r.tiles, meta_->GetManifest(m.id, v, range));
  MAPKEEP_ASSIGN_OR_RETURN(r.cloud, ReadConcatenated(m, v, r.tiles));
  for (const auto& e : r.tiles) r.bytes += e.bytes;
  return r;
}

Result<PointCloud> MapStore::ReadVersion(const std::string& map, uint32_t version,
                                         std::optional<BBox2d> bbox) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t v, ResolveNumber(m, version));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, v).status().WithContext("map '" + map + "'"));
  std::optional<TileRange> range;
  if (bbox) range = RangeOf(*bbox, m.tile_size_m);
  MAPKEEP_ASSIGN_OR_RETURN(auto entries, meta_->GetManifest(m.id, v, range));
  if (!bbox) return ReadConcatenated(m, v, entries);
  MAPKEEP_ASSIGN_OR_RETURN(auto tiles, ReadEntries(m, v, entries));
  // Concatenate (fields: union; tiles of one map normally share their field set).
  PointCloud out;
  FieldMask mask = 0;
  size_t total = 0;
  for (const auto& t : tiles) {
    mask |= t.cloud.fields();
    total += t.cloud.size();
  }
  out.Reserve(total);
  for (auto& t : tiles) {
    if (bbox) {
      std::vector<uint8_t> keep(t.cloud.size());
      for (size_t i = 0; i < t.cloud.size(); ++i) keep[i] = InBox(t.cloud.points[i], *bbox);
      t.cloud = t.cloud.Filter(keep);
    }
    if (t.cloud.fields() != mask) t.cloud.AddFields(mask);
    out.Append(t.cloud);
    t.cloud = PointCloud();
  }
  return out;
}

Result<std::vector<TileContent>> MapStore::ReadTiles(const std::string& map, uint32_t version,
                                                     const std::vector<TileKey>& keys) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t v, ResolveNumber(m, version));
  if (keys.empty()) return std::vector<TileContent>{};
  TileRange r{keys[0].ix, keys[0].iy, keys[0].ix, keys[0].iy};
  for (const auto& k : keys) {
    r.ix0 = std::min(r.ix0, k.ix);
    r.iy0 = std::min(r.iy0, k.iy);
    r.ix1 = std::max(r.ix1, k.ix);
    r.iy1 = std::max(r.iy1, k.iy);
  }
  MAPKEEP_ASSIGN_OR_RETURN(auto all, meta_->GetManifest(m.id, v, r));
  std::set<TileKey> want(keys.begin(), keys.end());
  std::vector<ManifestEntry> entries;
  for (auto& e : all) {
    if (want.count(e.key)) entries.push_back(std::move(e));
  }
  return ReadEntries(m, v, entries);
}

Result<PointCloud> MapStore::ReadDeltaAdded(const std::string& map, uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(VersionRecord v, GetVersion(map, version));
  if (v.delta_added_blob.empty()) return PointCloud();
  return ReadPointBlob(v.delta_added_blob,
                       "map " + map + " v" + std::to_string(v.version) + " delta added");
}

Result<PointCloud> MapStore::ReadDeltaRemoved(const std::string& map, uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(VersionRecord v, GetVersion(map, version));
  if (v.delta_removed_blob.empty()) return PointCloud();
  return ReadPointBlob(v.delta_removed_blob,
                       "map " + map + " v" + std::to_string(v.version) + " delta removed");
}

// ---- commits ----

Result<MapStore::WrittenBlob> MapStore::WriteBlob(const std::vector<uint8_t>& encoded,
                                                  BlobWriteBatch* batch) {
  WrittenBlob w;
  w.id = HashToHex(Hash64(encoded.data(), encoded.size()));
  w.bytes = encoded.size();
  // Several nodes: a gc pass of another node may have marked this blob; the mark goes first
  // (waiting for a sweep of it in progress, after which the file is gone and written below).
  if (meta_->HasBlobMarks()) MAPKEEP_RETURN_IF_ERROR(meta_->UnmarkBlob(w.id));
  MAPKEEP_ASSIGN_OR_RETURN(w.reused, blobs_->Put(w.id, encoded.data(), encoded.size(), batch));
  return w;
}

Result<CommitResult> MapStore::CommitChanges(
    const MapRecord& map, uint32_t expected_parent, std::vector<TileChange> changes,
    const std::vector<std::pair<TileKey, const PointCloud*>>& to_encode,
    const PointCloud& delta_removed, const PointCloud& delta_added, const VersionMeta& meta,
    uint32_t rollback_of) {
  std::shared_lock gc_lock(gc_mu_);
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, meta_->Head(map.id));
  if (head != expected_parent) {
    return Status::FailedPrecondition("map '" + map.name + "': the head moved: it is version " +
                                      std::to_string(head) + ", the commit expected " +
                                      std::to_string(expected_parent));
  }
  VersionRecord parent;
  if (head > 0) {
    MAPKEEP_ASSIGN_OR_RETURN(parent, meta_->GetVersion(map.id, head));
  }
  // Encode new tiles (in parallel) and the delta logs.
  std::vector<std::vector<uint8_t>> encoded(to_encode.size());
  MAPKEEP_RETURN_IF_ERROR(ParallelTasks(to_encode.size(), options_.read_threads, [&](size_t i) {
    auto e = EncodePointBlob(*to_encode[i].second, TileOrigin(to_encode[i].first, map.tile_size_m),
                             options_.encode);
    if (!e.ok()) return e.status().WithContext("tile " + TileName(to_encode[i].first));
    encoded[i] = std::move(e).value();
    return Status::Ok();
  }));
  std::vector<uint8_t> enc_removed, enc_added;
  if (!delta_removed.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(enc_removed, EncodePointBlob(delta_removed, DeltaOrigin(delta_removed),
                                                          options_.encode));
  }
  if (!delta_added.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(enc_added, EncodePointBlob(delta_added, DeltaOrigin(delta_added),
                                                        options_.encode));
  }
  uint64_t need = enc_removed.size() + enc_added.size();
  for (const auto& e : encoded) need += e.size();
  auto free_bytes = env_->FreeSpace(dir_);
  if (free_bytes.ok() && *free_bytes < need + options_.min_free_bytes) {
    return Status::ResourceExhausted("map '" + map.name + "': commit needs " +
                                     std::to_string(need) + " bytes, only " +
                                     std::to_string(*free_bytes) + " free (reserve " +
                                     std::to_string(options_.min_free_bytes) + ")");
  }

  // Blobs durable first.
  CommitResult result;
  BlobWriteBatch batch;
  auto account = [&](const WrittenBlob& w) {
    if (w.reused) result.blobs_reused++;
    else {
      result.blobs_written++;
      result.bytes_written += w.bytes;
    }
  };
  size_t next = 0;
  for (TileChange& c : changes) {
    if (!c.blob.empty() || next >= to_encode.size() || !(to_encode[next].first == c.key)) continue;
    MAPKEEP_ASSIGN_OR_RETURN(WrittenBlob w, WriteBlob(encoded[next], &batch));
    account(w);
    c.blob = w.id;
    c.bytes = w.bytes;
    c.points = to_encode[next].second->size();
    ++next;
  }
  if (next != to_encode.size()) return Status::Internal("commit: tile change bookkeeping");
  VersionRecord v;
  if (!enc_removed.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(WrittenBlob w, WriteBlob(enc_removed, &batch));
    account(w);
    v.delta_removed_blob = w.id;
  }
  if (!enc_added.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(WrittenBlob w, WriteBlob(enc_added, &batch));
    account(w);
    v.delta_added_blob = w.id;
  }
  MAPKEEP_RETURN_IF_ERROR(blobs_->Sync(&batch));

  // Statistics from the parent's rows of the changed tiles.
  std::map<TileKey, ManifestEntry> old;
  if (head > 0 && !changes.empty()) {
    TileRange r{changes[0].key.ix, changes[0].key.iy, changes[0].key.ix, changes[0].key.iy};
    for (const auto& c : changes) {
      r.ix0 = std::min(r.ix0, c.key.ix);
      r.iy0 = std::min(r.iy0, c.key.iy);
      r.ix1 = std::max(r.ix1, c.key.ix);
      r.iy1 = std::max(r.iy1, c.key.iy);
    }
    MAPKEEP_ASSIGN_OR_RETURN(auto rows, meta_->GetManifest(map.id, head, r));
    for (auto& e : rows) old[e.key] = e;
  }
  int64_t points = static_cast<int64_t>(parent.num_points);
  int64_t tiles = static_cast<int64_t>(parent.num_tiles);
  std::vector<TileChange> effective;
  for (const TileChange& c : changes) {
    auto it = old.find(c.key);
    if (it != old.end()) {
      if (it->second.blob == c.blob) continue;  // no change after all
      points -= static_cast<int64_t>(it->second.points);
      tiles -= 1;
    } else if (c.blob.empty()) {
      continue;  // deleting an absent tile
    }
    if (!c.blob.empty()) {
      points += static_cast<int64_t>(c.points);
      tiles += 1;
    }
    effective.push_back(c);
  }
  v.map_id = map.id;
  v.parent = head;
  v.created_us = env_->NowMicros();
  v.session_id = meta.session_id;
  v.job_id = meta.job_id;
  v.author = meta.author;
  v.message = meta.message;
  v.T_map_session = meta.T_map_session;
  v.num_points = static_cast<uint64_t>(std::max<int64_t>(points, 0));
  v.num_tiles = static_cast<uint64_t>(std::max<int64_t>(tiles, 0));
  v.tiles_changed = effective.size();
  v.points_added = delta_added.size();
  v.points_removed = delta_removed.size();
  if (meta.class_counts) {
    v.class_counts = *meta.class_counts;
  } else {
    CountClasses(delta_added, &v.class_counts);
    CountClasses(delta_removed, &v.class_counts);
  }
  v.rollback_of = rollback_of;
  // One transaction, then acknowledge.
  MAPKEEP_ASSIGN_OR_RETURN(result.version,
                           meta_->CommitVersion(map.id, expected_parent, v, effective));
  result.tiles_changed = effective.size();
  return result;
}

Result<CommitResult> MapStore::CommitLocked(const MapRecord& map, uint32_t expected_parent,
                                            const VersionUpdate& update) {
  std::vector<TileChange> changes;
  std::vector<std::pair<TileKey, const PointCloud*>> to_encode;
  const double s = map.tile_size_m;
  for (const auto& [key, cloud] : update.tiles) {
    const std::string problem = cloud.Validate();
    if (!problem.empty()) {
      return Status::InvalidArgument("tile " + TileName(key) + ": " + problem);
    }
    for (const auto& p : cloud.points) {
      if (!p.allFinite()) {
        return Status::InvalidArgument("tile " + TileName(key) + " has a non-finite point");
      }
      if (!(TileOf(p.x(), p.y(), s) == key)) {
        return Status::InvalidArgument(
            "tile " + TileName(key) + " holds a point outside it (" + std::to_string(p.x()) +
            ", " + std::to_string(p.y()) + ") which belongs to tile " +
            TileName(TileOf(p.x(), p.y(), s)));
      }
    }
    TileChange c;
    c.key = key;
    changes.push_back(c);
    if (!cloud.empty()) to_encode.emplace_back(key, &cloud);
  }
  // Deleted tiles carry an empty blob and must not be matched with to_encode: mark them.
  std::vector<TileChange> ordered;
  std::vector<TileChange> deletions;
  for (auto& c : changes) {
    if (update.tiles.at(c.key).empty()) deletions.push_back(c);
    else ordered.push_back(c);
  }
  // CommitChanges fills blobs of `ordered` entries in to_encode order (both sorted by key).
  // Deletions are appended with a sentinel so they are skipped there.
  std::vector<TileChange> all = ordered;
  for (auto& d : deletions) {
    d.blob.clear();
    all.push_back(d);
  }
  for (const auto* c : {&update.delta_removed, &update.delta_added}) {
    const std::string problem = c->Validate();
    if (!problem.empty()) return Status::InvalidArgument("delta log: " + problem);
  }
  return CommitChanges(map, expected_parent, std::move(all), to_encode, update.delta_removed,
                       update.delta_added, update.meta, 0);
}

Result<CommitResult> MapStore::CommitVersion(const std::string& map, uint32_t expected_parent,
                                             const VersionUpdate& update) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  std::lock_guard lock(MapMutex(m.id));
  return CommitLocked(m, expected_parent, update);
}

Result<CommitResult> MapStore::CommitCloud(const std::string& map, uint32_t expected_parent,
                                           const PointCloud& cloud_map, const VersionMeta& meta,
                                           const PointCloud& delta_removed,
                                           const PointCloud& delta_added) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  const std::string problem = cloud_map.Validate();
  if (!problem.empty()) return Status::InvalidArgument("map cloud: " + problem);
  std::lock_guard lock(MapMutex(m.id));
  // Group by tile, keeping the input order within each tile.
  std::map<TileKey, std::vector<uint32_t>> groups;
  for (size_t i = 0; i < cloud_map.size(); ++i) {
    const auto& p = cloud_map.points[i];
    if (!p.allFinite()) {
      return Status::InvalidArgument("map cloud: point " + std::to_string(i) + " is not finite");
    }
    groups[TileOf(p.x(), p.y(), m.tile_size_m)].push_back(static_cast<uint32_t>(i));
  }
  VersionUpdate update;
  update.meta = meta;
  update.delta_removed = delta_removed;
  update.delta_added = delta_added;
  std::map<TileKey, std::string> parent_blobs;
  if (expected_parent > 0) {
    MAPKEEP_ASSIGN_OR_RETURN(auto rows, meta_->GetManifest(m.id, expected_parent, std::nullopt));
    for (auto& e : rows) parent_blobs[e.key] = e.blob;
  }
  for (auto& [key, idx] : groups) {
    PointCloud tile = cloud_map.Select(std::span<const uint32_t>(idx));
    auto it = parent_blobs.find(key);
    if (it != parent_blobs.end()) {
      MAPKEEP_ASSIGN_OR_RETURN(auto enc, EncodePointBlob(tile, TileOrigin(key, m.tile_size_m),
                                                         options_.encode));
      if (HashToHex(Hash64(enc.data(), enc.size())) == it->second) continue;  // unchanged
    }
    update.tiles.emplace(key, std::move(tile));
  }
  for (const auto& [key, blob] : parent_blobs) {
    if (!groups.count(key)) update.tiles.emplace(key, PointCloud());
  }
  return CommitLocked(m, expected_parent, update);
}

Result<CommitResult> MapStore::CommitRegion(const std::string& map, const RegionRead& base,
                                            const PointCloud& region_cloud, const VersionMeta& meta,
                                            const PointCloud& delta_removed,
                                            const PointCloud& delta_added) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  const std::string problem = region_cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument("region cloud: " + problem);
  auto range_text = [&] {
    return "tiles (" + std::to_string(base.range.ix0) + ".." + std::to_string(base.range.ix1) + ", " +
           std::to_string(base.range.iy0) + ".." + std::to_string(base.range.iy1) + ")";
  };
  // Group by tile, keeping the input order within each tile; every tile must be owned.
  std::map<TileKey, std::vector<uint32_t>> groups;
  for (size_t i = 0; i < region_cloud.size(); ++i) {
    const auto& p = region_cloud.points[i];
    if (!p.allFinite()) {
      return Status::InvalidArgument("region cloud: point " + std::to_string(i) + " is not finite");
    }
    const TileKey k = TileOf(p.x(), p.y(), m.tile_size_m);
    if (!base.Owns(k)) {
      return Status::InvalidArgument("map '" + map + "': region commit: point (" + std::to_string(p.x()) + ", " +
                                     std::to_string(p.y()) + ") lies in tile " + TileName(k) +
                                     ", outside the region read (" + range_text() + ")");
    }
    groups[k].push_back(static_cast<uint32_t>(i));
  }
  std::map<TileKey, std::string> base_blobs;
  for (const auto& e : base.tiles) {
    if (!base.Owns(e.key)) return Status::InvalidArgument("region commit: the read holds tile " + TileName(e.key) + " outside its range");
    base_blobs[e.key] = e.blob;
  }
  VersionUpdate update;
  update.meta = meta;
  update.delta_removed = delta_removed;
  update.delta_added = delta_added;
  for (auto& [key, idx] : groups) {
    PointCloud tile = region_cloud.Select(std::span<const uint32_t>(idx));
    auto it = base_blobs.find(key);
    if (it != base_blobs.end()) {
      MAPKEEP_ASSIGN_OR_RETURN(auto enc, EncodePointBlob(tile, TileOrigin(key, m.tile_size_m), options_.encode));
      if (HashToHex(Hash64(enc.data(), enc.size())) == it->second) continue;  // unchanged
    }
    update.tiles.emplace(key, std::move(tile));
  }
  for (const auto& [key, blob] : base_blobs) {
    if (!groups.count(key)) update.tiles.emplace(key, PointCloud());
  }
  std::lock_guard lock(MapMutex(m.id));
  // Another process may commit between the check and the metadata transaction (which checks
  // the parent atomically): then the check runs again on the newer head. Bounded: each retry
  // means some other commit succeeded.
  constexpr int kMaxRaces = 16;
  for (int attempt = 0;; ++attempt) {
    MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, meta_->Head(m.id));
    if (head < base.version) {
      return Status::FailedPrecondition("map '" + map + "': the region was read at version " +
                                        std::to_string(base.version) + " but the head is " + std::to_string(head));
    }
    if (head != base.version) {
      std::optional<TileRange> range;
      if (!base.whole_map) range = base.range;
      MAPKEEP_ASSIGN_OR_RETURN(auto now, meta_->GetManifest(m.id, head, range));
      std::map<TileKey, std::string> now_blobs;
      for (auto& e : now) now_blobs[e.key] = e.blob;
      if (now_blobs != base_blobs) {
        std::optional<TileKey> moved;
        for (const auto& [k, b] : now_blobs) {
          auto it = base_blobs.find(k);
          if (!moved && (it == base_blobs.end() || it->second != b)) moved = k;
        }
        for (const auto& [k, b] : base_blobs) {
          if (!moved && !now_blobs.count(k)) moved = k;
        }
        return Status::FailedPrecondition("map '" + map + "': tile " + TileName(moved.value_or(TileKey{})) + " read at version " +
                                          std::to_string(base.version) + " has moved on by version " +
                                          std::to_string(head));
      }
    }
    auto c = CommitLocked(m, head, update);
    if (c.ok() || c.status().code() != StatusCode::kFailedPrecondition || attempt >= kMaxRaces) return c;
  }
}

Result<CommitResult> MapStore::ImportMap(const std::string& name, const PointCloud& cloud_map,
                                         double tile_size_m, const VersionMeta& meta,
                                         const std::string& frame,
                                         const std::string& metadata_json) {
  auto created = CreateMap(name, tile_size_m, frame, metadata_json);
  if (!created.ok()) {
    // An earlier import that failed after creating the map left it empty: re-use it.
    if (created.status().code() != StatusCode::kAlreadyExists) return created.status();
    MAPKEEP_ASSIGN_OR_RETURN(MapRecord existing, meta_->GetMap(name));
    MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, meta_->Head(existing.id));
    if (head != 0) return created.status();
  }
  PointCloud added = cloud_map;
  if (!added.has_change()) {
    added.AddFields(static_cast<FieldMask>(Field::kChange));
    std::fill(added.change.begin(), added.change.end(),
              static_cast<uint8_t>(ChangeClass::kNewlyExplored));
  }
  VersionMeta mm = meta;
  if (mm.message.empty()) mm.message = "import";
  return CommitCloud(name, 0, cloud_map, mm, PointCloud(), added);
}

Result<CommitResult> MapStore::Rollback(const std::string& map, uint32_t to,
                                        const std::string& message, const std::string& author) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  std::lock_guard lock(MapMutex(m.id));
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, meta_->Head(m.id));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, to).status().WithContext("rollback target"));
  MAPKEEP_ASSIGN_OR_RETURN(auto target, meta_->GetManifest(m.id, to, std::nullopt));
  MAPKEEP_ASSIGN_OR_RETURN(auto current, meta_->GetManifest(m.id, head, std::nullopt));
  std::map<TileKey, ManifestEntry> cur;
  for (auto& e : current) cur[e.key] = e;
  std::vector<TileChange> changes;
  std::vector<ManifestEntry> removed_tiles, added_tiles;
  for (auto& e : target) {
    auto it = cur.find(e.key);
    if (it != cur.end() && it->second.blob == e.blob) {
      cur.erase(it);
      continue;
    }
    changes.push_back({e.key, e.blob, e.points, e.bytes});
    added_tiles.push_back(e);
    if (it != cur.end()) {
      removed_tiles.push_back(it->second);
      cur.erase(it);
    }
  }
  for (auto& [key, e] : cur) {
    changes.push_back({key, "", 0, 0});
    removed_tiles.push_back(e);
  }
  std::sort(changes.begin(), changes.end(),
            [](const TileChange& a, const TileChange& b) { return a.key < b.key; });
  MAPKEEP_ASSIGN_OR_RETURN(auto rem, ReadEntries(m, head, removed_tiles));
  MAPKEEP_ASSIGN_OR_RETURN(auto add, ReadEntries(m, to, added_tiles));
  PointCloud head_pts, to_pts;
  for (auto& t : rem) head_pts.Append(t.cloud);
  for (auto& t : add) to_pts.Append(t.cloud);
  PointCloud delta_removed = PointDifference(head_pts, to_pts);
  PointCloud delta_added = PointDifference(to_pts, head_pts);
  VersionMeta meta;
  meta.author = author;
  meta.message = message.empty() ? "rollback to version " + std::to_string(to) : message;
  return CommitChanges(m, head, std::move(changes), {}, delta_removed, delta_added, meta, to);
}

// ---- diff / history ----

Result<DiffResult> MapStore::Diff(const std::string& map, uint32_t a, uint32_t b,
                                  bool want_points) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(a, ResolveNumber(m, a));
  MAPKEEP_ASSIGN_OR_RETURN(b, ResolveNumber(m, b));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, a).status().WithContext("diff"));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, b).status().WithContext("diff"));
  DiffResult d;
  d.from = a;
  d.to = b;
  MAPKEEP_ASSIGN_OR_RETURN(auto ma, meta_->GetManifest(m.id, a, std::nullopt));
  MAPKEEP_ASSIGN_OR_RETURN(auto mb, meta_->GetManifest(m.id, b, std::nullopt));
  std::map<TileKey, std::string> in_a;
  for (auto& e : ma) in_a[e.key] = e.blob;
  for (auto& e : mb) {
    auto it = in_a.find(e.key);
    if (it == in_a.end()) d.tiles.added.push_back(e.key);
    else {
      if (it->second == e.blob) d.tiles.unchanged++;
      else d.tiles.modified.push_back(e.key);
      in_a.erase(it);
    }
  }
  for (auto& [k, blob] : in_a) d.tiles.removed.push_back(k);
  // Point level: delta logs of versions lo+1..hi.
  const uint32_t lo = std::min(a, b), hi = std::max(a, b);
  PointCloud adds, rems;
  for (uint32_t v = lo + 1; v <= hi; ++v) {
    MAPKEEP_ASSIGN_OR_RETURN(VersionRecord rec, meta_->GetVersion(m.id, v));
    const std::string what = "map " + map + " v" + std::to_string(v);
    if (!rec.delta_added_blob.empty()) {
      MAPKEEP_ASSIGN_OR_RETURN(auto c, ReadPointBlob(rec.delta_added_blob, what + " delta added"));
      adds.Append(c);
    }
    if (!rec.delta_removed_blob.empty()) {
      MAPKEEP_ASSIGN_OR_RETURN(auto c,
                               ReadPointBlob(rec.delta_removed_blob, what + " delta removed"));
      rems.Append(c);
    }
  }
  PointCloud net_add = PointDifference(adds, rems);
  PointCloud net_rem = PointDifference(rems, adds);
  if (a > b) std::swap(net_add, net_rem);
  d.points_added = net_add.size();
  d.points_removed = net_rem.size();
  CountClasses(net_add, &d.added_by_class);
  CountClasses(net_rem, &d.removed_by_class);
  if (want_points) {
    d.added = std::move(net_add);
    d.removed = std::move(net_rem);
  }
  return d;
}

Result<std::vector<HistoryEntry>> MapStore::History(const std::string& map,
                                                    std::optional<BBox2d> bbox) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(auto versions, meta_->ListVersions(m.id));
  std::vector<HistoryEntry> out;
  if (!bbox) {
    for (auto& v : versions) {
      HistoryEntry h;
      h.tiles_changed = v.tiles_changed;
      h.points_added = v.points_added;
      h.points_removed = v.points_removed;
      h.class_counts = v.class_counts;
      h.version = std::move(v);
      out.push_back(std::move(h));
    }
    return out;
  }
  const TileRange range = RangeOf(*bbox, m.tile_size_m);
  MAPKEEP_ASSIGN_OR_RETURN(auto rows, meta_->GetManifestRanges(m.id, range));
  std::map<uint32_t, std::set<TileKey>> changed;
  for (const auto& r : rows) {
    changed[r.from_version].insert(r.entry.key);
    if (r.to_version != kLiveVersion) changed[r.to_version].insert(r.entry.key);
  }
  for (auto& v : versions) {
    auto it = changed.find(v.version);
    if (it == changed.end()) continue;
    HistoryEntry h;
    h.tiles_changed = it->second.size();
    const std::string what = "map " + map + " v" + std::to_string(v.version);
    for (int which = 0; which < 2; ++which) {
      const std::string& blob = which == 0 ? v.delta_added_blob : v.delta_removed_blob;
      if (blob.empty()) continue;
      MAPKEEP_ASSIGN_OR_RETURN(auto c, ReadPointBlob(blob, what + " delta"));
      for (size_t i = 0; i < c.size(); ++i) {
        if (!InBox(c.points[i], *bbox)) continue;
        (which == 0 ? h.points_added : h.points_removed)++;
        if (c.has_change() && c.change[i] < kNumChangeClasses) h.class_counts[c.change[i]]++;
      }
    }
    h.version = std::move(v);
    out.push_back(std::move(h));
  }
  return out;
}

// ---- tags ----

Status MapStore::Tag(const std::string& map, uint32_t version, const std::string& label) {
  if (!ValidName(label) || std::all_of(label.begin(), label.end(), ::isdigit)) {
    return Status::InvalidArgument("tag '" + label +
                                   "' is invalid (A-Z a-z 0-9 _ . -, not only digits)");
  }
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, version).status().WithContext("map '" + map + "'"));
  return meta_->AddTag(m.id, label, version);
}

Result<std::vector<TagRecord>> MapStore::ListTags(const std::string& map) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  return meta_->ListTags(m.id);
}

Result<uint32_t> MapStore::ResolveVersion(const std::string& map, const std::string& s) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  if (s.empty() || s == "head") return ResolveNumber(m, 0);
  if (std::all_of(s.begin(), s.end(), ::isdigit) && s.size() < 10) {
    const uint32_t v = static_cast<uint32_t>(std::stoul(s));
    MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, v).status().WithContext("map '" + map + "'"));
    return v;
  }
  MAPKEEP_ASSIGN_OR_RETURN(auto tags, meta_->ListTags(m.id));
  for (const auto& t : tags) {
    if (t.label == s) return t.version;
  }
  return Status::NotFound("map '" + map + "' has no version or tag '" + s + "'");
}

// ---- integrity ----

Result<FsckReport> MapStore::Fsck(bool verify_payloads) {
  FsckReport rep;
  MAPKEEP_ASSIGN_OR_RETURN(auto problems, meta_->CheckIntegrity());
  rep.errors = problems;
  MAPKEEP_ASSIGN_OR_RETURN(auto refs, meta_->AllBlobReferences());
  rep.references = refs.size();
  std::map<std::string, std::string> first_use;
  for (const auto& r : refs) first_use.emplace(r.blob, r.where);
  // Files on disk.
  MAPKEEP_ASSIGN_OR_RETURN(auto listed, blobs_->List(&rep.errors));
  const std::set<std::string> on_disk(listed.begin(), listed.end());
  for (const auto& [blob, where] : first_use) {
    if (!on_disk.count(blob)) {
      rep.errors.push_back(where + ": blob " + blob + " is missing");
      continue;
    }
    rep.blobs_checked++;
    if (verify_payloads) {
      auto bytes = ReadBlobFile(blob, where);
      if (!bytes.ok()) {
        rep.errors.push_back(bytes.status().message());
        continue;
      }
      rep.bytes_checked += bytes->size();
      Status v = VerifyBlob(bytes->data(), bytes->size(), options_.limits);
      if (!v.ok()) rep.errors.push_back(where + ": blob " + blob + ": " + v.message());
    } else {
      std::vector<uint8_t> header_bytes;
      Status read = blobs_->ReadInto(blob, options_.limits.max_uncompressed_bytes, &header_bytes);
      if (!read.ok()) {
        rep.errors.push_back(where + ": " + read.message());
        continue;
      }
      auto h = ParseBlobHeader(header_bytes.data(), header_bytes.size(), options_.limits);
      if (!h.ok()) rep.errors.push_back(where + ": blob " + blob + ": " + h.status().message());
    }
  }
  for (const auto& blob : on_disk) {
    if (first_use.count(blob)) continue;
    rep.orphan_blobs.push_back(blob);
    auto size = blobs_->Size(blob);
    if (size.ok()) rep.orphan_bytes += *size;
  }
  // Sessions.
  MAPKEEP_ASSIGN_OR_RETURN(auto sessions, meta_->ListSessions());
  for (const auto& s : sessions) {
    if (!env_->FileExists(dir_ + "/" + s.path)) {
      rep.errors.push_back("session " + s.id + ": " + s.path + " is missing");
    }
  }
  // Temp entries of dead instances.
  auto tmp = env_->ListDir(dir_ + "/tmp");
  if (tmp.ok()) {
    for (const auto& e : *tmp) {
      if (e.size() > 5 && e.compare(e.size() - 5, 5, ".lock") == 0) continue;
      const std::string path = dir_ + "/tmp/" + e;
      if (path == tmp_dir_) continue;
      auto lock = env_->TryLockFile(path + ".lock");
      if (lock.ok()) rep.stale_tmp.push_back("tmp/" + e);
    }
  }
  return rep;
}

Result<GcReport> MapStore::Gc(int64_t grace_s) {
  if (grace_s < 0) grace_s = options_.gc_grace_s;
  std::unique_lock gc_lock(gc_mu_);
  GcReport rep;
  // References read under the gc lock (no commit of this process runs); blobs of other
  // processes' in-flight commits are young (written or touched just now) and kept by the grace.
  MAPKEEP_ASSIGN_OR_RETURN(auto refs, meta_->AllBlobReferences());
  std::unordered_set<std::string> referenced;
  for (const auto& r : refs) referenced.insert(r.blob);
  const int64_t now_s = env_->NowMicros() / 1000000;
  BlobWriteBatch batch;
  MAPKEEP_ASSIGN_OR_RETURN(auto stored, blobs_->List(nullptr));
  std::vector<std::string> candidates;
  for (const auto& id : stored)
    if (!referenced.count(id)) candidates.push_back(id);
  auto remove = [&](const std::string& blob) -> Status {
    auto size = blobs_->Size(blob);
    if (!size.ok()) return Status::Ok();  // gone already
    MAPKEEP_RETURN_IF_ERROR(blobs_->Remove(blob, &batch));
    rep.bytes_removed += *size;
    return Status::Ok();
  };
  if (meta_->HasBlobMarks()) {
    // Several nodes: mark now, sweep what an earlier pass (or this one, grace 0) marked at
    // least grace_s ago (database clock) and is still unreferenced; a writer re-using a blob
    // drops its mark first (WriteBlob), so no commit ever references a swept blob.
    MAPKEEP_RETURN_IF_ERROR(meta_->MarkBlobs(candidates));
    MAPKEEP_ASSIGN_OR_RETURN(rep.blobs_removed, meta_->SweepBlobs(grace_s, remove));
    rep.orphans_kept = candidates.size() >= rep.blobs_removed ? candidates.size() - rep.blobs_removed : 0;
  } else {
    // One machine: the blob file's age is the grace clock.
    for (const auto& blob : candidates) {
      auto mtime = blobs_->ModTimeS(blob);
      if (!mtime.ok()) continue;
      if (now_s - *mtime < grace_s) {
        rep.orphans_kept++;
        continue;
      }
      if (remove(blob).ok()) rep.blobs_removed++;
    }
  }
  MAPKEEP_RETURN_IF_ERROR(blobs_->Sync(&batch));
  // Expired sessions.
  MAPKEEP_ASSIGN_OR_RETURN(auto sessions, meta_->ListSessions());
  const int64_t now_us = env_->NowMicros();
  for (const auto& s : sessions) {
    if (s.expires_us == 0 || s.expires_us > now_us) continue;
    MAPKEEP_RETURN_IF_ERROR(meta_->DeleteSession(s.id));
    const std::string path = dir_ + "/" + s.path;
    if (s.is_directory) (void)env_->RemoveDirRecursive(path);
    else (void)env_->RemoveFile(path);
    rep.sessions_removed++;
  }
  return rep;
}

// ---- sessions ----

Result<SessionRecord> MapStore::PutSession(std::span<const uint8_t> bytes,
                                           uint64_t expected_checksum, const std::string& robot) {
  const uint64_t h = Hash64(bytes.data(), bytes.size());
  if (expected_checksum != 0 && expected_checksum != h) {
    return Status::Corruption("session upload checksum mismatch: got " + HashToHex(h) +
                              ", expected " + HashToHex(expected_checksum));
  }
  SessionRecord r;
  r.id = "s" + HashToHex(h);
  r.path = "sessions/" + r.id + ".bin";
  r.bytes = bytes.size();
  r.checksum = h;
  r.created_us = env_->NowMicros();
  r.expires_us = options_.session_retention_s > 0
                     ? r.created_us + options_.session_retention_s * 1000000
                     : 0;
  r.robot = robot;
  MAPKEEP_RETURN_IF_ERROR(
      WriteFileDurably(env_, TmpName(), dir_ + "/" + r.path, bytes.data(), bytes.size()));
  MAPKEEP_RETURN_IF_ERROR(meta_->InsertSession(r));
  return r;
}

Result<SessionRecord> MapStore::PutSessionDirectory(const std::string& src_dir,
                                                    const std::string& robot) {
  if (!env_->IsDirectory(src_dir)) {
    return Status::InvalidArgument(src_dir + ": not a directory");
  }
  // Collect files (sorted relative paths) and hash names + contents.
  std::vector<std::string> files;
  std::vector<std::string> stack{""};
  while (!stack.empty()) {
    const std::string rel = stack.back();
    stack.pop_back();
    MAPKEEP_ASSIGN_OR_RETURN(auto names, env_->ListDir(rel.empty() ? src_dir : src_dir + "/" + rel));
    for (const auto& n : names) {
      const std::string r = rel.empty() ? n : rel + "/" + n;
      if (env_->IsDirectory(src_dir + "/" + r)) stack.push_back(r);
      else files.push_back(r);
    }
  }
  std::sort(files.begin(), files.end());
  const std::string staging = TmpName() + ".d";
  MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(staging));
  uint64_t h = 0;
  uint64_t total = 0;
  std::set<std::string> subdirs;
  for (const auto& f : files) {
    MAPKEEP_ASSIGN_OR_RETURN(auto bytes, env_->ReadFile(src_dir + "/" + f, uint64_t{64} << 30));
    h = Hash64(f.data(), f.size(), h);
    h = Hash64(bytes.data(), bytes.size(), h);
    total += bytes.size();
    const std::string dst = staging + "/" + f;
    const std::string d = DirName(dst);
    if (!subdirs.count(d)) {
      MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(d));
      subdirs.insert(d);
    }
    MAPKEEP_ASSIGN_OR_RETURN(auto file, env_->NewWritableFile(dst));
    MAPKEEP_RETURN_IF_ERROR(file->Append(bytes.data(), bytes.size()));
    MAPKEEP_RETURN_IF_ERROR(file->Sync());
    MAPKEEP_RETURN_IF_ERROR(file->Close());
  }
  subdirs.insert(staging);
  for (const auto& d : subdirs) MAPKEEP_RETURN_IF_ERROR(env_->SyncDir(d));
  SessionRecord r;
  r.id = "s" + HashToHex(h);
  r.path = "sessions/" + r.id;
  r.is_directory = true;
  r.bytes = total;
  r.checksum = h;
  r.created_us = env_->NowMicros();
  r.expires_us = options_.session_retention_s > 0
                     ? r.created_us + options_.session_retention_s * 1000000
                     : 0;
  r.robot = robot;
  const std::string final_path = dir_ + "/" + r.path;
  if (env_->IsDirectory(final_path)) {
    MAPKEEP_RETURN_IF_ERROR(env_->RemoveDirRecursive(staging));  // same content already stored
  } else {
    MAPKEEP_RETURN_IF_ERROR(env_->RenameFile(staging, final_path));
    MAPKEEP_RETURN_IF_ERROR(env_->SyncDir(dir_ + "/sessions"));
  }
  MAPKEEP_RETURN_IF_ERROR(meta_->InsertSession(r));
  return r;
}

Result<SessionRecord> MapStore::GetSession(const std::string& id) { return meta_->GetSession(id); }

Result<std::string> MapStore::SessionPath(const std::string& id) {
  MAPKEEP_ASSIGN_OR_RETURN(SessionRecord r, meta_->GetSession(id));
  return dir_ + "/" + r.path;
}

Result<std::vector<uint8_t>> MapStore::ReadSession(const std::string& id) {
  MAPKEEP_ASSIGN_OR_RETURN(SessionRecord r, meta_->GetSession(id));
  if (r.is_directory) return Status::InvalidArgument("session " + id + " is a directory");
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, env_->ReadFile(dir_ + "/" + r.path, uint64_t{64} << 30));
  if (Hash64(bytes.data(), bytes.size()) != r.checksum) {
    return Status::Corruption("session " + id + ": checksum mismatch");
  }
  return bytes;
}

// ---- attachments ----

Status MapStore::PutAttachment(const std::string& map, uint32_t version, const std::string& name,
                               std::span<const uint8_t> bytes) {
  if (name.empty() || name.size() > 256) return Status::InvalidArgument("attachment name is empty or too long");
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_RETURN_IF_ERROR(meta_->GetVersion(m.id, version).status().WithContext("map '" + map + "'"));
  MAPKEEP_ASSIGN_OR_RETURN(auto enc, EncodeBytesBlob(bytes, options_.encode));
  std::shared_lock gc_lock(gc_mu_);
  BlobWriteBatch batch;
  MAPKEEP_ASSIGN_OR_RETURN(WrittenBlob w, WriteBlob(enc, &batch));
  MAPKEEP_RETURN_IF_ERROR(blobs_->Sync(&batch));
  AttachmentRecord a;
  a.name = name;
  a.version = version;
  a.blob = w.id;
  a.bytes = bytes.size();
  a.created_us = env_->NowMicros();
  return meta_->PutAttachment(m.id, a);
}

Result<std::vector<uint8_t>> MapStore::GetAttachment(const std::string& map, uint32_t version,
                                                     const std::string& name) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  MAPKEEP_ASSIGN_OR_RETURN(AttachmentRecord a, meta_->GetAttachment(m.id, version, name));
  const std::string what = "map " + map + " v" + std::to_string(version) + " attachment " + name;
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadBlobFile(a.blob, what));
  auto out = DecodeBytesBlob(bytes.data(), bytes.size(), options_.limits);
  if (!out.ok()) return out.status().WithContext(what);
  return out;
}

Result<std::vector<AttachmentRecord>> MapStore::ListAttachments(const std::string& map,
                                                                uint32_t version) {
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, meta_->GetMap(map));
  return meta_->ListAttachments(m.id, version);
}

}  // namespace mapkeep::storage
