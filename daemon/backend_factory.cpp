#include "daemon/backend_factory.h"

namespace mapkeep::daemon {

#ifndef MAPKEEP_DAEMON_HAVE_PIPELINE
bool HavePipelineRunner() { return false; }
Result<JobRunner> MakePipelineRunner(const nlohmann::json&, Backend*) {
  return Status::Unsupported("this mapkeepd was built without core/pipeline: use pipeline.runner as_is");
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

Result<std::unique_ptr<Backend>> OpenBackend(const ServerConfig& config, const std::shared_ptr<spdlog::logger>&) {
  if (config.backend == "postgres") return OpenPostgresBackend(config);
  return OpenStoreBackend(config.store, config.pipeline);  // "store", "auto"
}

}  // namespace mapkeep::daemon
