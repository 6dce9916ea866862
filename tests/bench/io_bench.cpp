// io_bench [--quick] [--points N]: write and read N points (default 10M; --quick 1M) with
// x y z intensity in each format, warm page cache, best of 3. Prints a markdown section.
//
// Recipe: cmake -S . -B build-bench -G Ninja -DCMAKE_BUILD_TYPE=Release -DMAPKEEP_BUILD_BENCH=ON
//         cmake --build build-bench --target io_bench && build-bench/tests/bench/io_bench

#include <unistd.h>

#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <random>
#include <string>

#include "core/common/allocator.h"
#include "core/io/cloud_io.h"

namespace {

using mapkeep::PointCloud;
namespace io = mapkeep::io;

double ProcessCpuSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

// Best wall time of `reps` runs; *cpu gets the process CPU time (user + sys) of that run, which
// is less disturbed than wall time when the machine is shared.
double BestSeconds(const std::function<bool()>& fn, int reps, double* cpu) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    const double c0 = ProcessCpuSeconds();
    const auto t0 = std::chrono::steady_clock::now();
    if (!fn()) return -1;
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (wall < best) {
      best = wall;
      *cpu = ProcessCpuSeconds() - c0;
    }
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  size_t n = 10'000'000;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--quick") == 0) n = 1'000'000;
    if (std::strcmp(argv[i], "--points") == 0 && i + 1 < argc) n = std::strtoull(argv[++i], nullptr, 10);
  }
  const char* tmp_env = std::getenv("TMPDIR");
  std::string tmpl = std::string(tmp_env ? tmp_env : "/tmp") + "/io_bench.XXXXXX";
  if (!mkdtemp(tmpl.data())) return 1;
  const std::string dir = tmpl;

  PointCloud cloud(n);
  cloud.intensity.resize(n);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(-100.f, 100.f);
  for (size_t i = 0; i < n; ++i) {
    // Quantised like a real scan (mm), so binary_compressed sees realistic redundancy.
    cloud.points[i] = Eigen::Vector3f(std::round(u(rng) * 1000) / 1000, std::round(u(rng) * 1000) / 1000,
                                      std::round(u(rng) * 100) / 1000);
    cloud.intensity[i] = static_cast<float>(rng() % 256);
  }

  struct Case {
    const char* name;
    std::string file;
    std::function<mapkeep::Status(const std::string&)> write;
  };
  const Case cases[] = {
      {"PCD binary", dir + "/a.pcd", [&](const std::string& p) { return io::WritePcd(p, cloud, io::PcdEncoding::kBinary); }},
      {"PCD binary_compressed", dir + "/c.pcd", [&](const std::string& p) { return io::WritePcd(p, cloud, io::PcdEncoding::kBinaryCompressed); }},
      {"PLY binary", dir + "/a.ply", [&](const std::string& p) { return io::WritePly(p, cloud, true); }},
      {"KITTI .bin", dir + "/a.bin", [&](const std::string& p) { return io::WriteKittiBin(p, cloud); }},
      {"PCD ascii", dir + "/t.pcd", [&](const std::string& p) { return io::WritePcd(p, cloud, io::PcdEncoding::kAscii); }},
  };
  std::printf("## io: point-cloud read/write throughput\n\n");
  std::printf("%zu points, fields x y z intensity (16 bytes/point), warm page cache, best of 3; "
              "writes include fsync + rename.\n\n", n);
  std::printf("| format | file MB | write s (cpu s) | write M pts/s | read s (cpu s) | read M pts/s |\n");
  std::printf("|---|---|---|---|---|---|\n");
  for (const auto& c : cases) {
    const int reps = std::strcmp(c.name, "PCD ascii") == 0 ? 1 : 3;
    double wcpu = 0, rcpu = 0;
    const double w = BestSeconds([&] { return c.write(c.file).ok(); }, reps, &wcpu);
    size_t got = 0;
    const double r = BestSeconds([&] {
      auto res = io::ReadCloud(c.file);
      got = res.ok() ? res->size() : 0;
      return res.ok();
    }, reps, &rcpu);
    std::error_code ec;
    const double mb = static_cast<double>(std::filesystem::file_size(c.file, ec)) / 1e6;
    if (w < 0 || r < 0 || got != n) {
      std::printf("| %s | FAILED | | | | |\n", c.name);
      continue;
    }
    std::printf("| %s | %.1f | %.3f (%.3f) | %.1f | %.3f (%.3f) | %.1f |\n", c.name, mb, w, wcpu,
                n / w / 1e6, r, rcpu, n / r / 1e6);
    std::filesystem::remove(c.file, ec);
  }
  std::printf("\n");
  std::error_code ec;
  std::filesystem::remove_all(dir, ec);
  return 0;
}
