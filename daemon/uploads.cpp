#include "daemon/uploads.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>

#include "daemon/fs_util.h"
#include "proto/checksum.h"

namespace mapkeep::daemon {
namespace fs = std::filesystem;
using nlohmann::json;

uint64_t Upload::ReceivedBytes() const {
  uint64_t n = 0;
  for (const auto& [b, e] : ranges) n += e - b;
  return n;
}

std::vector<std::pair<uint64_t, uint64_t>> Upload::Missing() const {
  std::vector<std::pair<uint64_t, uint64_t>> out;
  uint64_t at = 0;
  for (const auto& [b, e] : ranges) {
    if (b > at) out.emplace_back(at, b - at);
    at = std::max(at, e);
  }
  if (at < total_bytes) out.emplace_back(at, total_bytes - at);
  return out;
}

json UploadToJson(const Upload& u, uint64_t chunk_bytes) {
  json missing = json::array();
  for (const auto& [o, l] : u.Missing()) missing.push_back({o, l});
  json j = {{"upload_id", u.id}, {"map", u.map}, {"total_bytes", u.total_bytes},
            {"received_bytes", u.ReceivedBytes()}, {"missing", u.committed ? json::array() : missing},
            {"chunk_bytes", chunk_bytes}, {"committed", u.committed}};
  if (u.committed) {
    j["job_id"] = u.job_id;
    j["session_id"] = u.session_id;
  }
  return j;
}

namespace {

json ToRecord(const Upload& u) {
  json r = json::array();
  for (const auto& [b, e] : u.ranges) r.push_back({b, e});
  return {{"id", u.id}, {"map", u.map}, {"owner", u.owner}, {"total_bytes", u.total_bytes},
          {"checksum", u.checksum}, {"session", u.session}, {"ranges", r}, {"committed", u.committed},
          {"job_id", u.job_id}, {"session_id", u.session_id}, {"created_us", u.created_us}};
}

bool FromRecord(const json& j, Upload* u) {
  if (!j.is_object()) return false;
  u->id = j.value("id", "");
  u->map = j.value("map", "");
  u->owner = j.value("owner", "");
  u->total_bytes = j.value("total_bytes", uint64_t{0});
  u->checksum = j.value("checksum", "");
  u->session = j.value("session", json::object());
  u->committed = j.value("committed", false);
  u->job_id = j.value("job_id", int64_t{0});
  u->session_id = j.value("session_id", "");
  u->created_us = j.value("created_us", int64_t{0});
  if (!j.contains("ranges") || !j["ranges"].is_array()) return false;
  for (const auto& r : j["ranges"]) {
    if (!r.is_array() || r.size() != 2 || !r[0].is_number_unsigned() || !r[1].is_number_unsigned()) return false;
    u->ranges.emplace_back(r[0].get<uint64_t>(), r[1].get<uint64_t>());
  }
  return !u->id.empty();
}

void AddRange(std::vector<std::pair<uint64_t, uint64_t>>* ranges, uint64_t b, uint64_t e) {
  ranges->emplace_back(b, e);
  std::sort(ranges->begin(), ranges->end());
  std::vector<std::pair<uint64_t, uint64_t>> merged;
  for (const auto& r : *ranges) {
    if (!merged.empty() && r.first <= merged.back().second) merged.back().second = std::max(merged.back().second, r.second);
    else merged.push_back(r);
  }
  *ranges = std::move(merged);
}

}  // namespace

std::string UploadManager::UploadId(const std::string& map, const std::string& checksum, uint64_t total) {
  std::string key = map;
  key += '\n';
  key += checksum;
  key += '\n';
  key += std::to_string(total);
  std::string id = "u";
  id += proto::Fnv1a64Hex(key);
  return id;
}

Result<UploadManager> UploadManager::Open(const std::string& store_dir, uint64_t sync_every_bytes) {
  UploadManager m;
  m.sync_every_bytes_ = sync_every_bytes;
  m.dir_ = store_dir + "/uploads";
  std::error_code ec;
  fs::create_directories(m.dir_, ec);
  if (ec) return Status::IoError(m.dir_ + ": " + ec.message());
  for (const auto& e : fs::directory_iterator(m.dir_, ec)) {
    auto meta = e.path() / "meta.json";
    auto text = ReadWholeFile(meta.string());
    if (!text.ok()) {  // crashed before the first meta write: nothing acknowledged, drop it
      fs::remove_all(e.path(), ec);
      continue;
    }
    Upload u;
    if (!FromRecord(json::parse(*text, nullptr, false), &u))
      return Status::Corruption(meta.string() + ": not an upload record");
    m.uploads_[u.id] = std::move(u);
  }
  return m;
}

Status UploadManager::Save(const Upload& u) {
  return AtomicWriteFile(dir_ + "/" + u.id + "/meta.json", ToRecord(u).dump());
}

Result<Upload> UploadManager::Begin(const std::string& map, const json& session, uint64_t total,
                                    const std::string& checksum, const std::string& owner) {
  std::string id = UploadId(map, checksum, total);
  auto it = uploads_.find(id);
  if (it != uploads_.end()) return it->second;
  Upload u;
  u.id = id;
  u.map = map;
  u.owner = owner;
  u.total_bytes = total;
  u.checksum = checksum;
  u.session = session;
  u.created_us = NowMicros();
  std::error_code ec;
  fs::create_directories(dir_ + "/" + id, ec);
  if (ec) return Status::IoError(dir_ + "/" + id + ": " + ec.message());
  int fd = ::open((dir_ + "/" + id + "/data").c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) return Status::IoError(id + "/data: " + std::strerror(errno));
  int rc = ::ftruncate(fd, static_cast<off_t>(total));
  ::close(fd);
  if (rc != 0) return Status::IoError(id + "/data: ftruncate: " + std::strerror(errno));
  MAPKEEP_RETURN_IF_ERROR(Save(u));
  uploads_[id] = u;
  return u;
}

Result<Upload> UploadManager::Get(const std::string& id) const {
  auto it = uploads_.find(id);
  if (it == uploads_.end()) return Status::NotFound("upload '" + id + "' not found");
  return it->second;
}

Result<Upload> UploadManager::Chunk(const std::string& id, uint64_t offset, const std::string& bytes,
                                    const std::string& chunk_checksum) {
  auto it = uploads_.find(id);
  if (it == uploads_.end()) return Status::NotFound("upload '" + id + "' not found");
  Upload& u = it->second;
  if (u.committed) return u;  // a late duplicate after commit: harmless
  if (bytes.empty()) return Status::InvalidArgument("empty chunk");
  if (offset > u.total_bytes || bytes.size() > u.total_bytes - offset)
    return Status::InvalidArgument("chunk [" + std::to_string(offset) + ", +" + std::to_string(bytes.size()) +
                                   ") lies beyond the upload's " + std::to_string(u.total_bytes) + " bytes");
  if (proto::Fnv1a64Hex(bytes) != chunk_checksum)
    return Status::Corruption("chunk at offset " + std::to_string(offset) + ": checksum mismatch");
  int fd = ::open((dir_ + "/" + id + "/data").c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0) return Status::IoError(id + "/data: " + std::strerror(errno));
  size_t done = 0;
  while (done < bytes.size()) {
    ssize_t n = ::pwrite(fd, bytes.data() + done, bytes.size() - done, static_cast<off_t>(offset + done));
    if (n < 0) {
      if (errno == EINTR) continue;
      int e = errno;
      ::close(fd);
      return Status::IoError(id + "/data: " + std::strerror(e));
    }
    done += static_cast<size_t>(n);
  }
  ::close(fd);
  AddRange(&u.ranges, offset, offset + bytes.size());
  uint64_t& unsynced = unsynced_bytes_[id];
  unsynced += bytes.size();
  if (unsynced >= sync_every_bytes_ || u.Complete()) MAPKEEP_RETURN_IF_ERROR(SyncAndSave(u));
  return u;
}

Status UploadManager::SyncAndSave(Upload& u) {
  int fd = ::open((dir_ + "/" + u.id + "/data").c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0) return Status::IoError(u.id + "/data: " + std::strerror(errno));
  int rc = ::fdatasync(fd);
  ::close(fd);
  if (rc != 0) return Status::IoError(u.id + "/data: fdatasync: " + std::strerror(errno));
  MAPKEEP_RETURN_IF_ERROR(Save(u));  // only ranges whose bytes are synced reach meta.json
  unsynced_bytes_[u.id] = 0;
  return Status::Ok();
}

Result<std::string> UploadManager::VerifiedDataPath(const std::string& id) {
  auto it = uploads_.find(id);
  if (it == uploads_.end()) return Status::NotFound("upload '" + id + "' not found");
  const Upload& u = it->second;
  if (!u.Complete())
    return Status::FailedPrecondition("upload '" + id + "' is incomplete: " + std::to_string(u.ReceivedBytes()) + " of " +
                                      std::to_string(u.total_bytes) + " bytes received");
  std::string path = dir_ + "/" + id + "/data";
  MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadWholeFile(path));
  if (bytes.size() != u.total_bytes || proto::Fnv1a64Hex(bytes) != u.checksum)
    return Status::Corruption("upload '" + id + "': the received bytes do not match the announced checksum " + u.checksum);
  return path;
}

Status UploadManager::MarkCommitted(const std::string& id, int64_t job_id, const std::string& session_id) {
  auto it = uploads_.find(id);
  if (it == uploads_.end()) return Status::NotFound("upload '" + id + "' not found");
  Upload n = it->second;
  n.committed = true;
  n.job_id = job_id;
  n.session_id = session_id;
  MAPKEEP_RETURN_IF_ERROR(Save(n));
  it->second = n;
  std::error_code ec;
  fs::remove(dir_ + "/" + id + "/data", ec);
  return Status::Ok();
}

size_t UploadManager::OpenCount() const {
  size_t n = 0;
  for (const auto& [id, u] : uploads_) n += u.committed ? 0 : 1;
  return n;
}

}  // namespace mapkeep::daemon
