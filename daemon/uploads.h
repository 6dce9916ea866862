#pragma once
// UploadManager: resumable, checksummed session uploads (docs/protocol.md "Uploads").
// State per upload under <store>/uploads/<id>/: `data` (the archive being received, written at
// chunk offsets) and `meta.json` (map, size, checksum, received ranges, commit state). A range
// is recorded in meta.json only after its bytes are fdatasync'ed (every `sync_every_bytes` of
// new data, and when the upload is complete), so after kill -9 the recorded ranges are on disk
// and the client re-sends the rest (at most sync_every_bytes). sync_every_bytes = 0: every
// chunk is durable before its reply.
// The upload id is derived from (map, checksum, total size): beginning the same upload again
// finds it (resume) or, once committed, returns its job.
//
// Thread safety: not thread-safe; owned by the frontend thread.

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/common/status.h"

namespace mapkeep::daemon {

struct Upload {
  std::string id;
  std::string map;
  std::string owner;
  uint64_t total_bytes = 0;
  std::string checksum;                                  // fnv1a64 hex of the whole archive
  nlohmann::json session = nlohmann::json::object();     // session.json as sent
  std::vector<std::pair<uint64_t, uint64_t>> ranges;     // received [begin, end), merged, sorted
  bool committed = false;
  int64_t job_id = 0;
  std::string session_id;
  int64_t created_us = 0;

  uint64_t ReceivedBytes() const;
  std::vector<std::pair<uint64_t, uint64_t>> Missing() const;  // [offset, length]
  bool Complete() const { return ReceivedBytes() == total_bytes; }
};

class UploadManager {
 public:
  /// Loads the persisted uploads of `dir`/uploads.
  static Result<UploadManager> Open(const std::string& store_dir, uint64_t sync_every_bytes = 0);

  /// Finds (resume) or creates the upload of (map, checksum, total).
  Result<Upload> Begin(const std::string& map, const nlohmann::json& session, uint64_t total_bytes,
                       const std::string& checksum, const std::string& owner);
  Result<Upload> Get(const std::string& id) const;
  /// Writes a chunk (bytes checked against chunk_checksum first). Duplicates are harmless.
  Result<Upload> Chunk(const std::string& id, uint64_t offset, const std::string& bytes,
                       const std::string& chunk_checksum);
  /// Verifies completeness and the whole checksum; returns the data file path.
  Result<std::string> VerifiedDataPath(const std::string& id);
  /// Records the commit (durable); the data file is removed.
  Status MarkCommitted(const std::string& id, int64_t job_id, const std::string& session_id);
  size_t OpenCount() const;

  static std::string UploadId(const std::string& map, const std::string& checksum, uint64_t total);

 private:
  Status Save(const Upload& u);
  Status SyncAndSave(Upload& u);
  std::string dir_;
  uint64_t sync_every_bytes_ = 0;
  std::map<std::string, Upload> uploads_;
  std::map<std::string, uint64_t> unsynced_bytes_;
};

nlohmann::json UploadToJson(const Upload& u, uint64_t chunk_bytes);

}  // namespace mapkeep::daemon
