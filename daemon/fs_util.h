#pragma once
// Small durable-file helpers for the daemon (write temp -> fsync -> rename -> fsync dir).

#include <cstdint>
#include <string>

#include "core/common/status.h"

namespace mapkeep::daemon {

/// Replaces `path` atomically and durably with `bytes`.
Status AtomicWriteFile(const std::string& path, const std::string& bytes);
Result<std::string> ReadWholeFile(const std::string& path);
Status FsyncDir(const std::string& dir);
/// Free bytes available to unprivileged users on the filesystem holding `path`.
Result<uint64_t> FreeDiskBytes(const std::string& path);
int64_t NowMicros();

}  // namespace mapkeep::daemon
