#include "tests/daemon/daemon_test_util.h"

#include <chrono>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "proto/checksum.h"
#include "proto/session_archive.h"

namespace mapkeep::daemon::testutil {
namespace fs = std::filesystem;
using nlohmann::json;

std::string MakeSessionDir(const std::string& parent, const std::string& name, int scans, int points, uint32_t seed) {
  fs::path dir = fs::path(parent) / name;
  fs::create_directories(dir / "scans");
  std::ofstream(dir / "session.json") << json{{"format", "mapkeep-session/1"}, {"robot", "test"},
                                              {"started_at", "2026-12-13T22:00:00Z"}}.dump();
  std::ofstream poses(dir / "poses.txt");
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-20.f, 20.f);
  for (int s = 0; s < scans; ++s) {
    poses << "1 0 0 " << s << " 0 1 0 0 0 0 1 0\n";
    char fname[32];
    std::snprintf(fname, sizeof fname, "%06d.bin", s);
    std::ofstream scan(dir / "scans" / fname, std::ios::binary);
    for (int p = 0; p < points; ++p) {
      float xyzi[4] = {u(rng), u(rng), u(rng) * 0.1f, 0.5f};
      scan.write(reinterpret_cast<const char*>(xyzi), sizeof xyzi);
    }
  }
  return dir.string();
}

namespace {
Result<UploadOutcome> UploadPass(proto::Client& c, const std::string& map, const std::string& archive,
                                 uint64_t chunk_bytes, int stop_after_chunks) {
  json begin = {{"map", map}, {"session", {{"robot", "test"}}}, {"total_bytes", archive.size()},
                {"checksum", proto::Fnv1a64Hex(archive)}, {"format", std::string(proto::kArchiveFormat)}};
  MAPKEEP_ASSIGN_OR_RETURN(auto r, c.Call("upload_begin", begin));
  UploadOutcome out;
  out.upload_id = r.result["upload_id"].get<std::string>();
  if (r.result.value("committed", false)) {
    out.job_id = r.result["job_id"].get<int64_t>();
    return out;
  }
  int sent = 0;
  for (const auto& m : r.result["missing"]) {
    uint64_t off = m[0].get<uint64_t>(), len = m[1].get<uint64_t>();
    for (uint64_t at = off; at < off + len; at += chunk_bytes) {
      if (stop_after_chunks >= 0 && sent >= stop_after_chunks) return out;
      std::string bytes = archive.substr(at, std::min<uint64_t>(chunk_bytes, off + len - at));
      MAPKEEP_ASSIGN_OR_RETURN(auto cr, c.Call("upload_chunk", {{"upload_id", out.upload_id}, {"offset", at},
                                                                 {"checksum", proto::Fnv1a64Hex(bytes)}}, {bytes}));
      ++sent;
    }
  }
  if (stop_after_chunks >= 0) return out;
  MAPKEEP_ASSIGN_OR_RETURN(auto cm, c.Call("upload_commit", {{"upload_id", out.upload_id}}));
  out.job_id = cm.result["job_id"].get<int64_t>();
  return out;
}
}  // namespace

Result<UploadOutcome> Upload(proto::Client& c, const std::string& map, const std::string& archive,
                             uint64_t chunk_bytes, int stop_after_chunks) {
  // As the CLI does: a commit that finds the upload incomplete (chunks acknowledged by a server
  // that died before syncing them) begins again and sends what is missing.
  for (int pass = 0;; ++pass) {
    auto r = UploadPass(c, map, archive, chunk_bytes, stop_after_chunks);
    if (r.ok() || pass >= 3 || c.last_error_code() != proto::ErrorCode::kFailedPrecondition ||
        r.status().message().find("incomplete") == std::string::npos)
      return r;
  }
}

Result<json> WaitJob(proto::Client& c, int64_t job_id, int timeout_ms) {
  auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  json last;
  while (std::chrono::steady_clock::now() < deadline) {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, c.Call("job_status", {{"job_id", job_id}}));
    last = r.result;
    std::string s = last.value("state", "");
    if (s == "succeeded" || s == "failed" || s == "cancelled") return last;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // polling interval of a test client
  }
  return last;
}

}  // namespace mapkeep::daemon::testutil
