#pragma once
// The small simulated site of the region tests (issue 22): block world seed 5, epoch 0's
// 8-scan session as the prior map, epoch 1's session written as a session directory.

#include <string>

#include "core/common/cloud.h"

namespace mapkeep::testing {

struct BlockSite {
  PointCloud prior;         // epoch 0's returns, world (= map) frame, without instance ids
  std::string session_dir;  // epoch 1's 8-scan session, on the same site
  float range_m = 0;        // the session's sensor range (pipeline::SessionSensorRangeM)
};

/// Simulates the site and writes the session to `dir`/session1. Failures are test failures.
BlockSite MakeBlockSite(const std::string& dir);

}  // namespace mapkeep::testing
