// allocator_test's probe: calls TuneAllocator(argv) as a main() does, then touches a 64 MiB heap
// array and prints what the process got: "tunables=<GLIBC_TUNABLES> anon_huge_kb=<N> comm=<name>"
// (comm: the process name ps and pgrep see, which the re-exec must keep).
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>

#include "core/common/allocator.h"

int main(int, char** argv) {
  mapkeep::TuneAllocator(argv);
  constexpr size_t kBytes = size_t{64} << 20;
  char* p = static_cast<char*>(std::malloc(kBytes));
  if (p == nullptr) return 2;
  std::memset(p, 1, kBytes);
  long huge_kb = 0;
  std::ifstream smaps("/proc/self/smaps_rollup");
  for (std::string line; std::getline(smaps, line);)
    if (line.rfind("AnonHugePages:", 0) == 0) huge_kb = std::atol(line.c_str() + 14);
  std::string comm;
  std::getline(std::ifstream("/proc/self/comm") >> std::ws, comm);
  const char* t = std::getenv("GLIBC_TUNABLES");
  std::cout << "tunables=" << (t ? t : "") << " anon_huge_kb=" << huge_kb << " touched=" << static_cast<int>(p[kBytes / 2])
            << " comm=" << comm << "\n";
  std::free(p);
  return 0;
}
