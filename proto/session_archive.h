#pragma once
// mapkeep-session-archive/1 (docs/protocol.md): a session directory as one byte string, so an
// upload is one resumable, checksummed stream. Parsing never trusts a size field.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "core/common/status.h"

namespace mapkeep::proto {

inline constexpr std::string_view kArchiveMagic = "MKSA0001";
inline constexpr std::string_view kArchiveFormat = "mapkeep-session-archive/1";

struct ArchiveEntry {
  std::string path;   // relative, '/'-separated
  uint64_t offset = 0;  // of the file's bytes within the archive
  uint64_t size = 0;
};

/// True for a safe relative path: non-empty, <= 255 bytes, no leading '/', no '..' or '.'
/// component, no empty component, no NUL or backslash.
bool IsSafeArchivePath(std::string_view path);

/// Packs every regular file under `dir` (recursively, sorted by path) into an archive.
Result<std::string> PackSessionDirectory(const std::string& dir);

/// Lists the entries of an archive held in memory; Corruption naming the problem otherwise.
Result<std::vector<ArchiveEntry>> ParseArchive(std::string_view bytes);

/// Unpacks an archive file into `out_dir` (created). Validates everything before writing.
Status UnpackArchiveFile(const std::string& archive_path, const std::string& out_dir);

}  // namespace mapkeep::proto
