// Placeholder until the daemon engineer's client/remote_service.cpp replaces this file.

#include "client/map_service.h"

namespace mapkeep::cli {

Result<std::unique_ptr<MapService>> OpenRemoteMapService(const Globals& g) {
  (void)g;
  return Status::Unsupported("remote commands need mapkeepd support");
}

}  // namespace mapkeep::cli
