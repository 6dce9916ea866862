// storage_bench: the map store at scale (issue 4).
//
//   storage_bench [--points 20000000] [--tile 25] [--dir DIR] [--quick]
//
// A synthetic site: points uniformly spread over a square (~500 m a side for 20M points,
// density ~80 points/m^2 like a voxelised LiDAR map), z a smooth terrain + 1 cm noise, with
// intensity and label fields. Measures:
//   import      first version (all tiles written)
//   commit 5%   a version replacing 5% of the tiles (bytes written = only those tiles)
//   export      whole version: decode (ReadVersion) and decode + write binary PLY, points/s
//   region      ReadVersion of a 50 m x 50 m square, ms (mean of 20 random squares)
//   size        store size after 10 versions (each 5% of tiles changed) vs 10 full copies
// Prints a markdown section on stdout.
//
//   storage_bench --region-maps SESSION_DIR OUT_DIR [--copies 16] [--tile 25]
//
// Inputs of the region-scoped job sweep (issue 22, BENCHMARK.md "Region-scoped jobs"): the
// simulated session SESSION_DIR accumulated in the site (world) frame with its true poses
// (gt/T_map_session.txt, gt/poses_true.txt) as OUT_DIR/map_1x.ply, and the same map tiled
// into a square grid of `copies` copies (copy (0,0) = the original, the others shifted by a
// pitch of the map's extent + twice the session's longest return, rounded up to whole tiles) as
// OUT_DIR/map_<copies>x.ply. A session of the same site with an initial guess (site frame)
// then touches copy (0,0) only. Prints the points and the pitch.

#include <sys/stat.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>

#include "core/common/allocator.h"
#include "core/common/transform.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "storage/map_store.h"

namespace {

using namespace mapkeep;
using namespace mapkeep::storage;
namespace fs = std::filesystem;

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
// Process CPU seconds (all threads): the machine is shared, so wall time alone misleads.
double Cpu() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

uint64_t DirBytes(const std::string& dir) {
  uint64_t total = 0;
  for (auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) total += e.file_size();
  }
  return total;
}

float Terrain(float x, float y) { return 2.0f * std::sin(x * 0.01f) + 1.5f * std::cos(y * 0.013f); }

// Points of one tile, seeded by (tile, generation).
PointCloud MakeTile(TileKey k, double tile, size_t n, uint32_t gen) {
  std::mt19937 rng(static_cast<uint32_t>(k.ix * 73856093) ^ static_cast<uint32_t>(k.iy * 19349663) ^
                   (gen * 83492791u));
  std::uniform_real_distribution<float> u(0.0f, static_cast<float>(tile) - 1e-3f);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  PointCloud c(n);
  c.AddFields(Field::kIntensity | Field::kLabel);
  const float ox = static_cast<float>(k.ix * tile), oy = static_cast<float>(k.iy * tile);
  for (size_t i = 0; i < n; ++i) {
    const float x = ox + u(rng), y = oy + u(rng);
    // A few storeys of "walls" every 10 m make it less of a plane.
    const bool wall = (rng() % 5) == 0;
    const float z = Terrain(x, y) + (wall ? u(rng) * 0.4f : 0.0f) + noise(rng);
    c.points[i] = Eigen::Vector3f(x, y, z);
    c.intensity[i] = std::round(u(rng) * 10.0f) / 255.0f;
    c.label[i] = wall ? 50 : 40;
  }
  return c;
}

// storage_bench --region-maps (see the header).
int MakeRegionMaps(const std::string& session_dir, const std::string& out_dir, int copies, double tile) {
  auto fail = [](const Status& st) {
    std::fprintf(stderr, "storage_bench --region-maps: %s\n", st.ToString().c_str());
    return 1;
  };
  const int side = static_cast<int>(std::lround(std::sqrt(static_cast<double>(copies))));
  if (copies < 1 || side * side != copies) return fail(Status::InvalidArgument("--copies must be a square (1, 4, 16, ...)"));
  auto session = io::OpenSession(session_dir);
  if (!session.ok()) return fail(session.status());
  auto T_map_session = io::ReadKittiPoses(session_dir + "/gt/T_map_session.txt");
  if (!T_map_session.ok()) return fail(T_map_session.status());
  auto poses = io::ReadKittiPoses(session_dir + "/gt/poses_true.txt");
  if (!poses.ok()) return fail(poses.status());
  if (T_map_session->size() != 1 || poses->size() != session->num_scans())
    return fail(Status::InvalidArgument(session_dir + "/gt: one T_map_session and one true pose per scan expected"));
  PointCloud map;
  double range_m = 0;
  for (size_t i = 0; i < session->num_scans(); ++i) {
    auto scan = io::LoadScan(*session, i);
    if (!scan.ok()) return fail(scan.status());
    for (const auto& p : scan->points) range_m = std::max(range_m, static_cast<double>(p.norm()));
    const Isometry3d T = (*T_map_session)[0] * (*poses)[i];
    for (auto& p : scan->points) p = (T * p.cast<double>()).cast<float>();
    map.Append(*scan);
  }
  fs::create_directories(out_dir);
  if (Status st = io::WritePly(out_dir + "/map_1x.ply", map); !st.ok()) return fail(st);
  const Eigen::AlignedBox3f b = map.Bounds();
  const double extent = std::max(b.sizes().x(), b.sizes().y());
  const double pitch = std::ceil((extent + 2 * range_m) / tile) * tile;
  PointCloud all;
  for (int i = 0; i < side; ++i)
    for (int j = 0; j < side; ++j) {
      PointCloud c = map;
      const Eigen::Vector3f shift(static_cast<float>(i * pitch), static_cast<float>(j * pitch), 0.f);
      for (auto& p : c.points) p += shift;
      all.Append(c);
    }
  const std::string name = out_dir + "/map_" + std::to_string(copies) + "x.ply";
  if (Status st = io::WritePly(name, all); !st.ok()) return fail(st);
  std::printf("map_1x.ply: %zu points, extent %.1f m, longest return %.1f m; %s: %zu points, %dx%d copies, pitch %.0f m\n",
              map.size(), extent, range_m, name.c_str(), all.size(), side, side, pitch);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  if (argc >= 4 && !std::strcmp(argv[1], "--region-maps")) {
    int copies = 16;
    double tile = 25.0;
    for (int i = 4; i + 1 < argc; i += 2) {
      if (!std::strcmp(argv[i], "--copies")) copies = std::atoi(argv[i + 1]);
      else if (!std::strcmp(argv[i], "--tile")) tile = std::stod(argv[i + 1]);
    }
    return MakeRegionMaps(argv[2], argv[3], copies, tile);
  }
  size_t points = 20'000'000;
  double tile = 25.0;
  std::string dir = (fs::temp_directory_path() / "mapkeep_storage_bench").string();
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) points = 2'000'000;
    else if (!std::strcmp(argv[i], "--points") && i + 1 < argc) points = std::stoull(argv[++i]);
    else if (!std::strcmp(argv[i], "--tile") && i + 1 < argc) tile = std::stod(argv[++i]);
    else if (!std::strcmp(argv[i], "--dir") && i + 1 < argc) dir = argv[++i];
  }
  fs::remove_all(dir);
  const double density = 80.0;  // points per m^2
  const int grid = std::max(1, static_cast<int>(std::round(std::sqrt(points / density) / tile)));
  const size_t per_tile = points / static_cast<size_t>(grid * grid);
  const size_t tiles = static_cast<size_t>(grid) * grid;
  const size_t total = per_tile * tiles;

  auto opened = MapStore::Open(dir);
  if (!opened.ok()) {
    std::fprintf(stderr, "%s\n", opened.status().ToString().c_str());
    return 1;
  }
  auto& store = *opened;
  if (!store->CreateMap("bench", tile).ok()) return 1;

  // ---- import (version 1) ----
  VersionUpdate v1;
  for (int x = 0; x < grid; ++x) {
    for (int y = 0; y < grid; ++y) v1.tiles[{x, y}] = MakeTile({x, y}, tile, per_tile, 0);
  }
  double t0 = Now(), c0 = Cpu();
  auto r1 = store->CommitVersion("bench", 0, v1);
  const double t_import = Now() - t0, c_import = Cpu() - c0;
  if (!r1.ok()) {
    std::fprintf(stderr, "%s\n", r1.status().ToString().c_str());
    return 1;
  }
  v1.tiles.clear();
  const uint64_t v1_bytes = DirBytes(dir + "/blobs");
  const uint64_t raw_bytes = total * (12 + 4 + 2);

  // ---- commits changing 5% of the tiles (versions 2..10) ----
  std::mt19937 rng(42);
  const size_t changed = std::max<size_t>(1, tiles / 20);
  double t_commit_first = 0;
  uint64_t bytes_first = 0, tiles_first = 0;
  double t_commit_sum = 0, c_commit_sum = 0, c_commit_first = 0;
  for (uint32_t v = 2; v <= 10; ++v) {
    VersionUpdate u;
    while (u.tiles.size() < changed) {
      const TileKey k{static_cast<int32_t>(rng() % grid), static_cast<int32_t>(rng() % grid)};
      if (!u.tiles.count(k)) u.tiles[k] = MakeTile(k, tile, per_tile, v);
    }
    t0 = Now();
    c0 = Cpu();
    auto r = store->CommitVersion("bench", v - 1, u);
    const double dt = Now() - t0, dc = Cpu() - c0;
    if (!r.ok()) {
      std::fprintf(stderr, "%s\n", r.status().ToString().c_str());
      return 1;
    }
    t_commit_sum += dt;
    c_commit_sum += dc;
    if (v == 2) {
      t_commit_first = dt;
      c_commit_first = dc;
      bytes_first = r->bytes_written;
      tiles_first = r->tiles_changed;
    }
  }
  const uint64_t store_bytes = DirBytes(dir);

  // ---- export ----
  t0 = Now();
  c0 = Cpu();
  auto whole = store->ReadVersion("bench", 10);
  const double t_read = Now() - t0, c_read = Cpu() - c0;
  if (!whole.ok()) return 1;
  const std::string ply = dir + "/../mapkeep_storage_bench_export.ply";
  t0 = Now();
  c0 = Cpu();
  if (!io::WriteCloud(ply, *whole).ok()) return 1;
  const double t_write = Now() - t0, c_write = Cpu() - c0;
  const uint64_t ply_bytes = fs::file_size(ply);
  fs::remove(ply);
  const size_t whole_n = whole->size();
  *whole = PointCloud();

  // ---- region reads ----
  const double side = grid * tile;
  double t_region = 0, c_region = 0;
  size_t region_points = 0;
  const int kRegions = 20;
  for (int i = 0; i < kRegions; ++i) {
    std::uniform_real_distribution<double> u(0.0, std::max(0.0, side - 50.0));
    const double x = u(rng), y = u(rng);
    t0 = Now();
    c0 = Cpu();
    auto part = store->ReadVersion("bench", 10, BBox2d{x, y, x + 50, y + 50});
    t_region += Now() - t0;
    c_region += Cpu() - c0;
    if (!part.ok()) return 1;
    region_points += part->size();
  }

  auto fsck = store->Fsck(false);
  std::printf("## Map store (storage_bench)\n\n");
  std::printf("Synthetic site %.0f m x %.0f m, %zu tiles of %.0f m, %zu points (%zu per tile), "
              "fields xyz + intensity + label; zstd level 3 on byte-shuffled float32 deltas.\n\n",
              side, side, tiles, tile, total, per_tile);
  std::printf("| measure | value | wall | CPU (all threads) |\n|---|---|---|---|\n");
  std::printf("| import v1 (all %zu tiles) | %.1f MB of blobs (%.2f bytes/point; raw %.1f MB) | %.2f s | %.2f s |\n",
              tiles, v1_bytes / 1e6, double(v1_bytes) / total, raw_bytes / 1e6, t_import, c_import);
  std::printf("| commit changing 5%% of tiles (%llu tiles) | %.1f MB written (%.1f%% of v1) | %.3f s | %.3f s |\n",
              static_cast<unsigned long long>(tiles_first), bytes_first / 1e6,
              100.0 * bytes_first / v1_bytes, t_commit_first, c_commit_first);
  std::printf("| mean of 9 such commits | | %.3f s | %.3f s |\n", t_commit_sum / 9, c_commit_sum / 9);
  std::printf("| export whole version: decode (ReadVersion) | %zu points: %.1f M points/s wall, %.1f M points/CPU-s | %.2f s | %.2f s |\n",
              whole_n, whole_n / t_read / 1e6, whole_n / c_read / 1e6, t_read, c_read);
  std::printf("| export whole version: decode + write binary PLY (%.0f MB) | %.1f M points/s wall | %.2f s | %.2f s |\n",
              ply_bytes / 1e6, whole_n / (t_read + t_write) / 1e6, t_read + t_write, c_read + c_write);
  std::printf("| region read 50 m x 50 m (mean of %d) | %.0f points each | %.1f ms | %.1f ms |\n",
              kRegions, double(region_points) / kRegions, 1e3 * t_region / kRegions,
              1e3 * c_region / kRegions);
  std::printf("| store after 10 versions | %.1f MB = %.3f x one full copy = %.3f of 10 full copies | | |\n",
              store_bytes / 1e6, double(store_bytes) / v1_bytes,
              double(store_bytes) / (10.0 * v1_bytes));
  std::printf("| fsck (headers) | %s, %llu blobs | | |\n", fsck.ok() && fsck->ok() ? "clean" : "PROBLEMS",
              fsck.ok() ? static_cast<unsigned long long>(fsck->blobs_checked) : 0ull);
  std::printf("\nRecipe: `cmake -B build -DMAPKEEP_BUILD_BENCH=ON && cmake --build build --target "
              "storage_bench && build/tests/bench/storage_bench` (store under $TMPDIR).\n");
  store.reset();
  fs::remove_all(dir);
  return 0;
}
