// mapkeep locate --map MAP --session SESSION [--json] [--db FILE] [--no-verify]
// Where does a session start? Place recognition (DOM + heading-invariant descriptors +
// sequence matching, seed 002) proposes start poses; GICP + the alignment gate decide.
// MAP is a map file, or with --store a map name (its place database is kept as an attachment
// of the version, "place_db", built on first use).

#include <chrono>
#include <cstdio>
#include <iostream>

#include "client/cli.h"
#include "client/map_source.h"
#include "core/common/transform.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "core/place/locate.h"
#include "storage/map_store.h"
#include "storage/place_db.h"

namespace mapkeep::cli {
namespace {

struct LocateOpts {
  std::string map;
  std::string session;
  std::string version;
  std::string db_file;
  int max_scans = 40;
  bool no_verify = false;
};

std::string Fmt(double v, int prec = 3) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", prec, v);
  return buf;
}

nlohmann::json Matrix(const Isometry3d& T) {
  const auto m = ToRowMajor16(T);
  return nlohmann::json(std::vector<double>(m.begin(), m.end()));
}

// The map cloud and its place database: from the store (cached as an attachment) or a file.
Status LoadMapAndDb(const LocateOpts& o, const Globals& g, PointCloud& map, place::PlaceDatabase& db,
                    ProgressBar& bar, std::string& db_source) {
  auto progress = [&](double f) { bar.Update(0.1 + 0.4 * f, "place database"); };
  if (!g.store.empty()) {
    storage::StoreOptions so;
    so.postgres_conninfo = g.postgres;
    so.postgres.node_id = "mapkeep-cli";
    auto store = storage::MapStore::Open(g.store, so);
    if (!store.ok()) return store.status();
    uint32_t version = 0;
    if (o.version.empty()) {
      auto head = (*store)->Head(o.map);
      if (!head.ok()) return head.status();
      version = *head;
    } else {
      auto v = (*store)->ResolveVersion(o.map, o.version);
      if (!v.ok()) return v.status();
      version = *v;
    }
    auto cloud = (*store)->ReadVersion(o.map, version);
    if (!cloud.ok()) return cloud.status();
    map = std::move(*cloud);
    auto stored = storage::LoadOrBuildPlaceDb(**store, o.map, version, map, place::PlaceDbParams{}, progress);
    db = std::move(stored.db);
    db_source = std::move(stored.source);
    return Status::Ok();
  }
  auto cloud = io::ReadCloud(o.map);
  if (!cloud.ok()) return cloud.status();
  map = std::move(*cloud);
  if (!o.db_file.empty()) {
    auto bytes = io::ReadFileBytes(o.db_file);
    if (bytes.ok()) {
      auto parsed = place::PlaceDatabase::Deserialize(*bytes);
      if (!parsed.ok()) return parsed.status().WithContext(o.db_file);
      db = std::move(*parsed);
      db_source = o.db_file;
      return Status::Ok();
    }
  }
  db = place::PlaceDatabase::Build(map, place::PlaceDbParams{}, progress);
  db_source = "built from " + o.map;
  if (!o.db_file.empty()) {
    const auto ser = db.Serialize();
    MAPKEEP_RETURN_IF_ERROR(io::WriteFileAtomic(o.db_file, ser.data(), ser.size()));
    db_source += " (saved to " + o.db_file + ")";
  }
  return Status::Ok();
}

int RunLocate(const LocateOpts& o, const Globals& g) {
  ProgressBar bar(g, "locate");
  bar.Update(0.0, "loading session");
  auto session = io::OpenSession(o.session);
  if (!session.ok()) return PrintError(g, session.status());
  if (session->single_map || session->num_scans() == 0)
    return PrintError(g, Status::InvalidArgument(o.session +
                                                 ": locate needs a session of scans with poses "
                                                 "(a single map file has no trajectory to match)"));
  const size_t n = std::min<size_t>(session->num_scans(), static_cast<size_t>(std::max(1, o.max_scans)));
  std::vector<PointCloud> scans;
  for (size_t i = 0; i < n; ++i) {
    auto s = io::LoadScan(*session, i);
    if (!s.ok()) return PrintError(g, s.status());
    scans.push_back(std::move(*s));
  }
  std::vector<Isometry3d> poses(session->T_session_scan.begin(), session->T_session_scan.begin() + n);
  PointCloud map;
  place::PlaceDatabase db;
  std::string db_source;
  const auto t0 = std::chrono::steady_clock::now();
  Status st = LoadMapAndDb(o, g, map, db, bar, db_source);
  if (!st.ok()) return PrintError(g, st);
  const double db_time = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  bar.Update(0.55, "matching");
  place::LocateVerifyParams params;
  if (o.no_verify) params.max_verified = 0;
  auto r = place::LocateAndVerify(map, db, scans, poses, params);
  bar.Finish();
  if (!r.ok()) return PrintError(g, r.status());

  if (g.json) {
    nlohmann::json j;
    j["session"] = o.session;
    j["map"] = o.map;
    j["place_database"] = {{"places", db.places().size()}, {"source", db_source}, {"seconds", db_time}};
    j["keyframes"] = r->keyframes;
    j["accepted"] = r->accepted();
    j["place_seconds"] = r->place_time_s;
    j["verify_seconds"] = r->verify_time_s;
    nlohmann::json cands = nlohmann::json::array();
    for (const auto& c : r->candidates) {
      nlohmann::json cj = {{"T_map_session_guess", Matrix(c.candidate.T_map_session)},
                           {"score", c.candidate.score},
                           {"matched_keyframes", c.candidate.matched_keyframes},
                           {"verified", c.tried}};
      if (c.tried) {
        cj["screen_share"] = c.screen_score;
        cj["refined"] = c.refined;
      }
      if (c.tried)
        cj["alignment"] = {{"accepted", c.alignment.accepted},
                           {"T_map_session", Matrix(c.alignment.T_map_session)},
                           {"inlier_ratio", c.alignment.inlier_ratio},
                           {"rmse_m", c.alignment.rmse_m},
                           {"overlap", c.alignment.overlap},
                           {"rejection_reason", c.alignment.rejection_reason}};
      cands.push_back(cj);
    }
    j["candidates"] = cands;
    if (r->accepted()) j["T_map_session"] = Matrix(r->alignment()->T_map_session);
    PrintJson(j);
    return r->accepted() || o.no_verify ? 0 : 3;
  }
  std::cout << "place database: " << db.places().size() << " places (" << db_source << ", " << Fmt(db_time, 2)
            << " s)\nkeyframes: " << r->keyframes << "  matching " << Fmt(r->place_time_s, 2) << " s, verification "
            << Fmt(r->verify_time_s, 2) << " s\n\n";
  Table t({"#", "x", "y", "yaw_deg", "score", "screen", "refined", "inliers", "rmse_m", "result"});
  for (size_t i = 0; i < r->candidates.size(); ++i) {
    const auto& c = r->candidates[i];
    const Isometry3d& T = c.tried ? c.alignment.T_map_session : c.candidate.T_map_session;
    t.Row({std::to_string(i + 1), Fmt(T.translation().x(), 2), Fmt(T.translation().y(), 2),
           Fmt(YawOf(T) * 180.0 / M_PI, 1), Fmt(c.candidate.score), c.tried ? Fmt(c.screen_score, 2) : "-",
           c.refined ? "yes" : "no", c.refined ? Fmt(c.alignment.inlier_ratio, 2) : "-",
           c.refined ? Fmt(c.alignment.rmse_m, 3) : "-",
           !c.tried ? "" : (c.alignment.accepted ? "ACCEPTED" : c.alignment.rejection_reason)});
  }
  t.Print();
  if (r->accepted()) {
    std::cout << "\nT_map_session = " << ToString(r->alignment()->T_map_session) << "\n";
    return 0;
  }
  std::cout << "\nno candidate passed the alignment gate: the session could not be placed in this map\n";
  return o.no_verify ? 0 : 3;
}

void Setup(CLI::App& app, Globals& g) {
  auto o = std::make_shared<LocateOpts>();
  auto* cmd = app.add_subcommand("locate", "find where a session starts in a map (no initial guess needed)");
  cmd->add_option("--map", o->map, "map file, session directory, store:NAME[@VERSION], or a map name with --store")->required();
  cmd->add_option("--session", o->session, "session directory (scans + poses)")->required();
  cmd->add_option("--version", o->version, "map version or tag (with --store; default head)");
  cmd->add_option("--db", o->db_file, "place database file: read if present, else built and saved there");
  cmd->add_option("--max-scans", o->max_scans, "scans of the session used (its first N)");
  cmd->add_flag("--no-verify", o->no_verify, "only list place-recognition candidates");
  cmd->add_flag("--json", g.json, "machine-readable output");
  cmd->callback([o, &g] {
    auto r = *o;
    std::vector<MapSource> keep;  // store:NAME[@VERSION] exports live until the command ends
    auto ref = ParseStoreRef(r.map);
    if (!ref.ok()) Exit(PrintError(g, ref.status()));
    if (*ref && !g.store.empty()) {  // the store path of --map NAME (keeps its place database)
      r.map = (*ref)->map;
      if (!(*ref)->version.empty()) r.version = (*ref)->version;
    } else if (*ref || g.store.empty()) {
      ResolveOrExit(g, &r.map, "--map", &keep);
    }
    ResolveOrExit(g, &r.session, "--session", &keep);
    Exit(RunLocate(r, g));
  });
}

const Registration kReg("locate", Setup);

}  // namespace
}  // namespace mapkeep::cli
