#pragma once
// Env: the seam through which the store touches the file system (LevelDB's Env idea). Every
// blob, session and temp-file operation goes through it so tests can inject faults
// (FaultInjectionEnv). SQLite does its own I/O (its VFS); its durability is SQLite's
// (WAL + synchronous=FULL).
//
// Thread safety: Env implementations are thread-safe; a WritableFile is used by one thread.

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "core/common/status.h"

namespace mapkeep::storage {

class WritableFile {
 public:
  virtual ~WritableFile() = default;
  [[nodiscard]] virtual Status Append(const void* data, size_t size) = 0;
  /// fsync: data and size durable when it returns OK.
  [[nodiscard]] virtual Status Sync() = 0;
  [[nodiscard]] virtual Status Close() = 0;
};

/// An advisory exclusive lock (flock); released on destruction or when the process dies.
class FileLock {
 public:
  virtual ~FileLock() = default;
};

class Env {
 public:
  virtual ~Env() = default;

  /// Creates or truncates `path`.
  virtual Result<std::unique_ptr<WritableFile>> NewWritableFile(const std::string& path) = 0;
  /// Reads the whole file; ResourceExhausted when larger than max_bytes (checked before
  /// allocating).
  virtual Result<std::vector<uint8_t>> ReadFile(const std::string& path, uint64_t max_bytes) = 0;
  /// Like ReadFile, into `out` (its capacity is re-used: no fresh pages for repeated reads).
  [[nodiscard]] virtual Status ReadFileInto(const std::string& path, uint64_t max_bytes,
                                            std::vector<uint8_t>* out) {
    MAPKEEP_ASSIGN_OR_RETURN(*out, ReadFile(path, max_bytes));
    return Status::Ok();
  }
  /// Atomic rename (same file system); replaces `to`.
  [[nodiscard]] virtual Status RenameFile(const std::string& from, const std::string& to) = 0;
  [[nodiscard]] virtual Status RemoveFile(const std::string& path) = 0;
  /// Removes a directory and everything below it (OK when absent).
  [[nodiscard]] virtual Status RemoveDirRecursive(const std::string& path) = 0;
  /// Creates the directory (and parents); OK when it exists.
  [[nodiscard]] virtual Status CreateDir(const std::string& path) = 0;
  /// fsync of a directory, making renames/creations inside it durable.
  [[nodiscard]] virtual Status SyncDir(const std::string& path) = 0;
  /// Names (not paths) of the entries of `path`, without "." and "..".
  virtual Result<std::vector<std::string>> ListDir(const std::string& path) = 0;
  virtual bool FileExists(const std::string& path) = 0;
  virtual bool IsDirectory(const std::string& path) = 0;
  virtual Result<uint64_t> FileSize(const std::string& path) = 0;
  /// Last modification time, seconds since the Unix epoch.
  virtual Result<int64_t> FileModTime(const std::string& path) = 0;
  /// Sets the modification time to now (protects a re-used blob from a concurrent gc).
  [[nodiscard]] virtual Status TouchFile(const std::string& path) = 0;
  /// Bytes available to an unprivileged writer on the file system holding `path`.
  virtual Result<uint64_t> FreeSpace(const std::string& path) = 0;
  /// Non-blocking exclusive lock; FailedPrecondition when another holder has it.
  virtual Result<std::unique_ptr<FileLock>> TryLockFile(const std::string& path) = 0;
  /// Microseconds since the Unix epoch.
  virtual int64_t NowMicros() = 0;
};

/// The process-wide POSIX Env (never destroyed).
Env* DefaultEnv();

/// Writes `data` to `path` durably: tmp_path -> fsync -> rename -> fsync(dir of path).
/// tmp_path must be on the same file system.
[[nodiscard]] Status WriteFileDurably(Env* env, const std::string& tmp_path,
                                      const std::string& path, const void* data, size_t size,
                                      bool sync_dir = true);

/// "a/b/c.x" -> "a/b" ("." when no slash).
std::string DirName(const std::string& path);

/// FaultInjectionEnv: wraps another Env (not owned) and injects failures. Used by tests:
///  - FailWritesAfter(n): the (n+1)-th Append from now on, and all later ones, fail with
///    IoError (n = 0: the next Append fails); ClearFaults() stops it.
///  - SetNoSpace(true): every Append fails with ResourceExhausted "No space left on device"
///    (ENOSPC) and FreeSpace reports 0.
///  - DropUnsyncedData(): simulates a power cut: every file written through this Env is
///    truncated to its last synced size (removed if never synced), and every rename whose
///    directory was not synced afterwards is undone (the target removed).
class FaultInjectionEnv : public Env {
 public:
  explicit FaultInjectionEnv(Env* base) : base_(base) {}

  void FailWritesAfter(int64_t n);
  void SetNoSpace(bool no_space);
  void ClearFaults();
  [[nodiscard]] Status DropUnsyncedData();
  int64_t appends() const;

  Result<std::unique_ptr<WritableFile>> NewWritableFile(const std::string& path) override;
  Result<std::vector<uint8_t>> ReadFile(const std::string& path, uint64_t max_bytes) override {
    return base_->ReadFile(path, max_bytes);
  }
  Status ReadFileInto(const std::string& path, uint64_t max_bytes,
                      std::vector<uint8_t>* out) override {
    return base_->ReadFileInto(path, max_bytes, out);
  }
  Status RenameFile(const std::string& from, const std::string& to) override;
  Status RemoveFile(const std::string& path) override;
  Status RemoveDirRecursive(const std::string& path) override {
    return base_->RemoveDirRecursive(path);
  }
  Status CreateDir(const std::string& path) override { return base_->CreateDir(path); }
  Status SyncDir(const std::string& path) override;
  Result<std::vector<std::string>> ListDir(const std::string& path) override {
    return base_->ListDir(path);
  }
  bool FileExists(const std::string& path) override { return base_->FileExists(path); }
  bool IsDirectory(const std::string& path) override { return base_->IsDirectory(path); }
  Result<uint64_t> FileSize(const std::string& path) override { return base_->FileSize(path); }
  Result<int64_t> FileModTime(const std::string& path) override {
    return base_->FileModTime(path);
  }
  Status TouchFile(const std::string& path) override { return base_->TouchFile(path); }
  Result<uint64_t> FreeSpace(const std::string& path) override;
  Result<std::unique_ptr<FileLock>> TryLockFile(const std::string& path) override {
    return base_->TryLockFile(path);
  }
  int64_t NowMicros() override { return base_->NowMicros(); }

  // Called by the wrapped files.
  Status BeforeAppend();
  void OnSynced(const std::string& path, uint64_t size);
  void OnAppended(const std::string& path, uint64_t size);

 private:
  struct FileState {
    uint64_t size = 0;
    uint64_t synced_size = 0;
    bool ever_synced = false;
  };
  Env* base_;
  mutable std::mutex mu_;
  int64_t fail_after_ = -1;  // -1: never
  bool no_space_ = false;
  int64_t appends_ = 0;
  std::unordered_map<std::string, FileState> files_;
  std::unordered_map<std::string, std::string> unsynced_renames_;  // target -> dir
};

}  // namespace mapkeep::storage
