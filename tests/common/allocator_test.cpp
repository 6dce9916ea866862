#include "core/common/allocator.h"

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include <gtest/gtest.h>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace mapkeep {
namespace {

#if defined(__GLIBC__)
// A freed 64 MiB array stays in the heap for the next job instead of being unmapped: with
// glibc's defaults it is its own mmap (counted in hblkhd) and gone from the process when freed.
TEST(AllocatorTest, AFreedLargeArrayStaysInTheHeap) {
  ASSERT_TRUE(KeepFreedMemoryForReuse());
  constexpr size_t kBytes = size_t{64} << 20;
  const struct mallinfo2 before = mallinfo2();
  char* p = static_cast<char*>(std::malloc(kBytes));
  ASSERT_NE(p, nullptr);
  for (size_t i = 0; i < kBytes; i += 4096) p[i] = 1;  // touch it, as a stage would
  const struct mallinfo2 during = mallinfo2();
  EXPECT_EQ(during.hblkhd, before.hblkhd) << "the array was mapped on its own";
  std::free(p);
  const struct mallinfo2 after = mallinfo2();
  EXPECT_GE(after.arena, before.arena + kBytes) << "the freed array was returned to the kernel";
  EXPECT_GE(after.fordblks, kBytes) << "the freed array is not free heap for the next allocation";
}

// The kernel's THP mode: "always", "madvise" or "never" (the bracketed word), "" if unknown.
std::string ThpMode() {
  std::ifstream f("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string line;
  std::getline(f, line);
  const size_t a = line.find('['), b = line.find(']');
  return a == std::string::npos || b == std::string::npos ? "" : line.substr(a + 1, b - a - 1);
}

// Runs the probe with `env` before it (an env(1) argument list) and returns its output line.
std::string RunProbe(const std::string& env) {
  const std::string cmd = "env " + env + " " + MAPKEEP_HUGEPAGES_PROBE;
  FILE* p = popen(cmd.c_str(), "r");
  if (p == nullptr) return "popen failed";
  char buf[512] = {0};
  std::string out = fgets(buf, sizeof buf, p) ? buf : "";
  pclose(p);
  return out;
}

long HugeKb(const std::string& line) {
  const size_t at = line.find("anon_huge_kb=");
  return at == std::string::npos ? -1 : std::atol(line.c_str() + at + 13);
}

// A process that tunes its allocator re-executes itself once with glibc.malloc.hugetlb=1 where the
// kernel gives huge pages only on request, keeps its name and the user's own tunables, and its
// heap then holds huge pages; MAPKEEP_NO_HUGEPAGES leaves it as it was started.
TEST(AllocatorTest, TheHeapAsksForTransparentHugePages) {
  const std::string mode = ThpMode();
  if (mode != "madvise") GTEST_SKIP() << "THP mode '" << mode << "': nothing to ask for";
  const std::string plain = RunProbe("-u GLIBC_TUNABLES -u MAPKEEP_NO_HUGEPAGES");
  EXPECT_NE(plain.find("tunables=glibc.malloc.hugetlb=1 "), std::string::npos) << plain;
  EXPECT_GT(HugeKb(plain), 0) << plain;
  EXPECT_NE(plain.find("comm=hugepages_probe"), std::string::npos) << "the re-exec renamed the process: " << plain;
  const std::string kept = RunProbe("-u MAPKEEP_NO_HUGEPAGES GLIBC_TUNABLES=glibc.malloc.perturb=0");
  EXPECT_NE(kept.find("tunables=glibc.malloc.perturb=0:glibc.malloc.hugetlb=1 "), std::string::npos) << kept;
  const std::string off = RunProbe("-u GLIBC_TUNABLES MAPKEEP_NO_HUGEPAGES=1");
  EXPECT_NE(off.find("tunables= "), std::string::npos) << off;
  EXPECT_EQ(HugeKb(off), 0) << off;
}
#endif

}  // namespace
}  // namespace mapkeep
