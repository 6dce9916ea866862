// mapkeepd with the tests' job runner double (pipeline {"runner": "slow", "stage_ms": N},
// tests/daemon/slow_runner.h) besides its own runners: the binary the kill -9, multi-node and
// soak tests start. Everything else is mapkeepd's DaemonMain.
#include "daemon/daemon_main.h"
#include "tests/daemon/slow_runner.h"

int main(int argc, char** argv) {
  return mapkeep::daemon::DaemonMain(argc, argv, mapkeep::daemon::testutil::SlowRunnerOverride);
}
