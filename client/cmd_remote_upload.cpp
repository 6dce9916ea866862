// mapkeep --server tcp://HOST:PORT upload --map NAME SESSION: streams a session to mapkeepd in
// checksummed chunks; survives dropped connections and server restarts by resuming (the
// server keeps the received ranges); prints the job id (and follows it with --follow).

#include <stdlib.h>

#include <chrono>
#include <filesystem>
#include <thread>

#include "client/bag_db3.h"
#include "client/cmd_remote_client.h"
#include "client/map_source.h"
#include "core/io/rosbag.h"
#include "core/io/session.h"
#include "core/io/trajectory.h"
#include "proto/checksum.h"
#include "proto/session_archive.h"

namespace mapkeep::cli {
int FollowJob(const Globals& g, proto::Client& c, int64_t job_id);  // cmd_remote_jobs.cpp
Result<io::bag::ImportReport> ConvertBag(const std::string& bag_path, const io::bag::ImportParams& p,
                                         const std::string& out_dir, const Globals& g);  // cmd_import_bag.cpp

namespace {

using nlohmann::json;

struct Opts {
  std::string map, session;
  int reconnects = 30;
  bool follow = false;
  io::bag::ImportParams bag;  // when `session` is a ROS 2 bag
};

// A temporary directory removed on scope exit.
struct TempSessionDir {
  std::string path;
  ~TempSessionDir() {
    std::error_code ec;
    if (!path.empty()) std::filesystem::remove_all(path, ec);
  }
};

// One begin -> missing chunks -> commit pass. A server restart between an acknowledged chunk and
// its sync (limits.upload_sync_bytes) loses that chunk: the commit then says the upload is
// incomplete, and the next pass's upload_begin lists what is missing again.
Result<json> UploadPass(proto::Client& c, const Opts& o, const std::string& archive, const json& session_json,
                        ProgressBar& bar) {
  json begin = {{"map", o.map}, {"session", session_json}, {"total_bytes", archive.size()},
                {"checksum", proto::Fnv1a64Hex(archive)}, {"format", std::string(proto::kArchiveFormat)}};
  MAPKEEP_ASSIGN_OR_RETURN(auto r, c.Call("upload_begin", begin));
  const std::string id = r.result.value("upload_id", "");
  if (r.result.value("committed", false)) return r.result;
  const uint64_t chunk = std::max<uint64_t>(4096, r.result.value("chunk_bytes", uint64_t{1} << 20));
  uint64_t received = r.result.value("received_bytes", uint64_t{0});
  for (const auto& m : r.result["missing"]) {
    const uint64_t off = m[0].get<uint64_t>(), len = m[1].get<uint64_t>();
    for (uint64_t at = off; at < off + len; at += chunk) {
      std::string bytes = archive.substr(at, std::min<uint64_t>(chunk, off + len - at));
      MAPKEEP_ASSIGN_OR_RETURN(auto cr, c.Call("upload_chunk", {{"upload_id", id}, {"offset", at},
                                                                {"checksum", proto::Fnv1a64Hex(bytes)}}, {bytes}));
      received = cr.result.value("received_bytes", received);
      bar.Update(static_cast<double>(received) / static_cast<double>(archive.size()), "uploading");
    }
  }
  bar.Update(1.0, "committing");
  MAPKEEP_ASSIGN_OR_RETURN(auto cm, c.Call("upload_commit", {{"upload_id", id}}));
  return cm.result;
}

Result<json> UploadOnce(proto::Client& c, const Opts& o, const std::string& archive, const json& session_json,
                        ProgressBar& bar) {
  for (int pass = 0;; ++pass) {
    auto r = UploadPass(c, o, archive, session_json, bar);
    if (r.ok() || pass >= 3 || c.last_error_code() != proto::ErrorCode::kFailedPrecondition ||
        r.status().message().find("incomplete") == std::string::npos)
      return r;
  }
}

int Run(const Opts& o_in, const Globals& g) {
  namespace fs = std::filesystem;
  Opts o = o_in;
  auto target = TargetMapName(o.map);  // "site" or "store:site"
  if (!target.ok()) return PrintError(g, target.status());
  o.map = *target;
  std::string archive;
  json session_json = json::object();
  // Options (--server, keys) are checked before a bag is converted, not after.
  auto conn = ConnectRemote(g);
  if (!conn.ok()) return PrintError(g, conn.status());
  std::error_code ec;
  std::string dir = o.session;
  TempSessionDir converted;
  if (LooksLikeBag(o.session)) {
    // A bag is converted exactly as `import-bag` does, into a temporary session directory.
    std::string tmpl = (fs::temp_directory_path(ec) / "mapkeep-bag-XXXXXX").string();
    if (!mkdtemp(tmpl.data()))
      return PrintError(g, Status::IoError("cannot create a temporary directory for the bag"));
    converted.path = tmpl;
    dir = tmpl + "/session";
    auto rep = ConvertBag(o.session, o.bag, dir, g);
    if (!rep.ok()) return PrintError(g, rep.status());
  }
  if (converted.path.empty() && fs::is_directory(dir, ec) && !fs::exists(dir + "/session.json", ec) &&
      fs::is_directory(dir + "/Scans", ec)) {
    // The SC-LIO-SAM / LT-mapper saver layout: mapkeepd reads mapkeep sessions, so convert.
    auto session = io::OpenSession(dir);
    if (!session.ok()) return PrintError(g, session.status());
    std::string tmpl = (fs::temp_directory_path(ec) / "mapkeep-saver-XXXXXX").string();
    if (!mkdtemp(tmpl.data()))
      return PrintError(g, Status::IoError("cannot create a temporary directory for the session"));
    converted.path = tmpl;
    dir = tmpl + "/session";
    const Status st = io::CopyAsSessionDirectory(*session, dir);
    if (!st.ok()) return PrintError(g, st);
  }
  if (fs::is_directory(dir, ec)) {
    auto packed = proto::PackSessionDirectory(dir);
    if (!packed.ok()) return PrintError(g, packed.status());
    archive = std::move(*packed);
    auto entries = proto::ParseArchive(archive);
    if (entries.ok()) {
      for (const auto& e : *entries)
        if (e.path == "session.json") {
          auto j = json::parse(archive.substr(e.offset, e.size), nullptr, false);
          if (j.is_object()) session_json = j;
        }
    }
  } else {
    return PrintError(g, Status::InvalidArgument(o.session + ": not a session directory or a ROS 2 bag"));
  }
  auto& c = **conn;
  ProgressBar bar(g, "upload " + fs::path(o.session).filename().string());
  Result<json> done = Status::Internal("not started");
  for (int attempt = 0; attempt <= o.reconnects; ++attempt) {
    done = UploadOnce(c, o, archive, session_json, bar);
    if (done.ok()) break;
    // Only a lost server is worth retrying; refusals (limits, permissions, bad input) are final.
    if (c.last_error_code() != proto::ErrorCode::kUnavailable) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(std::min(5000, 250 * (attempt + 1))));  // reconnect backoff
  }
  bar.Finish();
  if (!done.ok()) return PrintError(g, done.status());
  json out = *done;
  out["bytes"] = archive.size();
  out["map"] = o.map;
  if (g.json && !o.follow) {
    PrintJson(out);
  } else if (!g.json) {
    std::printf("uploaded %s (%s) to map '%s': job %lld queued\n", o.session.c_str(), HumanBytes(static_cast<double>(archive.size())).c_str(),
                o.map.c_str(), static_cast<long long>(out.value("job_id", int64_t{0})));
  }
  if (o.follow) return FollowJob(g, c, out.value("job_id", int64_t{0}));
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("upload", "upload a session to mapkeepd (--server), resumable");
  cmd->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  auto o = std::make_shared<Opts>();
  cmd->add_option("--map", o->map, "map name (or store:NAME)")->required();
  cmd->add_option("session", o->session, "session directory, or a ROS 2 bag (converted as import-bag does)")->required();
  cmd->add_option("--points-topic", o->bag.points_topic, "bag: PointCloud2 topic (default: the only one)");
  cmd->add_option("--pose-topic", o->bag.pose_topic, "bag: Odometry / PoseStamped topic (default: the only one)");
  cmd->add_option("--frame-pair", o->bag.frame_pair, "bag: poses from /tf as PARENT:CHILD");
  cmd->add_option("--every", o->bag.every, "bag: keep every N-th cloud");
  cmd->add_option("--reconnects", o->reconnects, "how often to resume after a lost connection")->capture_default_str();
  cmd->add_flag("--follow", o->follow, "follow the job until it ends");
  cmd->callback([o, &g] { Exit(Run(*o, g)); });
}
const Registration kReg("remote-01-upload", Setup);

}  // namespace
}  // namespace mapkeep::cli
