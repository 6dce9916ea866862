#pragma once
// mapkeepd's main (daemon/main.cpp calls it): parses `--config FILE`, opens the store, starts
// the server (and the web page), prints "mapkeepd ready frontend=... events=..." and serves
// until SIGTERM/SIGINT. Returns the process exit code.
//
// `runner_override` (tests only: a job runner test double, tests/daemon/slow_runner.h) is asked
// first for the config's pipeline object; when it returns nullopt the production runners of
// MakeJobRunner are used.

#include <functional>
#include <nlohmann/json.hpp>
#include <optional>

#include "daemon/backend.h"
#include "daemon/runner.h"

namespace mapkeep::daemon {

using RunnerOverride = std::function<std::optional<Result<JobRunner>>(
    const nlohmann::json& pipeline, Backend* backend)>;

int DaemonMain(int argc, char** argv, const RunnerOverride& runner_override = {});

}  // namespace mapkeep::daemon
