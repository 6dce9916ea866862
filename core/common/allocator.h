#pragma once
// Process-wide allocator settings for the executables (mapkeep, mapkeepd, benches). Call once at
// the start of main(), before any thread starts. Libraries never call it.

namespace mapkeep {

/// Keeps memory that a job freed in the heap for the next allocation instead of returning it to
/// the kernel (glibc: M_MMAP_THRESHOLD 256 MiB, M_TRIM_THRESHOLD 512 MiB; no-op elsewhere).
///
/// Why: every stage allocates and frees arrays of a few to a few tens of MB (a cloud's fields,
/// voxel groupings, KD-trees). With glibc's defaults each such array is a fresh mmap, and every
/// page of it faults in when first written: on the 32-beam throughput bench (60 scans) page
/// faults were ~6% of all CPU samples, most on the one thread that runs the serial parts.
/// Measured on that bench (2 vCPU, throughput_bench --beams 32 --scans 60 --guess yes): wall
/// 6.2-6.3 s -> 5.7-5.9 s, 64 beams 12.1 -> 11.1 s, peak RSS unchanged (0.51 / 1.03 GB).
/// Arrays above 256 MiB are still mapped on their own (returned at once when freed); at most
/// 512 MiB of free heap is kept at the top of an arena.
/// Returns false if the C library refused a setting.
bool KeepFreedMemoryForReuse();

/// Asks for transparent huge pages for the heap: when the kernel gives them only to memory that
/// asks (/sys/kernel/mm/transparent_hugepage/enabled is "madvise", Debian's default) and glibc's
/// glibc.malloc.hugetlb tunable is not set yet, re-executes this program (the file /proc/self/exe
/// points to, so that the process keeps its name; same argv and environment, same pid) once with
/// glibc.malloc.hugetlb=1 added to GLIBC_TUNABLES; glibc reads tunables only at start-up, so
/// there is no other way to set it from inside. Returns (and the program goes on as it is) when
/// there is nothing to do, when MAPKEEP_NO_HUGEPAGES is set, or when the exec fails.
///
/// Why: KD-tree searches over maps of millions of points are TLB-bound; with 4 KiB pages
/// `mapkeep evaluate` of 10 M vs 10 M points spent 6.5 s in its nearest-distance step, with huge
/// pages 4.7 s (whole command 11.5 -> 9.1-9.3 s on the 2-vCPU machine of BENCHMARK.md).
void UseTransparentHugePages(char** argv);

/// Both of the above, huge pages first: the call for main().
void TuneAllocator(char** argv);

}  // namespace mapkeep
