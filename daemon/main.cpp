// mapkeepd --config FILE: the mapkeep server (docs/protocol.md, deploy/).
#include "core/common/allocator.h"
#include "daemon/daemon_main.h"

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  return mapkeep::daemon::DaemonMain(argc, argv);
}
