#include "proto/session_archive.h"

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace mapkeep::proto {
namespace fs = std::filesystem;
namespace {

void PutLe(std::string& out, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) out.push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
}

uint64_t GetLe(std::string_view s, size_t at, int bytes) {
  uint64_t v = 0;
  for (int i = 0; i < bytes; ++i) v |= static_cast<uint64_t>(static_cast<unsigned char>(s[at + static_cast<size_t>(i)])) << (8 * i);
  return v;
}

}  // namespace

bool IsSafeArchivePath(std::string_view path) {
  if (path.empty() || path.size() > 255 || path.front() == '/') return false;
  size_t start = 0;
  while (start <= path.size()) {
    size_t end = path.find('/', start);
    if (end == std::string_view::npos) end = path.size();
    std::string_view comp = path.substr(start, end - start);
    if (comp.empty() || comp == "." || comp == "..") return false;
    start = end + 1;
  }
  for (char c : path)
    if (c == '\0' || c == '\\') return false;
  return true;
}

Result<std::string> PackSessionDirectory(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return Status::InvalidArgument(dir + ": not a directory");
  std::vector<std::string> rel;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    std::string r = fs::relative(it->path(), dir, ec).generic_string();
    if (!IsSafeArchivePath(r)) return Status::InvalidArgument(dir + ": unsupported file name '" + r + "'");
    rel.push_back(r);
  }
  if (ec) return Status::IoError(dir + ": " + ec.message());
  std::sort(rel.begin(), rel.end());
  if (rel.empty()) return Status::InvalidArgument(dir + ": empty session directory");
  std::string out(kArchiveMagic);
  PutLe(out, rel.size(), 4);
  for (const auto& r : rel) {
    std::ifstream in(fs::path(dir) / r, std::ios::binary);
    if (!in) return Status::IoError(dir + "/" + r + ": cannot open");
    std::ostringstream ss;
    ss << in.rdbuf();
    std::string bytes = ss.str();
    PutLe(out, r.size(), 2);
    out += r;
    PutLe(out, bytes.size(), 8);
    out += bytes;
  }
  return out;
}

Result<std::vector<ArchiveEntry>> ParseArchive(std::string_view bytes) {
  if (bytes.size() < 12 || bytes.substr(0, 8) != kArchiveMagic)
    return Status::Corruption("session archive: bad magic (not mapkeep-session-archive/1)");
  uint64_t count = GetLe(bytes, 8, 4);
  size_t at = 12;
  std::vector<ArchiveEntry> entries;
  // Each entry needs >= 2 + 1 + 8 bytes: bound the count by what the bytes can hold.
  if (count > (bytes.size() - at) / 11) return Status::Corruption("session archive: file count " + std::to_string(count) + " exceeds what the bytes can hold");
  entries.reserve(count);
  for (uint64_t i = 0; i < count; ++i) {
    if (bytes.size() - at < 2) return Status::Corruption("session archive: truncated in entry " + std::to_string(i));
    size_t plen = GetLe(bytes, at, 2);
    at += 2;
    if (bytes.size() - at < plen + 8) return Status::Corruption("session archive: truncated path in entry " + std::to_string(i));
    std::string path(bytes.substr(at, plen));
    at += plen;
    if (!IsSafeArchivePath(path)) return Status::Corruption("session archive: unsafe path in entry " + std::to_string(i));
    uint64_t size = GetLe(bytes, at, 8);
    at += 8;
    if (size > bytes.size() - at)
      return Status::Corruption("session archive: '" + path + "' claims " + std::to_string(size) + " bytes, only " +
                                std::to_string(bytes.size() - at) + " remain");
    entries.push_back({path, at, size});
    at += size;
  }
  if (at != bytes.size()) return Status::Corruption("session archive: " + std::to_string(bytes.size() - at) + " trailing bytes");
  return entries;
}

Status UnpackArchiveFile(const std::string& archive_path, const std::string& out_dir) {
  std::ifstream in(archive_path, std::ios::binary);
  if (!in) return Status::IoError(archive_path + ": cannot open");
  std::ostringstream ss;
  ss << in.rdbuf();
  std::string bytes = ss.str();
  MAPKEEP_ASSIGN_OR_RETURN(auto entries, ParseArchive(bytes));
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec) return Status::IoError(out_dir + ": " + ec.message());
  for (const auto& e : entries) {
    fs::path p = fs::path(out_dir) / e.path;
    fs::create_directories(p.parent_path(), ec);
    if (ec) return Status::IoError(p.string() + ": " + ec.message());
    std::ofstream out(p, std::ios::binary | std::ios::trunc);
    out.write(bytes.data() + e.offset, static_cast<std::streamsize>(e.size));
    if (!out) return Status::IoError(p.string() + ": write failed");
  }
  return Status::Ok();
}

}  // namespace mapkeep::proto
