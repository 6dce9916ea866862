#pragma once
// Helpers for the daemon tests: tiny synthetic session directories, uploads through the
// protocol client, waiting for job states.

#include <cstdint>
#include <string>

#include "proto/client.h"

namespace mapkeep::daemon::testutil {

/// Writes a small session directory (session.json, poses.txt, `scans` KITTI .bin scans of
/// `points` points each); `seed` makes the content distinct. Returns its path.
std::string MakeSessionDir(const std::string& parent, const std::string& name, int scans, int points, uint32_t seed);

struct UploadOutcome {
  std::string upload_id;
  int64_t job_id = 0;
};

/// Begins (or resumes) and sends every missing chunk of `archive`, then commits. When
/// stop_after_chunks >= 0, stops after sending that many chunks (no commit; job_id = 0).
Result<UploadOutcome> Upload(proto::Client& c, const std::string& map, const std::string& archive,
                             uint64_t chunk_bytes, int stop_after_chunks = -1);

/// Polls job_status until the job reaches a terminal state or timeout_ms passes; returns the
/// last job document.
Result<nlohmann::json> WaitJob(proto::Client& c, int64_t job_id, int timeout_ms);

}  // namespace mapkeep::daemon::testutil
