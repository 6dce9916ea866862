#include "tests/common/block_site.h"

#include <gtest/gtest.h>

#include "core/pipeline/process.h"
#include "core/pipeline/region.h"
#include "core/sim/simulator.h"

namespace mapkeep::testing {

std::optional<sim::World> MakeBlockWorld(uint64_t seed, int num_epochs) {
  sim::WorldParams wp;
  wp.preset = sim::SitePreset::kBlock;
  wp.seed = seed;
  wp.num_epochs = num_epochs;
  auto w = sim::GenerateWorld(wp);
  EXPECT_TRUE(w.ok()) << w.status().ToString();
  if (!w.ok()) return std::nullopt;
  return std::move(w).value();
}

BlockSite MakeBlockSite(const std::string& dir) {
  BlockSite site;
  const std::optional<sim::World> w = MakeBlockWorld(5);
  if (!w) return site;
  sim::SessionParams sp;
  sp.num_scans = 8;
  sp.epoch = 0;
  sp.seed = 11;
  auto s0 = sim::SimulateSession(*w, sp);
  EXPECT_TRUE(s0.ok()) << s0.status().ToString();
  if (!s0.ok()) return site;
  site.prior = sim::SessionCloudMap(*s0);
  site.prior.RemoveFields(static_cast<FieldMask>(Field::kInstance));
  sp.epoch = 1;
  sp.seed = 12;
  auto s1 = sim::SimulateSession(*w, sp);
  EXPECT_TRUE(s1.ok()) << s1.status().ToString();
  if (!s1.ok()) return site;
  site.session_dir = dir + "/session1";
  sim::WriteParams wr;
  wr.write_static_map = false;
  wr.write_changed_surfaces = false;
  EXPECT_TRUE(sim::WriteSimulatedSession(site.session_dir, *w, *s1, wr).ok());
  auto in = pipeline::LoadMapInput(site.session_dir);
  EXPECT_TRUE(in.ok()) << in.status().ToString();
  if (in.ok()) site.range_m = pipeline::SessionSensorRangeM(*in);
  return site;
}

}  // namespace mapkeep::testing
