#pragma once
// BlobStore: where the map store keeps its immutable, content-addressed blobs (tiles, delta
// logs, attachments), behind an interface so that an object store can be added later (issue
// 25). DirBlobStore is the directory implementation (docs/storage_format.md "blobs/"):
// blobs/<2 hex>/<16 hex>.blob below the store directory, on one machine or shared by every
// node of a multi-node deployment (NFS, CephFS).
//
// Contract:
//  - an id is the XXH64 of the blob's bytes (16 hex digits), so two writers of one id write the
//    same bytes and a complete copy is never rewritten;
//  - Put writes temp -> fsync -> rename (never a partial file under a blob's name); the blob is
//    durable once Sync(batch) returned OK, which the caller does before it commits metadata that
//    references it;
//  - only garbage collection removes blobs (Remove), durable at Sync(batch).
// Thread safety: every method may be called from any thread; a BlobWriteBatch by one thread.

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "core/common/status.h"
#include "storage/env.h"

namespace mapkeep::storage {

/// What a sequence of Put/Remove calls left to make durable (implementation-defined).
struct BlobWriteBatch {
  std::vector<std::string> dirs;  // DirBlobStore: shard directories to fsync
};

class BlobStore {
 public:
  virtual ~BlobStore() = default;
  /// Stores `data` under `id` unless a complete copy is there (then its age is refreshed:
  /// returns true, "re-used"). Durable after Sync(batch).
  virtual Result<bool> Put(const std::string& id, const uint8_t* data, size_t size,
                           BlobWriteBatch* batch) = 0;
  /// Makes the batch's writes and removals durable.
  [[nodiscard]] virtual Status Sync(BlobWriteBatch* batch) = 0;
  /// The blob's bytes into *out (NotFound when absent; ResourceExhausted above max_bytes).
  [[nodiscard]] virtual Status ReadInto(const std::string& id, uint64_t max_bytes,
                                        std::vector<uint8_t>* out) = 0;
  virtual bool Exists(const std::string& id) = 0;
  virtual Result<uint64_t> Size(const std::string& id) = 0;
  /// Seconds since the epoch of the blob's last Put (the SQLite store's gc grace clock).
  virtual Result<int64_t> ModTimeS(const std::string& id) = 0;
  /// Every stored blob id; anything else found where blobs live goes to *unexpected (named for
  /// fsck, e.g. "blobs/ab/junk: unexpected file").
  virtual Result<std::vector<std::string>> List(std::vector<std::string>* unexpected) = 0;
  /// Removes the blob (OK when absent); durable after Sync(batch).
  [[nodiscard]] virtual Status Remove(const std::string& id, BlobWriteBatch* batch) = 0;
  /// Where the blob lives, for messages and tests (DirBlobStore: its file path).
  virtual std::string Locate(const std::string& id) const = 0;
};

/// The directory implementation: <root>/blobs (created with its 256 shard directories when
/// absent). Temp files are named by tmp_name() and must be on the same file system as root.
/// `env` is not owned.
Result<std::unique_ptr<BlobStore>> OpenDirBlobStore(Env* env, const std::string& root,
                                                    std::function<std::string()> tmp_name);

}  // namespace mapkeep::storage
