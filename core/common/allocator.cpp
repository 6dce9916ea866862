#include "core/common/allocator.h"

#include <cstdlib>  // defines __GLIBC__ on glibc

#if defined(__GLIBC__)
#include <malloc.h>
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

}  // namespace mapkeep
