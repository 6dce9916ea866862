#pragma once
// ParallelFor: contiguous chunks on std::threads (no OpenMP regions per call).

#include <algorithm>
#include <thread>
#include <vector>

namespace mapkeep {

/// Runs fn(begin, end) over [0, n) split in contiguous chunks on `num_threads` threads
/// (0 = hardware concurrency). Blocks until done. fn must be thread-safe across chunks.
/// `min_per_thread`: items a thread must get at least (tiny inputs run on one thread); 1024
/// suits items of a few operations (points), 1 suits heavy items (scans, clusters, blocks of
/// thousands of points) — with 1024, 60 scans ran on one thread.
template <typename Fn>
void ParallelFor(size_t n, Fn&& fn, int num_threads = 0, size_t min_per_thread = 1024) {
  if (n == 0) return;
  size_t threads = num_threads > 0 ? static_cast<size_t>(num_threads)
                                   : std::max(1u, std::thread::hardware_concurrency());
  threads = std::min(threads, std::max<size_t>(1, n / std::max<size_t>(1, min_per_thread)));
  if (threads <= 1) {
    fn(size_t{0}, n);
    return;
  }
  std::vector<std::thread> pool;
  pool.reserve(threads - 1);
  const size_t chunk = (n + threads - 1) / threads;
  for (size_t t = 1; t < threads; ++t) {
    const size_t b = t * chunk, e = std::min(n, b + chunk);
    if (b >= e) break;
    pool.emplace_back([&fn, b, e] { fn(b, e); });
  }
  fn(size_t{0}, std::min(n, chunk));
  for (auto& th : pool) th.join();
}

}  // namespace mapkeep
