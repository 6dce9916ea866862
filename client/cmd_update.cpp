// mapkeep --store DIR update MAP SESSION: the job mapkeepd runs for an upload (ingest, align,
// session map, persistence, change, update, commit), run here on a local store by the same
// code (daemon/backend_factory.h MakeJobRunner "pipeline" over the store backend): the session
// is stored, a job is recorded in the store's queue and run in this process, so a single
// operator without a server keeps the same history (versions, jobs, sessions, attachments).
// Prints the new version.

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "client/map_source.h"
#include "daemon/backend_factory.h"
#include "proto/session_archive.h"

namespace mapkeep::cli {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct Opts {
  std::string map, session, author;
};

// A scratch directory (the packed session, the job's work directory), removed at exit.
struct Scratch {
  std::string dir;
  ~Scratch() {
    std::error_code ec;
    if (!dir.empty()) fs::remove_all(dir, ec);
  }
};

// The session as the daemon receives it: the archive of a session directory. A map file (or a
// store:NAME@V version) becomes a one-file session (map.pcd / map.ply ...), as `process` reads it.
Result<std::string> PackSession(const Globals& g, const std::string& arg, const std::string& scratch) {
  MAPKEEP_ASSIGN_OR_RETURN(MapSource src, MapSource::Resolve(g, arg, "SESSION"));
  std::string dir = src.path();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    std::string ext = fs::path(dir).extension().string();
    if (ext != ".pcd" && ext != ".ply")
      return Status::InvalidArgument("SESSION " + arg + ": a session directory, a .pcd/.ply map file or store:NAME[@VERSION]");
    dir = scratch + "/single";
    fs::create_directories(dir, ec);
    fs::copy_file(src.path(), dir + "/map" + ext, ec);
    if (ec) return Status::IoError(dir + ": " + ec.message());
  }
  return proto::PackSessionDirectory(dir);
}

int Run(const Opts& o, const Globals& g) {
  if (g.store.empty())
    return PrintError(g, Status::InvalidArgument("update runs on a local store: give --store DIR (with mapkeepd, use upload)"));
  auto map = TargetMapName(o.map);
  if (!map.ok()) return PrintError(g, map.status());
  Scratch scratch;
  std::random_device rd;
  scratch.dir = (fs::temp_directory_path() / ("mapkeep-update-" + std::to_string(getpid()) + "-" + std::to_string(rd() % 100000))).string();
  std::error_code ec;
  fs::create_directories(scratch.dir, ec);
  if (ec) return PrintError(g, Status::IoError(scratch.dir + ": " + ec.message()));
  // Packed before the store is opened here: a store:NAME@V session is read through its own
  // MapService.
  auto archive = PackSession(g, o.session, scratch.dir);
  if (!archive.ok()) return PrintError(g, archive.status());
  const std::string archive_path = scratch.dir + "/session.mksa";
  {
    std::ofstream out(archive_path, std::ios::binary);
    out.write(archive->data(), static_cast<std::streamsize>(archive->size()));
    if (!out) return PrintError(g, Status::IoError(archive_path + ": cannot write"));
  }
  if (!g.postgres.empty()) {
    return PrintError(g, Status::Unsupported("update runs jobs on a single-machine store; a multi-node store "
                                             "(--postgres) is updated by its mapkeepd nodes: upload the session "
                                             "to one of them (mapkeep --server ... upload)"));
  }
  auto backend = daemon::OpenStoreBackend(g.store, json::object());
  if (!backend.ok()) return PrintError(g, backend.status().WithContext(g.store));
  daemon::Backend& b = **backend;
  auto exists = b.MapExists(*map);
  if (!exists.ok()) return PrintError(g, exists.status());
  if (!*exists)
    return PrintError(g, Status::NotFound("map '" + *map + "' not found in " + g.store + " (create it: mapkeep --store " +
                                          g.store + " create-map " + *map + ")"));
  std::string author = o.author;
  if (author.empty()) {
    const char* user = std::getenv("USER");
    author = user && *user ? user : "operator";
  }
  auto session_id = b.PutSession(archive_path, author);
  if (!session_id.ok()) return PrintError(g, session_id.status());

  // The job record mapkeepd's upload_commit makes (owner = author), marked running at once:
  // this process runs it.
  daemon::Job job;
  job.map = *map;
  job.session_id = *session_id;
  job.params = {{"owner", author}, {"role", "admin"}, {"local", true}, {"pipeline", {{"runner", "pipeline"}}}};
  auto job_id = b.EnqueueJob(job);
  if (!job_id.ok()) return PrintError(g, job_id.status());
  job.id = *job_id;
  {
    daemon::JobPatch p;
    p.state = daemon::kJobRunning;
    if (auto st = b.UpdateJob(job.id, p); !st.ok()) return PrintError(g, st);
  }
  auto stored = b.GetJob(job.id);
  if (stored.ok()) job = *stored;
  auto runner = daemon::MakeJobRunner({{"runner", "pipeline"}}, &b);
  if (!runner.ok()) return PrintError(g, runner.status());

  daemon::JobContext ctx;
  ctx.job = job;
  ctx.backend = &b;
  ctx.work_dir = scratch.dir + "/work";
  fs::create_directories(ctx.work_dir, ec);
  ProgressBar bar(g, "update " + *map);
  std::string last_stage;
  int last_percent = -1;
  ctx.progress = [&](const std::string& stage, double fraction) {
    bar.Update(fraction, stage);
    const int percent = static_cast<int>(fraction * 100);
    if (stage == last_stage && percent / 10 == last_percent / 10) return;  // the job row: per stage and 10 %
    last_stage = stage;
    last_percent = percent;
    daemon::JobPatch p;
    p.stage = stage;
    p.progress = fraction;
    (void)b.UpdateJob(job.id, p);
  };
  auto path = b.SessionPath(job.session_id);
  Status st = path.ok() ? Status::Ok() : path.status();
  if (st.ok()) {
    ctx.session_archive = *path;
    st = (*runner)(ctx);
  }
  bar.Finish();
  daemon::JobPatch end;
  if (st.ok()) {
    end.state = daemon::kJobSucceeded;
    end.progress = 1.0;
    end.result = ctx.result;
    end.version = ctx.version;
  } else {
    end.state = daemon::kJobFailed;
    end.error = st.ToString();
  }
  (void)b.UpdateJob(job.id, end);
  if (!st.ok()) return PrintError(g, st.WithContext("job " + std::to_string(job.id)));
  auto version = b.ShowVersion(*map, ctx.version);
  if (!version.ok()) return PrintError(g, version.status());
  if (g.json) {
    PrintJson({{"map", *map}, {"job_id", job.id}, {"session_id", job.session_id}, {"version", *version}, {"result", ctx.result}});
    return 0;
  }
  const json& v = *version;
  std::printf("map '%s' version %u (job %lld, session %s): %s points, +%s / -%s, %llu tiles changed, by %s\n", map->c_str(),
              ctx.version, static_cast<long long>(job.id), job.session_id.c_str(), HumanCount(v.value("points", 0.0)).c_str(),
              HumanCount(v.value("points_added", 0.0)).c_str(), HumanCount(v.value("points_removed", 0.0)).c_str(),
              static_cast<unsigned long long>(v.value("tiles_changed", uint64_t{0})), v.value("author", "").c_str());
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand(
      "update", "run mapkeepd's job on a local store (--store): align SESSION to MAP's head, remove what is not permanent, commit");
  cmd->add_flag("--json", g.json, "machine-readable output (the new version's document)");
  auto o = std::make_shared<Opts>();
  cmd->add_option("map", o->map, "map name in the store (or store:NAME)")->required();
  cmd->add_option("session", o->session, "session directory, map file or store:NAME[@VERSION]")->required();
  cmd->add_option("--author", o->author, "who (default: $USER); mapkeepd records the uploading robot");
  cmd->callback([o, &g] { Exit(Run(*o, g)); });
}
const Registration kReg("store-13-update", Setup);

}  // namespace
}  // namespace mapkeep::cli
