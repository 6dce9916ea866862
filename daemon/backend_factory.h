#pragma once
// Chooses the Backend from the config: "store" (storage::MapStore, when this build has it),
// "dir" (DirBackend), "auto" (store when available, else dir, with a warning).

#include <memory>

#include <spdlog/logger.h>

#include "daemon/backend.h"
#include "daemon/config.h"

namespace mapkeep::daemon {

Result<std::unique_ptr<Backend>> OpenBackend(const ServerConfig& config, const std::shared_ptr<spdlog::logger>& log);
/// True when this build links the map store (StoreBackend).
bool HaveStoreBackend();
/// StoreBackend over storage::MapStore (store_backend.cpp); Unsupported when not built.
Result<std::unique_ptr<Backend>> OpenStoreBackend(const std::string& dir, const nlohmann::json& pipeline);

}  // namespace mapkeep::daemon
