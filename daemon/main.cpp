// mapkeepd --config FILE: the mapkeep server (docs/protocol.md, deploy/).
#include "daemon/daemon_main.h"

int main(int argc, char** argv) { return mapkeep::daemon::DaemonMain(argc, argv); }
