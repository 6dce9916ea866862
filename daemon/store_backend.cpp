// StoreBackend: the daemon's Backend over storage::MapStore (jobs table, sessions, versions)
// with the JSON documents of storage/store_json.h, so remote replies equal LocalMapService's.
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <limits>
#include <span>

#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "daemon/backend_factory.h"
#include "daemon/fs_util.h"
#include "storage/map_store.h"
#include "storage/store_json.h"
#ifdef MAPKEEP_DAEMON_HAVE_PIPELINE
#include "core/pipeline/process.h"
#include "core/pipeline/region.h"
#include "proto/session_archive.h"
#include "storage/place_db.h"
#endif

namespace mapkeep::daemon {
namespace {

namespace api = storage::json_api;
using nlohmann::json;

storage::JobState ToState(const std::string& s) {
  return storage::ParseJobState(s).value_or(storage::JobState::kFailed);
}

Job FromRecord(const storage::JobRecord& r) {
  Job j;
  j.id = r.id;
  j.map = r.map;
  j.session_id = r.session_id;
  j.state = storage::JobStateName(r.state);
  j.stage = r.stage;
  j.progress = r.progress;
  j.attempts = r.attempts;
  j.error = r.error;
  j.params = json::parse(r.params_json.empty() ? "{}" : r.params_json, nullptr, false);
  if (j.params.is_discarded()) j.params = json::object();
  j.result = json::parse(r.result_json.empty() ? "{}" : r.result_json, nullptr, false);
  if (j.result.is_discarded()) j.result = json::object();
  j.version = r.version;
  j.created_us = r.created_us;
  j.updated_us = r.updated_us;
  return j;
}

storage::BBox2d ToBox(const BBox& b) { return {b[0], b[1], b[2], b[3]}; }

class StoreBackend final : public Backend {
 public:
  explicit StoreBackend(std::unique_ptr<storage::MapStore> s) : store_(std::move(s)), dir_(store_->dir()) {}
  /// Several nodes: the store's directory is shared; `node_dir` holds this node's uploads and
  /// job scratch (dir()).
  StoreBackend(std::unique_ptr<storage::MapStore> s, std::string node_dir)
      : store_(std::move(s)), dir_(std::move(node_dir)), shared_(true) {}

  Result<int64_t> EnqueueJob(const Job& job) override {
    storage::JobRecord r;
    r.kind = "process-session";
    r.map = job.map;
    r.session_id = job.session_id;
    r.params_json = job.params.dump();
    r.state = storage::JobState::kQueued;
    return store_->EnqueueJob(r);
  }
  Result<std::optional<Job>> ClaimNextJob() override {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, store_->ClaimNextJob());
    if (!r) return std::optional<Job>();
    return std::optional<Job>(FromRecord(*r));
  }
  Status UpdateJob(int64_t id, const JobPatch& p) override {
    storage::JobUpdate u;
    if (p.state) u.state = ToState(*p.state);
    u.stage = p.stage;
    u.progress = p.progress;
    u.error = p.error;
    if (p.result) u.result_json = p.result->dump();
    u.version = p.version;
    return store_->UpdateJob(id, u);
  }
  Result<Job> GetJob(int64_t id) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, store_->GetJob(id));
    return FromRecord(r);
  }
  Result<std::vector<Job>> ListJobs(const JobQuery& q) override {
    storage::JobFilter f;
    if (q.state) {
      auto s = storage::ParseJobState(*q.state);
      if (!s) return Status::InvalidArgument("unknown job state '" + *q.state + "'");
      f.state = *s;
    }
    f.map = q.map;
    f.limit = q.owner ? 100000 : q.limit;
    MAPKEEP_ASSIGN_OR_RETURN(auto rs, store_->ListJobs(f));
    std::vector<Job> out;
    for (const auto& r : rs) {
      Job j = FromRecord(r);
      if (q.owner && j.params.value("owner", "") != *q.owner) continue;
      out.push_back(std::move(j));
      if (out.size() >= q.limit) break;
    }
    return out;
  }
  Result<int> RequeueRunningJobs() override { return store_->RequeueRunningJobs(); }
  Status RenewJobLease(int64_t id) override { return store_->metadata()->RenewJobLease(id); }

  Result<std::string> PutSession(const std::string& archive_path, const std::string& robot) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto bytes, ReadWholeFile(archive_path));
    std::span<const uint8_t> span(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
    MAPKEEP_ASSIGN_OR_RETURN(auto rec, store_->PutSession(span, 0, robot));
    return rec.id;
  }
  Result<std::string> SessionPath(const std::string& id) override { return store_->SessionPath(id); }

  Result<json> CreateMap(const std::string& name, double tile, const json& meta) override {
    return api::CreateMap(*store_, name, tile, meta);
  }
  Result<json> ListMaps() override { return api::ListMaps(*store_); }
  Result<bool> MapExists(const std::string& name) override {
    auto m = store_->GetMap(name);
    if (m.ok()) return true;
    if (m.status().code() == StatusCode::kNotFound) return false;
    return m.status();
  }
  Result<json> ListVersions(const std::string& map) override { return api::ListVersions(*store_, map); }
  Result<json> ShowVersion(const std::string& map, std::optional<uint32_t> v) override {
    return api::ShowVersion(*store_, map, v);
  }
  Result<json> History(const std::string& map, std::optional<BBox> bbox) override {
    std::optional<storage::BBox2d> b;
    if (bbox) b = ToBox(*bbox);
    return api::History(*store_, map, b);
  }
  Result<json> Diff(const std::string& map, uint32_t a, uint32_t b, const std::string& out_added,
                    const std::string& out_removed) override {
    const bool want = !out_added.empty() || !out_removed.empty();
    storage::DiffResult points;
    MAPKEEP_ASSIGN_OR_RETURN(json j, api::Diff(*store_, map, a, b, want ? &points : nullptr));
    if (!out_added.empty()) MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_added, points.added));
    if (!out_removed.empty()) MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_removed, points.removed));
    return j;
  }
  Result<json> Export(const std::string& map, std::optional<uint32_t> version, std::optional<BBox> bbox,
                      const std::string& out_path) override {
    MAPKEEP_ASSIGN_OR_RETURN(storage::VersionRecord v, store_->GetVersion(map, version.value_or(0)));
    std::optional<storage::BBox2d> b;
    if (bbox) b = ToBox(*bbox);
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud cloud, store_->ReadVersion(map, v.version, b));
    MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_path, cloud));
    json j = {{"map", map}, {"version", v.version}, {"points", cloud.size()}};
    if (bbox) j["bbox"] = {(*bbox)[0], (*bbox)[1], (*bbox)[2], (*bbox)[3]};
    else j["bbox"] = nullptr;
    return j;
  }
  Result<json> Rollback(const std::string& map, uint32_t to, const std::string& message,
                        const std::string& author) override {
    return api::Rollback(*store_, map, to, message, author);
  }
  Result<json> Tag(const std::string& map, uint32_t version, const std::string& label) override {
    return api::Tag(*store_, map, version, label);
  }
  Result<json> Stats() override {
    MAPKEEP_ASSIGN_OR_RETURN(auto maps, store_->ListMaps());
    uint64_t versions = 0;
    for (const auto& m : maps) {
      auto h = store_->Head(m.name);
      if (h.ok()) versions += *h;
    }
    json j = {{"backend", shared_ ? "postgres" : "store"}, {"maps", maps.size()}, {"versions", versions}, {"dir", dir_}};
    if (shared_) {
      // Several nodes: the cluster's event counters (deploy/MULTINODE.md "What to monitor").
      j["blobs"] = store_->dir();
      json counters = {{"lease_expiries", 0}};
      MAPKEEP_ASSIGN_OR_RETURN(auto cs, store_->metadata()->Counters());
      for (const auto& [name, value] : cs) counters[name] = value;
      j["counters"] = counters;
    }
    return j;
  }
  Result<uint32_t> VersionOfJob(const std::string& map, int64_t job_id) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto vs, store_->ListVersions(map));
    for (const auto& v : vs)
      if (v.job_id == job_id) return v.version;
    return 0u;
  }
  Result<uint32_t> CommitSessionAsIs(const std::string& map, int64_t job_id, const std::string& session_dir,
                                     const std::string& author) override {
    MAPKEEP_ASSIGN_OR_RETURN(auto existing, VersionOfJob(map, job_id));
    if (existing) return existing;
    MAPKEEP_ASSIGN_OR_RETURN(io::Session s, io::OpenSession(session_dir));
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud cloud, io::AccumulateSession(s));
    Isometry3d T_map_session = s.meta.initial_guess.value_or(Isometry3d::Identity());
    TransformInPlace(cloud, T_map_session);
    storage::VersionMeta meta;
    meta.author = author;
    meta.message = "session committed as is by job " + std::to_string(job_id);
    meta.job_id = job_id;
    meta.T_map_session = T_map_session;
    // The session replaces the map, so a head moved by a concurrent job (another worker on the
    // same map) is not a conflict: commit on the new head (found by the soak test: jobs failed
    // with "the head moved" when two workers committed to one map).
    for (int attempt = 0;; ++attempt) {
      MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, store_->Head(map));
      auto c = store_->CommitCloud(map, head, cloud, meta, {}, cloud);
      if (c.ok()) return c->version;
      // Several nodes: this job's lease expired while it ran and another node committed it.
      if (c.status().code() == StatusCode::kAlreadyExists) return VersionOfJob(map, job_id);
      if (c.status().code() != StatusCode::kFailedPrecondition || attempt >= 16) return c.status();
    }
  }
  const std::string& dir() const override { return dir_; }
  storage::MapStore& store() { return *store_; }

 private:
  std::unique_ptr<storage::MapStore> store_;
  std::string dir_;
  bool shared_ = false;
};

#ifdef MAPKEEP_DAEMON_HAVE_PIPELINE
// Attachments the pipeline runner keeps with each version it commits.
constexpr const char* kHistoryAttachment = "persistence_history";  // persistence::PersistenceHistory
constexpr const char* kTimeAttachment = "session_time";            // JSON {"session_start_s": t}
// What the map's sessions saw (change::ScanViews, serialised): step 7 of the change detection
// asks it whether an earlier beam reached a new surface's space (emerging) or never did (newly
// explored).
constexpr const char* kSightAttachment = "sight_lines";

// The newest attachment `name` at or below `head` (within 32 versions) that `accept` takes: a
// crash between a commit and its attachments loses one session's evidence, not all of it.
template <typename Accept>
bool NewestAttachment(storage::MapStore& store, const std::string& map, uint32_t head, const char* name,
                      Accept&& accept) {
  for (uint32_t v = head; v >= 1 && v + 32 > head; --v) {
    auto bytes = store.GetAttachment(map, v, name);
    if (bytes.ok() && accept(std::move(*bytes))) return true;
  }
  return false;
}

// The newest persistence history at or below `head`, serialised. Checked (checksum, layout), not
// decoded: a region-scoped job decodes only its region's cells (pipeline::HistoryInRegion).
std::optional<std::vector<uint8_t>> LoadHistoryBytes(storage::MapStore& store, const std::string& map, uint32_t head) {
  std::optional<std::vector<uint8_t>> out;
  NewestAttachment(store, map, head, kHistoryAttachment, [&](std::vector<uint8_t> bytes) {
    if (!pipeline::HistoryInRegion(bytes, Eigen::AlignedBox2d()).ok()) return false;  // empty box: check only
    out = std::move(bytes);
    return true;
  });
  return out;
}

// When the map's head was observed: its session's start (attachment), else its commit time.
double HeadTime(storage::MapStore& store, const std::string& map, uint32_t head) {
  auto bytes = store.GetAttachment(map, head, kTimeAttachment);
  if (bytes.ok()) {
    auto j = nlohmann::json::parse(bytes->begin(), bytes->end(), nullptr, false);
    if (j.is_object() && j.contains("session_start_s") && j["session_start_s"].is_number())
      return j["session_start_s"].get<double>();
  }
  auto v = store.GetVersion(map, head);
  return v.ok() ? static_cast<double>(v->created_us) * 1e-6 : 0.0;
}

// The job runner over core/pipeline (ARCHITECTURE.md "One upload, end to end").
Status RunPipelineJob(JobContext& ctx, StoreBackend& b, const pipeline::ProcessParams& base) {
  storage::MapStore& store = b.store();
  ctx.Progress("ingest", 0.0);
  MAPKEEP_ASSIGN_OR_RETURN(uint32_t existing, b.VersionOfJob(ctx.job.map, ctx.job.id));
  if (existing) {  // committed before a crash: exactly once
    ctx.version = existing;
    ctx.result["recovered_commit"] = true;
    return Status::Ok();
  }
  const std::string dir = ctx.work_dir + "/session";
  MAPKEEP_RETURN_IF_ERROR(proto::UnpackArchiveFile(ctx.session_archive, dir));
  // Read scan by scan: whole when it fits in one chunk, else summarised and processed in chunks
  // (pipeline::StreamedSession, issue 22); `session` is then the summary.
  MAPKEEP_ASSIGN_OR_RETURN(pipeline::StreamedSession streamed, pipeline::LoadSessionForProcess(dir, base));
  pipeline::MapInput& session = streamed.input;
  // A session without started_at was recorded just before its upload.
  if (!session.start_time_s) session.start_time_s = static_cast<double>(ctx.job.created_us) * 1e-6;
  if (streamed.streamed) streamed.stream.header.start_time_s = session.start_time_s;
  if (streamed.streamed) ctx.result["stream_session_points"] = streamed.session_points;
  ctx.result["session_points"] = session.points_read;
  ctx.result["dropped_invalid"] = session.dropped_invalid;
  ctx.Progress("ingest", 1.0);
  pipeline::ProcessParams params = base;
  bool cancelled = false;
  auto progress = [&](double f, const char* stage) {
    ctx.Progress(stage ? stage : "", f);
    if (ctx.Cancelled()) cancelled = true;
  };
  // Region-scoped jobs (issue 22): a job reads only the tiles around where the session is
  // (its guess, a pose kept from an earlier attempt, or the pose place recognition found), runs
  // every stage on them and commits only them; the whole map is read only when the session
  // could not be placed at all (the global coarse alignment needs all of it).
  const float min_margin_m = params.align_prior_crop_margin_m;
  bool located_once = false;
  for (int attempt = 0; attempt < 5; ++attempt) {
    if (ctx.Cancelled()) return Status::Cancelled("job cancelled");
    MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, store.Head(ctx.job.map));
    params.history = nullptr;
    persistence::PersistenceHistory history_in, history_out;
    params.history_out = &history_out;
    change::ScanViews sight_in;  // the region's stored sight lines
    params.prior_sight_lines = nullptr;
    params.output_sight_lines = true;
    pipeline::ProcessOutput out;
    storage::RegionRead region_read;
    if (head == 0) {
      // The first session of a map becomes its version 1 (in the session's guessed frame), with
      // the in-session dynamic points removed.
      if (streamed.streamed) {  // a map's first session is cleaned whole (not streamed yet)
        MAPKEEP_ASSIGN_OR_RETURN(pipeline::MapInput whole, pipeline::LoadMapInput(dir, base.ingest));
        whole.start_time_s = session.start_time_s;
        MAPKEEP_ASSIGN_OR_RETURN(out, pipeline::FirstSession(whole, params, progress));
      } else {
        MAPKEEP_ASSIGN_OR_RETURN(out, pipeline::FirstSession(session, params, progress));
      }
      region_read.whole_map = true;
    } else {
      std::optional<Isometry3d> where = params.T_map_session;
      if (!where) where = session.initial_guess ? session.initial_guess : params.guess;
      if (!where && !located_once && params.locate_if_no_guess && !session.single_map) {
        // No guess: place recognition against the head's place database (the attachment shared
        // with `mapkeep locate`, else built from the head and stored for the next). Its
        // verification needs the map's points: the whole head is read for it and dropped after.
        located_once = true;
        MAPKEEP_ASSIGN_OR_RETURN(PointCloud whole, store.ReadVersion(ctx.job.map, head));
        storage::VersionPlaceDb place_db =
            storage::LoadOrBuildPlaceDb(store, ctx.job.map, head, whole, params.place_db_params);
        ctx.result["place_db"] = place_db.source;
        if (!place_db.db.places().empty()) {
          const pipeline::LocateSummary loc = pipeline::LocateInMap(whole, place_db.db, session, params);
          ctx.result["located"] = loc.accepted;
          ctx.result["locate_seconds"] = loc.seconds;
          if (!loc.note.empty()) ctx.result["locate_note"] = loc.note;
          if (loc.accepted) {
            where = loc.T_map_session;
            params.guess = loc.T_map_session;
          }
        }
        params.locate_if_no_guess = false;  // tried once; RunProcess must not try again
      }
      std::optional<storage::BBox2d> box;
      Eigen::AlignedBox2d region;
      if (where) {
        region = pipeline::SessionRegion(session, *where, min_margin_m);
        box = storage::BBox2d{region.min().x(), region.min().y(), region.max().x(), region.max().y()};
      } else {
        region = Eigen::AlignedBox2d(Eigen::Vector2d::Constant(-std::numeric_limits<double>::infinity()),
                                     Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity()));
      }
      MAPKEEP_ASSIGN_OR_RETURN(region_read, store.ReadRegion(ctx.job.map, head, box));
      MAPKEEP_ASSIGN_OR_RETURN(storage::VersionRecord head_rec, store.GetVersion(ctx.job.map, head));
      ctx.result["region"] = {{"box", box ? json{box->x0, box->y0, box->x1, box->y1} : json(nullptr)},
                              {"tiles_read", region_read.tiles.size()}, {"map_tiles", head_rec.num_tiles},
                              {"bytes_read", region_read.bytes}, {"points_read", region_read.cloud.size()},
                              {"map_points", head_rec.num_points}};
      pipeline::MapInput prior = pipeline::MapInputFromCloud(std::move(region_read.cloud), "store");
      region_read.cloud = PointCloud();
      prior.start_time_s = HeadTime(store, ctx.job.map, head);
      if (auto bytes = LoadHistoryBytes(store, ctx.job.map, head)) {
        MAPKEEP_ASSIGN_OR_RETURN(history_in, pipeline::HistoryInRegion(*bytes, region));
        params.history = &history_in;
      }
      ctx.result["history_cells_read"] = history_in.num_cells();
      // The region's views only, decoded as the newest stored sight lines are checked.
      if (NewestAttachment(store, ctx.job.map, head, kSightAttachment, [&](const std::vector<uint8_t>& bytes) {
            auto views = change::ScanViews::Deserialize(bytes.data(), bytes.size(), params.views, &region);
            if (views.ok()) sight_in = std::move(*views);
            return views.ok();
          }))
        params.prior_sight_lines = &sight_in;
      ctx.result["sight_lines_read"] = sight_in.num_scans();
      MAPKEEP_ASSIGN_OR_RETURN(out, pipeline::RunProcess(prior, streamed, params, progress));
      if (where && !pipeline::BoxContains(region, pipeline::SessionReach(session, out.report.T_map_session))) {
        // The alignment moved the session so far from where it was assumed that it can see
        // beyond the tiles read: read again around the aligned pose.
        params.T_map_session = out.report.T_map_session;
        ctx.result["region_reread"] = ctx.result.value("region_reread", 0) + 1;
        continue;
      }
    }
    if (cancelled || ctx.Cancelled()) return Status::Cancelled("job cancelled");
    ctx.Progress("commit", 0.0);
    storage::VersionMeta meta;
    meta.author = ctx.job.params.value("owner", "");
    meta.message = "session " + ctx.job.session_id + " (job " + std::to_string(ctx.job.id) + ")";
    meta.session_id = ctx.job.session_id;
    meta.job_id = ctx.job.id;
    meta.T_map_session = out.report.T_map_session;
    std::vector<uint8_t> removed_mask(out.delta_map.size(), 1), added_mask(out.lifelong_map.size(), 0);
    if (out.delta_map.has_change())
      for (size_t i = 0; i < out.delta_map.size(); ++i)
        removed_mask[i] = out.delta_map.change[i] == static_cast<uint8_t>(ChangeClass::kObsolete) ||
                          out.delta_map.change[i] == static_cast<uint8_t>(ChangeClass::kUnknown);
    if (out.lifelong_map.has_change())
      for (size_t i = 0; i < out.lifelong_map.size(); ++i)
        added_mask[i] = out.lifelong_map.change[i] == static_cast<uint8_t>(ChangeClass::kEmerging) ||
                        out.lifelong_map.change[i] == static_cast<uint8_t>(ChangeClass::kNewlyExplored);
    // Only the tiles read are rewritten; the head may have moved elsewhere in the map meanwhile
    // (CommitRegion: a conflict only when a tile read has moved on).
    auto commit = head == 0 ? store.CommitCloud(ctx.job.map, 0, out.lifelong_map, meta, out.delta_map.Filter(removed_mask),
                                                out.lifelong_map.Filter(added_mask))
                            : store.CommitRegion(ctx.job.map, region_read, out.lifelong_map, meta,
                                                 out.delta_map.Filter(removed_mask), out.lifelong_map.Filter(added_mask));
    if (!commit.ok() && commit.status().code() == StatusCode::kFailedPrecondition) {
      // A tile we read moved on while we ran: keep the alignment, redo persistence/change/update
      // on the new head.
      if (head != 0) params.T_map_session = out.report.T_map_session;
      ctx.result["redone_on_new_head"] = ctx.result.value("redone_on_new_head", 0) + 1;
      ctx.result["redo_reason"] = commit.status().message();
      continue;
    }
    if (!commit.ok() && commit.status().code() == StatusCode::kAlreadyExists) {
      // Several nodes: this job's lease expired while it ran (a stalled node) and the node that
      // took it over committed first; the database refused a second version of the job.
      MAPKEEP_ASSIGN_OR_RETURN(uint32_t theirs, b.VersionOfJob(ctx.job.map, ctx.job.id));
      if (theirs == 0) return commit.status();
      ctx.version = theirs;
      ctx.result["recovered_commit"] = true;
      return Status::Ok();
    }
    if (!commit.ok()) return commit.status();
    ctx.version = commit->version;
    // The evidence of this session for the next ones, appended to the newest history below the
    // new version (other jobs' regions may have committed since this one read; best effort: the
    // version is committed).
    std::optional<std::vector<uint8_t>> newest;
    if (ctx.version > 1) newest = LoadHistoryBytes(store, ctx.job.map, ctx.version - 1);
    auto hist_bytes = pipeline::AppendHistoryEvidence(newest ? std::span<const uint8_t>(*newest) : std::span<const uint8_t>(),
                                                      history_in, history_out);
    const std::string time_doc = nlohmann::json{{"session_start_s", *session.start_time_s}}.dump();
    Status a1 = hist_bytes.ok() ? store.PutAttachment(ctx.job.map, ctx.version, kHistoryAttachment, *hist_bytes)
                                : hist_bytes.status();
    Status a2 = store.PutAttachment(ctx.job.map, ctx.version, kTimeAttachment,
                                    std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(time_doc.data()),
                                                             time_doc.size()));
    // The session's sight lines joined to the newest stored ones that take them (the join checks
    // them; the stored views are not decoded).
    const size_t sight_views = out.sight_lines.num_scans();
    Result<std::vector<uint8_t>> sight_bytes = Status::Internal("sight lines not joined");
    const bool joined = ctx.version > 1 &&
                        NewestAttachment(store, ctx.job.map, ctx.version - 1, kSightAttachment,
                                         [&](const std::vector<uint8_t>& stored) {
                                           sight_bytes = change::ScanViews::AppendSerialized(
                                               stored.data(), stored.size(), out.sight_lines, params.sight_line_spacing_m);
                                           return sight_bytes.ok();
                                         });
    if (!joined)
      sight_bytes = change::ScanViews::AppendSerialized(nullptr, 0, std::move(out.sight_lines), params.sight_line_spacing_m);
    Status a3 = sight_bytes.ok() ? store.PutAttachment(ctx.job.map, ctx.version, kSightAttachment, *sight_bytes)
                                 : sight_bytes.status();
    if (sight_bytes.ok()) ctx.result["sight_line_bytes"] = sight_bytes->size();
    ctx.result["sight_lines_added"] = sight_views;
    if (!a1.ok() || !a2.ok() || !a3.ok()) ctx.result["attachment_error"] = (!a1.ok() ? a1 : !a2.ok() ? a2 : a3).ToString();
    ctx.result["version"] = ctx.version;
    if (head == 0) ctx.result["first_version"] = true;
    ctx.result["history_cells"] = history_out.num_cells();
    ctx.result["lifelong_points"] = out.report.lifelong_points;
    ctx.result["delta_points"] = out.report.delta_points;
    ctx.result["tiles_changed"] = commit->tiles_changed;
    ctx.result["seconds"] = out.report.total_seconds;
    ctx.result["alignment_path"] = out.report.alignment.path;
    if (out.report.locate.tried) {
      ctx.result["located"] = out.report.locate.accepted;
      ctx.result["locate_seconds"] = out.report.locate.seconds;
    }
    ctx.Progress("commit", 1.0);
    return Status::Ok();
  }
  return Status::FailedPrecondition("the map's head kept moving: gave up after 5 attempts");
}
#endif

}  // namespace

storage::MapStore* StoreOf(Backend* backend) {
  auto* sb = dynamic_cast<StoreBackend*>(backend);
  return sb ? &sb->store() : nullptr;
}

#ifdef MAPKEEP_DAEMON_HAVE_PIPELINE
bool HavePipelineRunner() { return true; }
Result<JobRunner> MakePipelineRunner(const nlohmann::json& cfg, Backend* backend) {
  auto* sb = dynamic_cast<StoreBackend*>(backend);
  if (!sb) return Status::Unsupported("pipeline runner needs the map store backend");
  pipeline::ProcessParams params;
  if (cfg.contains("detector") && cfg["detector"].is_string()) {
    MAPKEEP_ASSIGN_OR_RETURN(params.detector, pipeline::ParseDetector(cfg["detector"].get<std::string>()));
  }
  if (cfg.contains("num_threads") && cfg["num_threads"].is_number_integer()) params.num_threads = cfg["num_threads"].get<int>();
  if (cfg.contains("stream_chunk_points") && cfg["stream_chunk_points"].is_number_unsigned())
    params.stream_chunk_points = cfg["stream_chunk_points"].get<size_t>();
  return JobRunner([sb, params](JobContext& ctx) { return RunPipelineJob(ctx, *sb, params); });
}
#endif

Result<std::unique_ptr<Backend>> OpenStoreBackend(const std::string& dir, const nlohmann::json&) {
  MAPKEEP_ASSIGN_OR_RETURN(auto store, storage::MapStore::Open(dir));
  return std::unique_ptr<Backend>(new StoreBackend(std::move(store)));
}

Result<std::unique_ptr<Backend>> OpenPostgresBackend(const ServerConfig& config) {
  storage::StoreOptions o;
  o.postgres_conninfo = config.postgres.conninfo;
  o.postgres.node_id = config.postgres.node;
  if (o.postgres.node_id.empty()) {
    char host[256] = {0};
    if (gethostname(host, sizeof(host) - 1) != 0) std::strcpy(host, "node");
    o.postgres.node_id = std::string(host) + " " + config.frontend_endpoint;
  }
  o.postgres.lease_s = config.postgres.lease_s;
  o.postgres.max_connections = config.workers * 2 + 4;  // workers, their heartbeats, the frontend, the web page
  MAPKEEP_ASSIGN_OR_RETURN(auto store, storage::MapStore::Open(config.blobs, o));
  std::error_code ec;
  std::filesystem::create_directories(config.store + "/tmp", ec);
  if (ec) return Status::IoError(config.store + ": cannot create this node's directory: " + ec.message());
  return std::unique_ptr<Backend>(new StoreBackend(std::move(store), config.store));
}

}  // namespace mapkeep::daemon
