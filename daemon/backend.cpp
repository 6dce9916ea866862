#include "daemon/backend.h"

namespace mapkeep::daemon {
using nlohmann::json;

bool IsTerminalJobState(const std::string& s) {
  return s == kJobSucceeded || s == kJobFailed || s == kJobCancelled;
}

json JobToJson(const Job& j) {
  return {{"job_id", j.id},
          {"map", j.map},
          {"session_id", j.session_id},
          {"state", j.state},
          {"stage", j.stage},
          {"progress", j.progress},
          {"attempts", j.attempts},
          {"error", j.error},
          {"upload_id", j.params.value("upload_id", "")},
          {"owner", j.params.value("owner", "")},
          {"version", j.version},
          {"created_us", j.created_us},
          {"updated_us", j.updated_us},
          {"result", j.result}};
}

}  // namespace mapkeep::daemon
