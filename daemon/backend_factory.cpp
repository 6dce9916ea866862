#include "daemon/backend_factory.h"

#include "daemon/dir_backend.h"

namespace mapkeep::daemon {

#ifndef MAPKEEP_DAEMON_HAVE_STORE
bool HaveStoreBackend() { return false; }
storage::MapStore* StoreOf(Backend*) { return nullptr; }
Result<std::unique_ptr<Backend>> OpenStoreBackend(const std::string&, const nlohmann::json&) {
  return Status::Unsupported("this mapkeepd was built without the map store (storage/)");
}
Result<std::unique_ptr<Backend>> OpenPostgresBackend(const ServerConfig&) {
  return Status::Unsupported("this mapkeepd was built without the map store (storage/)");
}
#endif
#ifndef MAPKEEP_DAEMON_HAVE_PIPELINE
bool HavePipelineRunner() { return false; }
Result<JobRunner> MakePipelineRunner(const nlohmann::json&, Backend*) {
  return Status::Unsupported("this mapkeepd was built without core/pipeline: use pipeline.runner as_is or synthetic");
}
#else
Result<JobRunner> MakePipelineRunner(const nlohmann::json& pipeline, Backend* backend);  // store_backend.cpp
#endif

Result<JobRunner> MakeJobRunner(const nlohmann::json& pipeline, Backend* backend) {
  std::string name = "auto";
  if (pipeline.contains("runner") && pipeline["runner"].is_string()) name = pipeline["runner"].get<std::string>();
  if (name == "pipeline") return MakePipelineRunner(pipeline, backend);
  if (name == "auto") {
    if (HavePipelineRunner()) {
      auto r = MakePipelineRunner(pipeline, backend);
      if (r.ok()) return r;
    }
    nlohmann::json p = pipeline;
    p["runner"] = "as_is";
    return MakeRunner(p);
  }
  return MakeRunner(pipeline);
}

Result<std::unique_ptr<Backend>> OpenBackend(const ServerConfig& config, const std::shared_ptr<spdlog::logger>& log) {
  std::string kind = config.backend;
  if (kind == "auto") {
    kind = HaveStoreBackend() ? "store" : "dir";
    if (kind == "dir") log->warn("map store not built in: using the file backend (jobs and versions without point data)");
  }
  if (kind == "store") return OpenStoreBackend(config.store, config.pipeline);
  if (kind == "postgres") return OpenPostgresBackend(config);
  MAPKEEP_ASSIGN_OR_RETURN(auto b, DirBackend::Open(config.store));
  return std::unique_ptr<Backend>(std::move(b));
}

}  // namespace mapkeep::daemon
