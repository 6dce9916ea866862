#pragma once
// A job runner test double (not in mapkeepd): the as_is runner's ingest and commit, with the
// middle stages (align ... update) each taking `stage_ms` of simulated work and reporting
// progress, so that tests can kill, cancel or restart mapkeepd while a job is in the middle of
// its stages. It honours the runner contract of daemon/runner.h (cancellation at stage
// boundaries, one version per job).

#include <nlohmann/json.hpp>
#include <optional>

#include "daemon/backend.h"
#include "daemon/runner.h"

namespace mapkeep::daemon::testutil {

JobRunner MakeSlowRunner(int stage_ms);

/// For DaemonMain (tests/daemon/mapkeepd_testnode.cpp): {"runner": "slow", "stage_ms": N} ->
/// MakeSlowRunner(N); any other pipeline object -> nullopt (mapkeepd's own runners).
std::optional<Result<JobRunner>> SlowRunnerOverride(const nlohmann::json& pipeline,
                                                    Backend* backend);

}  // namespace mapkeep::daemon::testutil
