#include "tests/daemon/slow_runner.h"

#include <chrono>
#include <string>
#include <thread>

namespace mapkeep::daemon::testutil {

JobRunner MakeSlowRunner(int stage_ms) {
  return [stage_ms](JobContext& ctx) -> Status {
    std::string dir;
    MAPKEEP_RETURN_IF_ERROR(IngestSession(ctx, &dir));
    for (const char* stage : kStages) {
      const std::string s = stage;
      if (s == "ingest" || s == "commit") continue;
      if (ctx.Cancelled()) return Status::Cancelled("job cancelled before stage " + s);
      for (int step = 0; step < 4; ++step) {
        ctx.Progress(s, step / 4.0);
        std::this_thread::sleep_for(std::chrono::milliseconds(stage_ms / 4));  // simulated work
      }
      ctx.Progress(s, 1.0);
    }
    if (ctx.Cancelled()) return Status::Cancelled("job cancelled before commit");
    return CommitSessionOnce(ctx, dir);
  };
}

std::optional<Result<JobRunner>> SlowRunnerOverride(const nlohmann::json& pipeline, Backend*) {
  if (!pipeline.is_object() || pipeline.value("runner", "") != "slow") return std::nullopt;
  const nlohmann::json ms = pipeline.value("stage_ms", nlohmann::json(100));
  if (!ms.is_number_integer() || ms.get<int64_t>() < 0 || ms.get<int64_t>() > 3600000)
    return Result<JobRunner>(
        Status::InvalidArgument("pipeline.stage_ms must be a non-negative integer"));
  return Result<JobRunner>(MakeSlowRunner(ms.get<int>()));
}

}  // namespace mapkeep::daemon::testutil
