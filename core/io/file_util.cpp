// File access for core/io: whole-file reads (mmap or one read), atomic writes.

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <charconv>
#include <cstring>
#include <string>

#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

std::string Errno() { return std::strerror(errno); }

Status ReadAll(int fd, uint8_t* dst, size_t size, const std::string& path) {
  size_t done = 0;
  while (done < size) {
    const ssize_t r = ::read(fd, dst + done, size - done);
    if (r < 0) {
      if (errno == EINTR) continue;
      return Status::IoError(path + ": read failed: " + Errno());
    }
    if (r == 0) return Status::IoError(path + ": file shrank while reading");
    done += static_cast<size_t>(r);
  }
  return Status::Ok();
}

Result<int> OpenForRead(const std::string& path, size_t* size) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    if (errno == ENOENT) return Status::NotFound(path + ": no such file");
    return Status::IoError(path + ": cannot open: " + Errno());
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0) {
    ::close(fd);
    return Status::IoError(path + ": cannot stat: " + Errno());
  }
  if (S_ISDIR(st.st_mode)) {
    ::close(fd);
    return Status::InvalidArgument(path + ": is a directory, expected a file");
  }
  *size = static_cast<size_t>(st.st_size);
  return fd;
}

}  // namespace

namespace internal {

MappedFile::~MappedFile() {
  if (map_ != nullptr) ::munmap(map_, size_);
}

MappedFile& MappedFile::operator=(MappedFile&& o) noexcept {
  if (this == &o) return *this;
  if (map_ != nullptr) ::munmap(map_, size_);
  buffer_ = std::move(o.buffer_);
  map_ = o.map_;
  size_ = o.size_;
  data_ = map_ != nullptr ? static_cast<const uint8_t*>(map_) : buffer_.data();
  o.map_ = nullptr;
  o.data_ = nullptr;
  o.size_ = 0;
  return *this;
}

Result<MappedFile> MapFile(const std::string& path) {
  size_t size = 0;
  MAPKEEP_ASSIGN_OR_RETURN(const int fd, OpenForRead(path, &size));
  MappedFile f;
  if (size > 0) {
    void* m = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE | MAP_POPULATE, fd, 0);
    if (m != MAP_FAILED) {
      f.map_ = m;
      f.size_ = size;
      f.data_ = static_cast<const uint8_t*>(m);
      ::close(fd);
      return f;
    }
    f.buffer_.resize(size);
    Status s = ReadAll(fd, f.buffer_.data(), size, path);
    ::close(fd);
    if (!s.ok()) return s;
  } else {
    ::close(fd);
  }
  f.size_ = size;
  f.data_ = f.buffer_.data();
  return f;
}

void AdviseHugePages(const void* p, size_t bytes) {
  constexpr uintptr_t kHuge = uintptr_t{2} << 20;
  if (p == nullptr || bytes < (size_t{4} << 20)) return;
  const uintptr_t b = reinterpret_cast<uintptr_t>(p);
  const uintptr_t begin = (b + kHuge - 1) & ~(kHuge - 1);
  const uintptr_t end = (b + bytes) & ~(kHuge - 1);
  if (end > begin) ::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
}

std::string BaseName(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

std::string Lower(std::string_view s) {
  std::string out(s);
  for (char& c : out)
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  return out;
}

std::vector<std::string_view> SplitWs(std::string_view s) {
  std::vector<std::string_view> out;
  SplitWsInto(s, &out);
  return out;
}

void SplitWsInto(std::string_view s, std::vector<std::string_view>* out_ptr) {
  auto& out = *out_ptr;
  out.clear();
  size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && (s[i] == ' ' || s[i] == '\t' || s[i] == '\r')) ++i;
    size_t j = i;
    while (j < s.size() && s[j] != ' ' && s[j] != '\t' && s[j] != '\r') ++j;
    if (j > i) out.push_back(s.substr(i, j - i));
    i = j;
  }
}

bool ParseDouble(std::string_view s, double* v) {
  if (!s.empty() && s[0] == '+') s.remove_prefix(1);
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), *v);
  if (r.ec == std::errc::result_out_of_range) {
    // from_chars leaves *v untouched on overflow; treat as +-inf, never as garbage.
    *v = (s[0] == '-') ? -HUGE_VAL : HUGE_VAL;
    return r.ptr == s.data() + s.size();
  }
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

bool ParseInt64(std::string_view s, int64_t* v) {
  if (!s.empty() && s[0] == '+') s.remove_prefix(1);
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), *v);
  return r.ec == std::errc() && r.ptr == s.data() + s.size();
}

}  // namespace internal

Result<std::vector<uint8_t>> ReadFileBytes(const std::string& path, size_t max_bytes) {
  size_t size = 0;
  MAPKEEP_ASSIGN_OR_RETURN(const int fd, OpenForRead(path, &size));
  if (size > max_bytes) {
    ::close(fd);
    return Status::ResourceExhausted(path + ": file is " + std::to_string(size) +
                                     " bytes, limit is " + std::to_string(max_bytes));
  }
  std::vector<uint8_t> bytes(size);
  Status s = ReadAll(fd, bytes.data(), size, path);
  ::close(fd);
  if (!s.ok()) return s;
  return bytes;
}

Status WriteFileAtomic(const std::string& path, const void* data, size_t size) {
  const size_t slash = path.find_last_of('/');
  const std::string dir = slash == std::string::npos ? "." : (slash == 0 ? "/" : path.substr(0, slash));
  std::string tmp = path + ".tmp.XXXXXX";
  std::vector<char> tmpl(tmp.begin(), tmp.end());
  tmpl.push_back('\0');
  const int fd = ::mkstemp(tmpl.data());
  if (fd < 0) return Status::IoError(path + ": cannot create temporary file: " + Errno());
  tmp.assign(tmpl.data());
  auto fail = [&](const std::string& what) {
    const std::string err = Errno();
    ::close(fd);
    ::unlink(tmp.c_str());
    return Status::IoError(path + ": " + what + ": " + err);
  };
  const auto* p = static_cast<const uint8_t*>(data);
  size_t done = 0;
  while (done < size) {
    const ssize_t w = ::write(fd, p + done, size - done);
    if (w < 0) {
      if (errno == EINTR) continue;
      return fail("write failed");
    }
    done += static_cast<size_t>(w);
  }
  if (::fchmod(fd, 0644) != 0) return fail("chmod failed");
  if (::fsync(fd) != 0) return fail("fsync failed");
  if (::close(fd) != 0) {
    const std::string err = Errno();
    ::unlink(tmp.c_str());
    return Status::IoError(path + ": close failed: " + err);
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string err = Errno();
    ::unlink(tmp.c_str());
    return Status::IoError(path + ": rename failed: " + err);
  }
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);  // best effort: some file systems refuse fsync on directories
    ::close(dfd);
  }
  return Status::Ok();
}

}  // namespace mapkeep::io
