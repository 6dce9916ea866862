// OpenMapService: local store (--store DIR) or remote server (--server URL).

#include "client/map_service.h"

namespace mapkeep::cli {

Result<std::unique_ptr<MapService>> OpenMapService(const Globals& g) {
  if (!g.store.empty() && !g.server.empty()) {
    return Status::InvalidArgument("give either --store DIR or --server URL, not both");
  }
  if (!g.store.empty()) return OpenLocalMapService(g.store, g.postgres);
  if (!g.server.empty()) return OpenRemoteMapService(g);
  return Status::InvalidArgument(
      "no map store: give --store DIR (local) or --server tcp://HOST:PORT (remote), or set "
      "MAPKEEP_STORE / MAPKEEP_SERVER");
}

}  // namespace mapkeep::cli
