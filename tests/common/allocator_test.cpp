#include "core/common/allocator.h"

#include <cstdlib>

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
#endif

}  // namespace
}  // namespace mapkeep
