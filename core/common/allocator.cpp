#include "core/common/allocator.h"

#include <cstdlib>  // defines __GLIBC__ on glibc
#include <cstring>
#include <fstream>
#include <string>

#if defined(__GLIBC__)
#include <malloc.h>
#include <unistd.h>
#endif

namespace mapkeep {

bool KeepFreedMemoryForReuse() {
#if defined(__GLIBC__)
  // Setting either turns off glibc's dynamic threshold, which would otherwise let the mmap
  // threshold climb only to 32 MiB and trim the heap back after every large free.
  constexpr int kMmapThreshold = 256 << 20;
  constexpr int kTrimThreshold = 512 << 20;
  const bool mmap_ok = mallopt(M_MMAP_THRESHOLD, kMmapThreshold) == 1;
  const bool trim_ok = mallopt(M_TRIM_THRESHOLD, kTrimThreshold) == 1;
  return mmap_ok && trim_ok;
#else
  return true;
#endif
}

void UseTransparentHugePages(char** argv) {
#if defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 35))
  constexpr const char* kTunable = "glibc.malloc.hugetlb";
  if (argv == nullptr || argv[0] == nullptr || std::getenv("MAPKEEP_NO_HUGEPAGES") != nullptr) return;
  const char* tunables = std::getenv("GLIBC_TUNABLES");
  if (tunables != nullptr && std::strstr(tunables, kTunable) != nullptr) return;  // set (by us or the user)
  std::ifstream mode_file("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string mode;
  std::getline(mode_file, mode);
  if (mode.find("[madvise]") == std::string::npos) return;  // "always" has them, "never" refuses
  std::string value = tunables != nullptr && *tunables != '\0' ? std::string(tunables) + ":" : std::string();
  value += std::string(kTunable) + "=1";
  // The resolved path, not /proc/self/exe itself: the kernel names a process after the file it
  // executes, and "exe" would replace "mapkeepd" in ps, pgrep and the logs.
  char path[4096];
  const ssize_t len = readlink("/proc/self/exe", path, sizeof path - 1);
  if (len <= 0 || static_cast<size_t>(len) >= sizeof path - 1) return;
  path[len] = '\0';
  if (setenv("GLIBC_TUNABLES", value.c_str(), 1) != 0) return;
  execv(path, argv);
  // Only on failure: go on without huge pages, and do not leave the variable for children.
  if (tunables != nullptr) setenv("GLIBC_TUNABLES", tunables, 1);
  else unsetenv("GLIBC_TUNABLES");
#else
  (void)argv;
#endif
}

void TuneAllocator(char** argv) {
  UseTransparentHugePages(argv);
  KeepFreedMemoryForReuse();
}

}  // namespace mapkeep
