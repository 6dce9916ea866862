#include "storage/blob_store.h"

#include <algorithm>

namespace mapkeep::storage {
namespace {

constexpr const char* kBlobSuffix = ".blob";
constexpr size_t kIdLength = 16;

std::string Hex2(unsigned v) {
  static const char* d = "0123456789abcdef";
  return std::string{d[(v >> 4) & 0xF], d[v & 0xF]};
}

bool IsHexId(const std::string& s) {
  if (s.size() != kIdLength) return false;
  return std::all_of(s.begin(), s.end(),
                     [](char c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'); });
}

std::string ParentDir(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? std::string(".") : path.substr(0, slash);
}

class DirBlobStore final : public BlobStore {
 public:
  DirBlobStore(Env* env, std::string root, std::function<std::string()> tmp_name)
      : env_(env), blobs_(std::move(root) + "/blobs"), tmp_name_(std::move(tmp_name)) {}

  Status Init(const std::string& root) {
    const bool fresh = !env_->IsDirectory(blobs_);
    MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(blobs_));
    for (unsigned i = 0; i < 256; ++i) {
      const std::string shard = blobs_ + "/" + Hex2(i);
      if (fresh || !env_->IsDirectory(shard)) MAPKEEP_RETURN_IF_ERROR(env_->CreateDir(shard));
    }
    if (fresh) {
      MAPKEEP_RETURN_IF_ERROR(env_->SyncDir(blobs_));
      MAPKEEP_RETURN_IF_ERROR(env_->SyncDir(root));
    }
    return Status::Ok();
  }

  Result<bool> Put(const std::string& id, const uint8_t* data, size_t size,
                   BlobWriteBatch* batch) override {
    if (!IsHexId(id)) return Status::InvalidArgument("blob id '" + id + "' is not 16 hex digits");
    const std::string path = Locate(id);
    if (env_->FileExists(path)) {
      auto existing = env_->FileSize(path);
      if (existing.ok() && *existing == size && env_->TouchFile(path).ok()) {
        // Its rename may not be durable yet (a crashed earlier writer): sync the shard too.
        batch->dirs.push_back(ParentDir(path));
        return true;
      }
      // A damaged leftover with our name: replaced below.
    }
    MAPKEEP_RETURN_IF_ERROR(
        WriteFileDurably(env_, tmp_name_(), path, data, size, /*sync_dir=*/false));
    batch->dirs.push_back(ParentDir(path));
    return false;
  }

  Status Sync(BlobWriteBatch* batch) override {
    std::sort(batch->dirs.begin(), batch->dirs.end());
    batch->dirs.erase(std::unique(batch->dirs.begin(), batch->dirs.end()), batch->dirs.end());
    for (const auto& d : batch->dirs) MAPKEEP_RETURN_IF_ERROR(env_->SyncDir(d));
    batch->dirs.clear();
    return Status::Ok();
  }

  Status ReadInto(const std::string& id, uint64_t max_bytes, std::vector<uint8_t>* out) override {
    return env_->ReadFileInto(Locate(id), max_bytes, out);
  }
  bool Exists(const std::string& id) override { return env_->FileExists(Locate(id)); }
  Result<uint64_t> Size(const std::string& id) override { return env_->FileSize(Locate(id)); }
  Result<int64_t> ModTimeS(const std::string& id) override { return env_->FileModTime(Locate(id)); }

  Result<std::vector<std::string>> List(std::vector<std::string>* unexpected) override {
    std::vector<std::string> ids;
    MAPKEEP_ASSIGN_OR_RETURN(auto shards, env_->ListDir(blobs_));
    std::sort(shards.begin(), shards.end());
    for (const auto& shard : shards) {
      auto names = env_->ListDir(blobs_ + "/" + shard);
      if (!names.ok()) continue;
      for (const auto& n : *names) {
        const std::string id = n.size() == kIdLength + 5 ? n.substr(0, kIdLength) : std::string();
        if (n.size() == kIdLength + 5 && n.compare(kIdLength, 5, kBlobSuffix) == 0 &&
            n.compare(0, 2, shard) == 0 && IsHexId(id)) {
          ids.push_back(id);
        } else if (unexpected) {
          unexpected->push_back("blobs/" + shard + "/" + n + ": unexpected file");
        }
      }
    }
    return ids;
  }

  Status Remove(const std::string& id, BlobWriteBatch* batch) override {
    const std::string path = Locate(id);
    if (!env_->FileExists(path)) return Status::Ok();
    MAPKEEP_RETURN_IF_ERROR(env_->RemoveFile(path));
    batch->dirs.push_back(ParentDir(path));
    return Status::Ok();
  }

  std::string Locate(const std::string& id) const override {
    return blobs_ + "/" + id.substr(0, 2) + "/" + id + kBlobSuffix;
  }

 private:
  Env* env_;
  std::string blobs_;
  std::function<std::string()> tmp_name_;
};

}  // namespace

Result<std::unique_ptr<BlobStore>> OpenDirBlobStore(Env* env, const std::string& root,
                                                    std::function<std::string()> tmp_name) {
  auto store = std::make_unique<DirBlobStore>(env, root, std::move(tmp_name));
  MAPKEEP_RETURN_IF_ERROR(store->Init(root));
  return std::unique_ptr<BlobStore>(std::move(store));
}

}  // namespace mapkeep::storage
