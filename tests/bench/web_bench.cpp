// web_bench: the web page's tiles on a large map (issue 24: "a 40 M-point map must stay
// responsive").
//
//   web_bench [--points 40000000] [--dir DIR] [--quick]   (--quick: 4 M points)
//
// A synthetic site: points uniformly spread over a square at ~40 points/m^2 (1 km a side for
// 40 M), z a smooth terrain + noise, change class co_existing, in 25 m store tiles, committed
// in bands (so the generator never holds the whole cloud). Then, as the page does:
//   overview     the first coarse tile of a version (builds its overview: one pass over the tiles)
//   coarse       a whole screen (12 tiles) at the fit-to-map level (from the overview when >= 0.5 m/px)
//   detail       12 tiles at 6 cm/pixel (level 8, 16 m tiles; reads only the store tiles under each)
//   cached       the same 12 detail tiles again (the LRU cache)
// Prints a markdown section on stdout. Wall and process CPU seconds (the machine is shared).

#include <time.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>

#include "core/common/allocator.h"
#include "daemon/http_tiles.h"
#include "storage/map_store.h"

namespace {

using namespace mapkeep;
namespace fs = std::filesystem;

double Now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
double Cpu() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1e-9;
}

constexpr double kTileM = 25.0;
constexpr double kDensity = 40.0;  // points per m^2

PointCloud MakeTile(int ix, int iy, size_t n) {
  std::mt19937 rng(static_cast<uint32_t>(ix * 73856093) ^ static_cast<uint32_t>(iy * 19349663));
  std::uniform_real_distribution<float> u(0.0f, static_cast<float>(kTileM) - 1e-3f);
  std::normal_distribution<float> noise(0.0f, 0.05f);
  PointCloud c;
  c.points.reserve(n);
  for (size_t i = 0; i < n; ++i) {
    const float x = static_cast<float>(ix * kTileM) + u(rng), y = static_cast<float>(iy * kTileM) + u(rng);
    c.points.emplace_back(x, y, 2.0f * std::sin(x * 0.01f) + 1.5f * std::cos(y * 0.013f) + noise(rng));
  }
  c.change.assign(n, static_cast<uint8_t>(ChangeClass::kCoExisting));
  return c;
}

struct Timing {
  double wall = 0, cpu = 0;
};

template <typename F>
Timing Time(F&& f) {
  const double w0 = Now(), c0 = Cpu();
  f();
  return {Now() - w0, Cpu() - c0};
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  uint64_t points = 40'000'000;
  std::string dir;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) points = 4'000'000;
    else if (!std::strcmp(argv[i], "--points") && i + 1 < argc) points = std::stoull(argv[++i]);
    else if (!std::strcmp(argv[i], "--dir") && i + 1 < argc) dir = argv[++i];
  }
  const bool own_dir = dir.empty();
  if (own_dir) dir = (fs::temp_directory_path() / ("web_bench_" + std::to_string(getpid()))).string();
  fs::remove_all(dir);
  auto store = storage::MapStore::Open(dir);
  if (!store.ok()) {
    std::fprintf(stderr, "web_bench: %s\n", store.status().ToString().c_str());
    return 1;
  }
  auto& s = **store;
  const double side = std::sqrt(static_cast<double>(points) / kDensity);
  const int n_tiles = std::max(1, static_cast<int>(std::ceil(side / kTileM)));
  const size_t per_tile = static_cast<size_t>(static_cast<double>(points) / (n_tiles * n_tiles));
  if (!s.CreateMap("site", kTileM).ok()) return 1;
  uint32_t head = 0;
  const Timing import = Time([&] {
    for (int band = 0; band < n_tiles; band += 4) {  // 4 tile rows per commit
      storage::VersionUpdate up;
      up.meta.author = "web_bench";
      up.meta.message = "band " + std::to_string(band);
      for (int ix = 0; ix < n_tiles; ++ix)
        for (int iy = band; iy < std::min(n_tiles, band + 4); ++iy) up.tiles[{ix, iy}] = MakeTile(ix, iy, per_tile);
      auto c = s.CommitVersion("site", head, up);
      if (!c.ok()) {
        std::fprintf(stderr, "web_bench: commit: %s\n", c.status().ToString().c_str());
        std::exit(1);
      }
      head = c->version;
    }
  });
  const uint64_t total = static_cast<uint64_t>(per_tile) * n_tiles * n_tiles;
  daemon::TileRenderer tiles(&s, uint64_t{64} << 20);
  // The level the page opens at: the whole map on a ~1000 px wide view.
  const double mpp = side / 1000.0;
  const int fit_z = std::clamp(static_cast<int>(std::ceil(12 - std::log2(mpp * daemon::kTilePx))), 0, daemon::kMaxTileLevel);
  const double fit_side = daemon::TileSideM(fit_z);
  auto tile = [&](int z, int64_t x, int64_t y) {
    auto t = tiles.Tile({"site", head, z, x, y, daemon::TileColor::kChange, 0});
    if (!t.ok()) {
      std::fprintf(stderr, "web_bench: tile: %s\n", t.status().ToString().c_str());
      std::exit(1);
    }
  };
  const Timing overview = Time([&] { tile(fit_z, 0, 0); });
  const Timing coarse = Time([&] {
    for (int64_t x = 0; x < 4; ++x)
      for (int64_t y = 0; y < 3; ++y)
        if (x || y) tile(fit_z, x, y);
  });
  const int64_t cx = static_cast<int64_t>(side / 2 / daemon::TileSideM(8));
  auto detail_screen = [&] {
    for (int64_t x = 0; x < 4; ++x)
      for (int64_t y = 0; y < 3; ++y) tile(8, cx + x, cx + y);
  };
  const Timing detail = Time(detail_screen);
  const Timing cached = Time(detail_screen);
  std::printf("## Web page tiles (web_bench)\n\n");
  std::printf("Synthetic site: %.2f M points over %.0f m x %.0f m (%d x %d store tiles of %.0f m, %zu points each), "
              "one map version of %u commits (import %.1f s wall).\n\n",
              static_cast<double>(total) / 1e6, side, side, n_tiles, n_tiles, kTileM, per_tile, head, import.wall);
  std::printf("| step | what | wall s | CPU s |\n|---|---|---|---|\n");
  std::printf("| overview | first tile of the version at the fit level %d (%.0f m tiles): builds the overview | %.2f | %.2f |\n",
              fit_z, fit_side, overview.wall, overview.cpu);
  std::printf("| coarse | 11 more tiles at level %d (%s) | %.2f | %.2f |\n", fit_z,
              fit_side / daemon::kTilePx >= daemon::kOverviewCellM ? "drawn from the overview" : "read from the store tiles under each",
              coarse.wall, coarse.cpu);
  std::printf("| detail | 12 tiles at level 8 (16 m tiles, 6.25 cm/px), cold | %.2f | %.2f |\n", detail.wall, detail.cpu);
  std::printf("| cached | the same 12 tiles again | %.4f | %.4f |\n\n", cached.wall, cached.cpu);
  const auto st = tiles.stats();
  std::printf("Tiles rendered %llu, cache hits %llu, overviews built %llu.\n\n", static_cast<unsigned long long>(st.rendered),
              static_cast<unsigned long long>(st.cache_hits), static_cast<unsigned long long>(st.overviews));
  store->reset();
  if (own_dir) fs::remove_all(dir);
  return 0;
}
