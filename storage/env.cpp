#include "storage/env.h"

#include <dirent.h>
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <sys/time.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>

namespace mapkeep::storage {
namespace {

Status ErrnoStatus(const std::string& what, const std::string& path, int err) {
  std::string msg = path + ": " + what + ": " + std::strerror(err);
  if (err == ENOSPC || err == EDQUOT) return Status::ResourceExhausted(msg);
  if (err == ENOENT) return Status::NotFound(msg);
  return Status::IoError(msg);
}

class PosixWritableFile : public WritableFile {
 public:
  PosixWritableFile(std::string path, int fd) : path_(std::move(path)), fd_(fd) {}
  ~PosixWritableFile() override {
    if (fd_ >= 0) ::close(fd_);
  }
  Status Append(const void* data, size_t size) override {
    const char* p = static_cast<const char*>(data);
    while (size > 0) {
      const ssize_t n = ::write(fd_, p, size);
      if (n < 0) {
        if (errno == EINTR) continue;
        return ErrnoStatus("write", path_, errno);
      }
      p += n;
      size -= static_cast<size_t>(n);
    }
    return Status::Ok();
  }
  Status Sync() override {
    if (::fdatasync(fd_) != 0) return ErrnoStatus("fdatasync", path_, errno);
    return Status::Ok();
  }
  Status Close() override {
    if (fd_ < 0) return Status::Ok();
    const int rc = ::close(fd_);
    fd_ = -1;
    if (rc != 0) return ErrnoStatus("close", path_, errno);
    return Status::Ok();
  }

 private:
  std::string path_;
  int fd_;
};

class PosixFileLock : public FileLock {
 public:
  explicit PosixFileLock(int fd) : fd_(fd) {}
  ~PosixFileLock() override {
    ::flock(fd_, LOCK_UN);
    ::close(fd_);
  }

 private:
  int fd_;
};

class PosixEnv : public Env {
 public:
  Result<std::unique_ptr<WritableFile>> NewWritableFile(const std::string& path) override {
    const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) return ErrnoStatus("open for writing", path, errno);
    return std::unique_ptr<WritableFile>(new PosixWritableFile(path, fd));
  }
  Result<std::vector<uint8_t>> ReadFile(const std::string& path, uint64_t max_bytes) override {
    std::vector<uint8_t> out;
    MAPKEEP_RETURN_IF_ERROR(ReadFileInto(path, max_bytes, &out));
    return out;
  }
  Status ReadFileInto(const std::string& path, uint64_t max_bytes,
                      std::vector<uint8_t>* out_buf) override {
    std::vector<uint8_t>& out = *out_buf;
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return ErrnoStatus("open", path, errno);
    struct stat st;
    if (::fstat(fd, &st) != 0) {
      const int e = errno;
      ::close(fd);
      return ErrnoStatus("fstat", path, e);
    }
    const uint64_t size = static_cast<uint64_t>(st.st_size);
    if (size > max_bytes) {
      ::close(fd);
      return Status::ResourceExhausted(path + ": " + std::to_string(size) +
                                       " bytes exceeds the limit of " +
                                       std::to_string(max_bytes));
    }
    out.resize(size);
    size_t done = 0;
    while (done < size) {
      const ssize_t n = ::read(fd, out.data() + done, size - done);
      if (n < 0) {
        if (errno == EINTR) continue;
        const int e = errno;
        ::close(fd);
        return ErrnoStatus("read", path, e);
      }
      if (n == 0) break;
      done += static_cast<size_t>(n);
    }
    ::close(fd);
    out.resize(done);
    return Status::Ok();
  }
  Status RenameFile(const std::string& from, const std::string& to) override {
    if (::rename(from.c_str(), to.c_str()) != 0) return ErrnoStatus("rename to " + to, from, errno);
    return Status::Ok();
  }
  Status RemoveFile(const std::string& path) override {
    if (::unlink(path.c_str()) != 0) return ErrnoStatus("unlink", path, errno);
    return Status::Ok();
  }
  Status RemoveDirRecursive(const std::string& path) override {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
    if (ec) return Status::IoError(path + ": remove: " + ec.message());
    return Status::Ok();
  }
  Status CreateDir(const std::string& path) override {
    std::error_code ec;
    std::filesystem::create_directories(path, ec);
    if (ec) return Status::IoError(path + ": mkdir: " + ec.message());
    return Status::Ok();
  }
  Status SyncDir(const std::string& path) override {
    const int fd = ::open(path.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (fd < 0) return ErrnoStatus("open directory", path, errno);
    const int rc = ::fsync(fd);
    const int e = errno;
    ::close(fd);
    if (rc != 0) return ErrnoStatus("fsync directory", path, e);
    return Status::Ok();
  }
  Result<std::vector<std::string>> ListDir(const std::string& path) override {
    DIR* d = ::opendir(path.c_str());
    if (d == nullptr) return ErrnoStatus("opendir", path, errno);
    std::vector<std::string> names;
    while (struct dirent* e = ::readdir(d)) {
      if (std::strcmp(e->d_name, ".") == 0 || std::strcmp(e->d_name, "..") == 0) continue;
      names.emplace_back(e->d_name);
    }
    ::closedir(d);
    return names;
  }
  bool FileExists(const std::string& path) override { return ::access(path.c_str(), F_OK) == 0; }
  bool IsDirectory(const std::string& path) override {
    struct stat st;
    return ::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
  }
  Result<uint64_t> FileSize(const std::string& path) override {
    struct stat st;
    if (::stat(path.c_str(), &st) != 0) return ErrnoStatus("stat", path, errno);
    return static_cast<uint64_t>(st.st_size);
  }
  Result<int64_t> FileModTime(const std::string& path) override {
    struct stat st;
    if (::stat(path.c_str(), &st) != 0) return ErrnoStatus("stat", path, errno);
    return static_cast<int64_t>(st.st_mtime);
  }
  Status TouchFile(const std::string& path) override {
    if (::utimes(path.c_str(), nullptr) != 0) return ErrnoStatus("utimes", path, errno);
    return Status::Ok();
  }
  Result<uint64_t> FreeSpace(const std::string& path) override {
    struct statvfs s;
    if (::statvfs(path.c_str(), &s) != 0) return ErrnoStatus("statvfs", path, errno);
    return static_cast<uint64_t>(s.f_bavail) * static_cast<uint64_t>(s.f_frsize);
  }
  Result<std::unique_ptr<FileLock>> TryLockFile(const std::string& path) override {
    const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd < 0) return ErrnoStatus("open lock file", path, errno);
    if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
      const int e = errno;
      ::close(fd);
      if (e == EWOULDBLOCK) return Status::FailedPrecondition(path + ": locked by another holder");
      return ErrnoStatus("flock", path, e);
    }
    return std::unique_ptr<FileLock>(new PosixFileLock(fd));
  }
  int64_t NowMicros() override {
    return std::chrono::duration_cast<std::chrono::microseconds>(
               std::chrono::system_clock::now().time_since_epoch())
        .count();
  }
};

class FaultWritableFile : public WritableFile {
 public:
  FaultWritableFile(FaultInjectionEnv* env, std::string path, std::unique_ptr<WritableFile> base)
      : env_(env), path_(std::move(path)), base_(std::move(base)) {}
  Status Append(const void* data, size_t size) override {
    MAPKEEP_RETURN_IF_ERROR(env_->BeforeAppend().WithContext(path_));
    MAPKEEP_RETURN_IF_ERROR(base_->Append(data, size));
    size_ += size;
    env_->OnAppended(path_, size_);
    return Status::Ok();
  }
  Status Sync() override {
    MAPKEEP_RETURN_IF_ERROR(base_->Sync());
    env_->OnSynced(path_, size_);
    return Status::Ok();
  }
  Status Close() override { return base_->Close(); }

 private:
  FaultInjectionEnv* env_;
  std::string path_;
  std::unique_ptr<WritableFile> base_;
  uint64_t size_ = 0;
};

}  // namespace

Env* DefaultEnv() {
  static Env* env = new PosixEnv();
  return env;
}

std::string DirName(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  if (slash == std::string::npos) return ".";
  if (slash == 0) return "/";
  return path.substr(0, slash);
}

Status WriteFileDurably(Env* env, const std::string& tmp_path, const std::string& path,
                        const void* data, size_t size, bool sync_dir) {
  {
    MAPKEEP_ASSIGN_OR_RETURN(auto file, env->NewWritableFile(tmp_path));
    Status s = file->Append(data, size);
    if (s.ok()) s = file->Sync();
    Status c = file->Close();
    if (s.ok()) s = c;
    if (!s.ok()) {
      (void)env->RemoveFile(tmp_path);
      return s;
    }
  }
  Status s = env->RenameFile(tmp_path, path);
  if (!s.ok()) {
    (void)env->RemoveFile(tmp_path);
    return s;
  }
  if (sync_dir) MAPKEEP_RETURN_IF_ERROR(env->SyncDir(DirName(path)));
  return Status::Ok();
}

// ---- FaultInjectionEnv ----

void FaultInjectionEnv::FailWritesAfter(int64_t n) {
  std::lock_guard lock(mu_);
  fail_after_ = n;
}
void FaultInjectionEnv::SetNoSpace(bool no_space) {
  std::lock_guard lock(mu_);
  no_space_ = no_space;
}
void FaultInjectionEnv::ClearFaults() {
  std::lock_guard lock(mu_);
  fail_after_ = -1;
  no_space_ = false;
}
int64_t FaultInjectionEnv::appends() const {
  std::lock_guard lock(mu_);
  return appends_;
}

Status FaultInjectionEnv::BeforeAppend() {
  std::lock_guard lock(mu_);
  ++appends_;
  if (no_space_) return Status::ResourceExhausted("write: No space left on device (injected)");
  if (fail_after_ >= 0) {
    if (fail_after_ == 0) return Status::IoError("write: Input/output error (injected)");
    --fail_after_;
  }
  return Status::Ok();
}

void FaultInjectionEnv::OnAppended(const std::string& path, uint64_t size) {
  std::lock_guard lock(mu_);
  files_[path].size = size;
}

void FaultInjectionEnv::OnSynced(const std::string& path, uint64_t size) {
  std::lock_guard lock(mu_);
  auto& f = files_[path];
  f.synced_size = size;
  f.ever_synced = true;
}

Result<std::unique_ptr<WritableFile>> FaultInjectionEnv::NewWritableFile(const std::string& path) {
  MAPKEEP_ASSIGN_OR_RETURN(auto base, base_->NewWritableFile(path));
  {
    std::lock_guard lock(mu_);
    files_[path] = FileState{};
  }
  return std::unique_ptr<WritableFile>(new FaultWritableFile(this, path, std::move(base)));
}

Status FaultInjectionEnv::RenameFile(const std::string& from, const std::string& to) {
  MAPKEEP_RETURN_IF_ERROR(base_->RenameFile(from, to));
  std::lock_guard lock(mu_);
  auto it = files_.find(from);
  if (it != files_.end()) {
    files_[to] = it->second;
    files_.erase(it);
  }
  unsynced_renames_[to] = DirName(to);
  return Status::Ok();
}

Status FaultInjectionEnv::RemoveFile(const std::string& path) {
  MAPKEEP_RETURN_IF_ERROR(base_->RemoveFile(path));
  std::lock_guard lock(mu_);
  files_.erase(path);
  unsynced_renames_.erase(path);
  return Status::Ok();
}

Status FaultInjectionEnv::SyncDir(const std::string& path) {
  MAPKEEP_RETURN_IF_ERROR(base_->SyncDir(path));
  std::lock_guard lock(mu_);
  for (auto it = unsynced_renames_.begin(); it != unsynced_renames_.end();) {
    if (it->second == path) it = unsynced_renames_.erase(it);
    else ++it;
  }
  return Status::Ok();
}

Result<uint64_t> FaultInjectionEnv::FreeSpace(const std::string& path) {
  {
    std::lock_guard lock(mu_);
    if (no_space_) return uint64_t{0};
  }
  return base_->FreeSpace(path);
}

Status FaultInjectionEnv::DropUnsyncedData() {
  std::lock_guard lock(mu_);
  for (const auto& [target, dir] : unsynced_renames_) {
    (void)dir;
    if (base_->FileExists(target)) MAPKEEP_RETURN_IF_ERROR(base_->RemoveFile(target));
    files_.erase(target);
  }
  unsynced_renames_.clear();
  for (const auto& [path, f] : files_) {
    if (!base_->FileExists(path)) continue;
    if (!f.ever_synced) {
      MAPKEEP_RETURN_IF_ERROR(base_->RemoveFile(path));
    } else if (f.synced_size < f.size) {
      if (::truncate(path.c_str(), static_cast<off_t>(f.synced_size)) != 0) {
        return Status::IoError(path + ": truncate failed");
      }
    }
  }
  files_.clear();
  return Status::Ok();
}

}  // namespace mapkeep::storage
