#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>

#include "core/common/semantic.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim {
namespace {

TEST(Simulator, Smoke) {
  WorldParams wp;
  wp.seed = 7;
  auto world = GenerateWorld(wp);
  ASSERT_TRUE(world.ok()) << world.status().ToString();
  std::printf("objects %zu changes %zu\n", world->objects.size(), world->changes.size());
  SessionParams sp;
  sp.num_scans = 30;
  auto t0 = std::chrono::steady_clock::now();
  auto s = SimulateSession(*world, sp);
  auto t1 = std::chrono::steady_clock::now();
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  std::printf("points %zu in %.2f s\n", s->num_points(), std::chrono::duration<double>(t1 - t0).count());
  SurfaceParams surf;
  surf.spacing_m = 0.25;
  auto ss = StaticSurface(*world, 0, surf, {&*s});
  auto t2 = std::chrono::steady_clock::now();
  size_t obs = 0;
  for (auto o : ss.observable) obs += o;
  std::printf("surface %zu obs %zu in %.2f s\n", ss.cloud.size(), obs, std::chrono::duration<double>(t2 - t1).count());
}

}  // namespace
}  // namespace mapkeep::sim
