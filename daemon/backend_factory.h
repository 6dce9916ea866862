#pragma once
// Chooses the Backend from the config: "store" or "auto" (storage::MapStore in the store
// directory, SQLite), "postgres" (storage::MapStore on PostgreSQL + a shared directory: several
// nodes).

#include <memory>

#include <spdlog/logger.h>

#include "daemon/backend.h"
#include "daemon/config.h"
#include "daemon/runner.h"

namespace mapkeep::storage {
class MapStore;
}

namespace mapkeep::daemon {

Result<std::unique_ptr<Backend>> OpenBackend(const ServerConfig& config, const std::shared_ptr<spdlog::logger>& log);
/// StoreBackend over storage::MapStore (store_backend.cpp).
Result<std::unique_ptr<Backend>> OpenStoreBackend(const std::string& dir, const nlohmann::json& pipeline);

/// StoreBackend over PostgreSQL + the shared directory config.blobs (several nodes); this node's
/// uploads and scratch in config.store.
Result<std::unique_ptr<Backend>> OpenPostgresBackend(const ServerConfig& config);

/// The map store under a StoreBackend (the web page renders its tiles from it); nullptr for
/// other Backend implementations (test doubles). Not owned.
storage::MapStore* StoreOf(Backend* backend);

/// True when this build has core/pipeline (and the store): runner "pipeline" is available.
bool HavePipelineRunner();
/// The job runner of the config's pipeline object: "pipeline" (core/pipeline against the map
/// store's head: ingest, align, session map, persistence, change, update, commit; head moved
/// -> change/update redone on the new head), "auto" (pipeline when available, else as_is),
/// or the ones of MakeRunner (as_is). `backend` must outlive the runner.
Result<JobRunner> MakeJobRunner(const nlohmann::json& pipeline, Backend* backend);

}  // namespace mapkeep::daemon
