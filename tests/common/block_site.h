#pragma once
// The small simulated site of the region tests (issue 22): block world seed 5, epoch 0's
// 8-scan session as the prior map, epoch 1's session written as a session directory.

#include <cstdint>
#include <optional>
#include <string>

#include "core/common/cloud.h"
#include "core/sim/simulator.h"

namespace mapkeep::testing {

struct BlockSite {
  PointCloud prior;         // epoch 0's returns, world (= map) frame, without instance ids
  std::string session_dir;  // epoch 1's 8-scan session, on the same site
  float range_m = 0;        // the session's sensor range (pipeline::SessionSensorRangeM)
};

/// The block preset world of `seed` with `num_epochs` epochs. A failure is a test failure (and
/// nullopt).
std::optional<sim::World> MakeBlockWorld(uint64_t seed, int num_epochs = 2);

/// Simulates the site and writes the session to `dir`/session1. Failures are test failures.
BlockSite MakeBlockSite(const std::string& dir);

}  // namespace mapkeep::testing
