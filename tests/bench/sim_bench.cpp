// sim_bench [--quick]: how fast core/sim makes worlds, sessions and ground truth. Prints a
// markdown section. Wall and process CPU seconds are both given (the machine may be shared).
//
// Recipe: cmake -S . -B build-bench -G Ninja -DCMAKE_BUILD_TYPE=Release -DMAPKEEP_BUILD_BENCH=ON
//         cmake --build build-bench --target sim_bench && build-bench/tests/bench/sim_bench
//
// Cases: a block epoch (30 scans, 32 beams, 0.4 deg: the tests' and demo's size), a campus epoch
// (160 scans at 4 m: one loop of the 640 m ring, 32 beams), the 64-beam block, 1 vs 2 threads,
// and the grid ray caster against brute force over every primitive (same rays, same scene).

#include <time.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <functional>
#include <string>

#include "core/common/allocator.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace {

using namespace mapkeep;

double Cpu() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}
double Wall() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

struct Timing {
  double wall = 0, cpu = 0;
};
Timing Time(const std::function<void()>& fn) {
  const double w0 = Wall(), c0 = Cpu();
  fn();
  return {Wall() - w0, Cpu() - c0};
}

void Row(const char* what, const std::string& size, Timing t, const std::string& rate) {
  std::printf("| %s | %s | %.2f | %.2f | %s |\n", what, size.c_str(), t.wall, t.cpu, rate.c_str());
}

std::string Millions(double n, const char* unit) {
  char b[64];
  std::snprintf(b, sizeof b, "%.2f M %s", n / 1e6, unit);
  return b;
}

void Epoch(const char* name, sim::SitePreset preset, int scans, double spacing_m, int beams,
           double surface_spacing_m, bool write) {
  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = 1;
  wp.num_epochs = 2;
  sim::World world;
  const Timing tg = Time([&] { world = sim::GenerateWorld(wp).value(); });
  Row((std::string(name) + ": world").c_str(), std::to_string(world.objects.size()) + " objects", tg, "");
  sim::SessionParams sp;
  sp.epoch = 1;
  sp.num_scans = scans;
  sp.scan_spacing_m = spacing_m;
  sim::LidarParams lp;
  lp.beams = beams;
  sim::SimSession s;
  const Timing ts = Time([&] { s = sim::SimulateSession(world, sp, lp).value(); });
  const double rays = static_cast<double>(scans) * beams * lp.Columns();
  char size[128];
  std::snprintf(size, sizeof size, "%d scans x %d beams x %d cols, %.2f M points", scans, beams,
                lp.Columns(), s.num_points() / 1e6);
  Row((std::string(name) + ": scans").c_str(), size, ts, Millions(rays / ts.wall, "rays/s"));
  sim::SurfaceParams surf;
  surf.spacing_m = surface_spacing_m;
  sim::SurfaceSamples ss;
  const Timing tss = Time([&] { ss = sim::StaticSurface(world, 1, surf); });
  std::snprintf(size, sizeof size, "%.2f M samples at %.2f m", ss.cloud.size() / 1e6, surface_spacing_m);
  Row((std::string(name) + ": static surface").c_str(), size, tss, "");
  const Timing tob = Time([&] { ss = sim::StaticSurface(world, 1, surf, {&s}); });
  size_t obs = 0;
  for (uint8_t v : ss.observable) obs += v;
  std::snprintf(size, sizeof size, "%.2f M samples, %.1f %% observable, %d positions",
                ss.cloud.size() / 1e6, 100.0 * obs / std::max<size_t>(1, ss.cloud.size()),
                surf.max_positions);
  Row((std::string(name) + ": surface + observability").c_str(), size, tob, "");
  sim::SurfaceChange ch;
  const Timing tch = Time([&] { ch = sim::ChangedSurface(world, 0, 1, surf); });
  std::snprintf(size, sizeof size, "%zu removed, %zu added samples", ch.removed.size(), ch.added.size());
  Row((std::string(name) + ": changed surfaces").c_str(), size, tch, "");
  if (write) {
    const auto dir = std::filesystem::temp_directory_path() / "mapkeep-sim-bench";
    std::filesystem::remove_all(dir);
    sim::WriteParams wrp;
    wrp.surface = surf;
    const Timing tw = Time([&] {
      const Status st = sim::WriteSimulatedSession(dir.string(), world, s, wrp);
      if (!st.ok()) std::fprintf(stderr, "write: %s\n", st.ToString().c_str());
    });
    Row((std::string(name) + ": write session + gt/ (all of the above)").c_str(), dir.string(), tw, "");
    std::filesystem::remove_all(dir);
  }
}

void Threads() {
  sim::WorldParams wp;
  const sim::World world = sim::GenerateWorld(wp).value();
  sim::SessionParams sp;
  sp.num_scans = 30;
  Timing t[2];
  size_t points[2];
  for (int k = 0; k < 2; ++k) {
    sp.num_threads = k + 1;
    sim::SimSession s;
    t[k] = Time([&] { s = sim::SimulateSession(world, sp).value(); });
    points[k] = s.num_points();
  }
  Row("block scans, 1 thread", std::to_string(points[0]) + " points", t[0], "");
  char r[64];
  std::snprintf(r, sizeof r, "speed-up %.2fx (same points: %s)", t[0].wall / t[1].wall,
                points[0] == points[1] ? "yes" : "NO");
  Row("block scans, 2 threads", std::to_string(points[1]) + " points", t[1], r);
}

void GridVsBrute() {
  sim::WorldParams wp;
  const sim::World world = sim::GenerateWorld(wp).value();
  const sim::EpochScene scene(world, 0);
  const auto& prims = sim::internal::SceneAccess::Prims(scene);
  // Rays from the route, all directions within +-15 deg of the horizon.
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> rays;
  for (int i = 0; i < 20000; ++i) {
    const uint64_t h = sim::internal::Hash(99, i);
    const double s = sim::internal::ToUnit(sim::internal::Hash(h, 1)) * 100.0;
    const Eigen::Vector2d p = world.route_xy_m[0] +
                              (world.route_xy_m[1] - world.route_xy_m[0]).normalized() * s * 0.3;
    const double az = 2 * M_PI * sim::internal::ToUnit(sim::internal::Hash(h, 2));
    const double el = (sim::internal::ToUnit(sim::internal::Hash(h, 3)) - 0.5) * 30.0 * M_PI / 180;
    rays.push_back({Eigen::Vector3d(p.x(), p.y(), world.GroundHeight(p.x(), p.y()) + 1.8),
                    Eigen::Vector3d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el))});
  }
  std::vector<double> grid_t(rays.size()), brute_t(rays.size());
  const std::vector<sim::internal::WorldPrim> none;
  const Timing tg = Time([&] {
    for (size_t i = 0; i < rays.size(); ++i) {
      const auto h = scene.Cast(rays[i].first, rays[i].second, 80.0);
      grid_t[i] = h && h->instance ? h->range_m : -1.0;
    }
  });
  const Timing tb = Time([&] {
    for (size_t i = 0; i < rays.size(); ++i) {
      double t = 80.0;
      Eigen::Vector3d n;
      bool hit = false;
      for (const auto& p : prims) hit |= sim::internal::IntersectPrim(p, rays[i].first, rays[i].second, 1e-9, t, n);
      brute_t[i] = hit ? t : -1.0;
    }
  });
  // Agreement: where the grid reports an object hit, brute force over the objects must find the
  // same range (brute force ignores the ground, so it may report hits the ground hides).
  size_t agree = 0, object_hits = 0;
  for (size_t i = 0; i < rays.size(); ++i) {
    if (grid_t[i] < 0) continue;
    ++object_hits;
    agree += std::abs(grid_t[i] - brute_t[i]) < 1e-9;
  }
  char size[96], rate[96];
  std::snprintf(size, sizeof size, "%zu rays, %zu primitives", rays.size(), prims.size());
  std::snprintf(rate, sizeof rate, "%s", Millions(rays.size() / tg.wall, "rays/s").c_str());
  Row("grid caster (objects + ground), 1 thread", size, tg, rate);
  std::snprintf(rate, sizeof rate, "grid is %.1fx faster; object hits agree %zu/%zu",
                tb.wall / tg.wall, agree, object_hits);
  Row("brute force over all primitives (no ground), 1 thread", size, tb, rate);
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  bool quick = false;
  for (int i = 1; i < argc; ++i)
    if (std::strcmp(argv[i], "--quick") == 0) quick = true;
  std::printf("## Simulator (core/sim)\n\n");
  std::printf("| case | size | wall s | cpu s | rate / note |\n|---|---|---|---|---|\n");
  Epoch("block epoch", sim::SitePreset::kBlock, 30, 2.0, 32, 0.1, true);
  if (!quick) Epoch("block epoch, 64 beams", sim::SitePreset::kBlock, 30, 2.0, 64, 0.1, false);
  Threads();
  GridVsBrute();
  if (!quick) Epoch("campus epoch", sim::SitePreset::kCampus, 160, 4.0, 32, 0.2, true);
  std::printf("\n");
  return 0;
}
