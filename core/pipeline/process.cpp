#include "core/pipeline/process.h"

#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <unordered_map>
#include <unordered_set>

#include "core/common/voxel_hash.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"

namespace mapkeep::pipeline {

namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// Wall and process CPU time at a stage's start (CPU / wall of a stage = cores it kept busy).
struct Tick {
  Clock::time_point wall = Clock::now();
  std::clock_t cpu = std::clock();
};

void AddTiming(ProcessReport& rep, const char* stage, const Tick& t0, size_t points) {
  const double s = Since(t0.wall);
  const double cpu = static_cast<double>(std::clock() - t0.cpu) / CLOCKS_PER_SEC;
  rep.timings.push_back({stage, s, points, s > 0 ? points / s : 0.0, cpu});
}

// The cluster decisions and removals of the persistence stage, into the report.
void ReportPersistence(ProcessReport& rep, const persistence::PersistenceResult& pr) {
  rep.clusters = pr.clusters;
  rep.dynamic_removed = pr.num_dynamic_free_space;
  rep.moving_class_removed = pr.num_moving_class;
  rep.isolated_movable_removed = pr.num_isolated_movable;
  rep.dynamic_restored = pr.num_restored_dynamic;
  rep.prior_quasi_static_removed = pr.prior_quasi_static_points;
  rep.session_quasi_static_removed = pr.session_quasi_static_points;
}

// Drops non-finite points and points outside the range limits (range from `origin`).
size_t FilterRange(PointCloud& c, const Eigen::Vector3f& origin, const IngestParams& p) {
  const float min2 = p.min_range_m * p.min_range_m;
  const float max2 = p.max_range_m > 0 ? p.max_range_m * p.max_range_m : std::numeric_limits<float>::infinity();
  std::vector<uint8_t> keep(c.size());
  size_t dropped = 0;
  for (size_t i = 0; i < c.size(); ++i) {
    const Eigen::Vector3f& q = c.points[i];
    const float r2 = (q - origin).squaredNorm();
    keep[i] = q.allFinite() && r2 >= min2 && r2 <= max2;
    dropped += !keep[i];
  }
  if (dropped) c = c.Filter(keep);
  return dropped;
}

// Scan i of a session directory as the pipeline ingests it: range-filtered, voxel-filtered
// (IngestParams), scan_index = i, in the session frame.
Result<PointCloud> IngestScan(const io::Session& session, size_t i, const IngestParams& params, size_t* read,
                              size_t* dropped) {
  io::ReadReport rep;
  MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, io::LoadScan(session, i, &rep));
  *read += rep.points_in_file;
  *dropped += rep.dropped_non_finite;
  *dropped += FilterRange(scan, Eigen::Vector3f::Zero(), params);
  if (params.voxel_size_m > 0) scan = VoxelDownsample(scan, params.voxel_size_m);
  scan.scan_index.assign(scan.size(), static_cast<uint32_t>(i));
  TransformInPlace(scan, session.T_session_scan[i]);
  return scan;
}

}  // namespace

const char* DetectorName(Detector d) { return d == Detector::kImage ? "image" : "voxel"; }
Result<Detector> ParseDetector(const std::string& name) {
  if (name == "voxel") return Detector::kVoxel;
  if (name == "image") return Detector::kImage;
  return Status::InvalidArgument("unknown change detector '" + name + "' (expected voxel or image)");
}

size_t PeakRssBytes() {
  std::FILE* f = std::fopen("/proc/self/status", "r");
  if (!f) return 0;
  char line[256];
  size_t kb = 0;
  while (std::fgets(line, sizeof line, f))
    if (std::strncmp(line, "VmHWM:", 6) == 0) {
      kb = std::strtoull(line + 6, nullptr, 10);
      break;
    }
  std::fclose(f);
  return kb * 1024;
}

Result<double> ParseIsoTimeS(const std::string& t) {
  int Y = 0, M = 0, D = 0, h = 0, m = 0;
  double sec = 0.0;
  size_t i = 0;
  auto num = [&](int digits, int& out) {
    if (i + digits > t.size()) return false;
    out = 0;
    for (int k = 0; k < digits; ++k, ++i) {
      if (t[i] < '0' || t[i] > '9') return false;
      out = out * 10 + (t[i] - '0');
    }
    return true;
  };
  auto bad = [&]() { return Status::InvalidArgument("not an ISO-8601 time: '" + t + "'"); };
  if (!num(4, Y) || i >= t.size() || t[i++] != '-' || !num(2, M) || i >= t.size() || t[i++] != '-' || !num(2, D))
    return bad();
  if (M < 1 || M > 12 || D < 1 || D > 31) return bad();
  if (i < t.size() && (t[i] == 'T' || t[i] == ' ')) {
    ++i;
    if (!num(2, h) || i >= t.size() || t[i++] != ':' || !num(2, m)) return bad();
    if (i < t.size() && t[i] == ':') {
      ++i;
      int s = 0;
      if (!num(2, s)) return bad();
      sec = s;
      if (i < t.size() && (t[i] == '.' || t[i] == ',')) {
        ++i;
        double f = 0.1;
        while (i < t.size() && t[i] >= '0' && t[i] <= '9') sec += f * (t[i++] - '0'), f *= 0.1;
      }
    }
    if (h > 23 || m > 59 || sec >= 61) return bad();
  }
  double offset_s = 0.0;
  if (i < t.size()) {
    if (t[i] == 'Z') {
      ++i;
    } else if (t[i] == '+' || t[i] == '-') {
      const int sign = t[i++] == '+' ? 1 : -1;
      int oh = 0, om = 0;
      if (!num(2, oh)) return bad();
      if (i < t.size() && t[i] == ':') ++i;
      if (i < t.size() && !num(2, om)) return bad();
      offset_s = sign * (oh * 3600.0 + om * 60.0);
    }
  }
  if (i != t.size()) return bad();
  // Days from the civil date (H. Hinnant's algorithm), proleptic Gregorian.
  const int y = Y - (M <= 2);
  const int era = (y >= 0 ? y : y - 399) / 400;
  const int yoe = y - era * 400;
  const int doy = (153 * (M + (M > 2 ? -3 : 9)) + 2) / 5 + D - 1;
  const int doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  const double days = double(era) * 146097 + doe - 719468;
  return days * 86400.0 + h * 3600.0 + m * 60.0 + sec - offset_s;
}

MapInput MapInputFromCloud(PointCloud cloud, std::string source, std::vector<Isometry3d> T_frame_scan) {
  MapInput in;
  in.source = std::move(source);
  in.points_read = cloud.size();
  in.dropped_invalid = cloud.RemoveNonFinite();
  in.cloud = std::move(cloud);
  in.single_map = T_frame_scan.empty();
  in.T_frame_scan = std::move(T_frame_scan);
  return in;
}

Result<MapInput> LoadMapInput(const std::string& path, const IngestParams& params) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return Status::NotFound(path + ": no such file or directory");
  MapInput in;
  in.source = path;
  if (!std::filesystem::is_directory(path, ec)) {
    io::ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(in.cloud, io::ReadCloud(path, &rep));
    in.points_read = rep.points_in_file;
    in.dropped_invalid = rep.dropped_non_finite;
    in.single_map = true;
    return in;
  }
  MAPKEEP_ASSIGN_OR_RETURN(io::Session session, io::OpenSession(path));
  in.initial_guess = session.meta.initial_guess;
  if (!session.meta.started_at.empty()) {
    Result<double> t = ParseIsoTimeS(session.meta.started_at);
    if (!t.ok()) return t.status().WithContext(path + "/session.json started_at");
    in.start_time_s = *t;
  }
  if (session.single_map) {
    io::ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(in.cloud, io::ReadCloud(session.path, &rep));
    in.points_read = rep.points_in_file;
    in.dropped_invalid = rep.dropped_non_finite;
    return in;
  }
  in.single_map = false;
  in.T_frame_scan = session.T_session_scan;
  in.scan_times_s = session.scan_times_s;
  for (size_t i = 0; i < session.num_scans(); ++i) {
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, IngestScan(session, i, params, &in.points_read, &in.dropped_invalid));
    in.cloud.Append(scan);
  }
  return in;
}

Result<SessionStream> OpenSessionStream(const std::string& dir, const IngestParams& params) {
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) return Status::InvalidArgument(dir + ": not a session directory");
  MAPKEEP_ASSIGN_OR_RETURN(io::Session session, io::OpenSession(dir));
  if (session.single_map) return Status::InvalidArgument(dir + ": a single-map session has no scans to stream");
  SessionStream st;
  st.header.source = dir;
  st.header.single_map = false;
  st.header.initial_guess = session.meta.initial_guess;
  if (!session.meta.started_at.empty()) {
    Result<double> t = ParseIsoTimeS(session.meta.started_at);
    if (!t.ok()) return t.status().WithContext(dir + "/session.json started_at");
    st.header.start_time_s = *t;
  }
  st.header.T_frame_scan = session.T_session_scan;
  st.header.scan_times_s = session.scan_times_s;
  auto shared = std::make_shared<const io::Session>(std::move(session));
  st.read = [shared, params](size_t first, size_t last, size_t* read, size_t* dropped) -> Result<PointCloud> {
    PointCloud out;
    size_t r = 0, d = 0;
    for (size_t i = first; i < last && i < shared->num_scans(); ++i) {
      MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, IngestScan(*shared, i, params, &r, &d));
      out.Append(scan);
    }
    if (read) *read += r;
    if (dropped) *dropped += d;
    return out;
  };
  return st;
}

SessionStream StreamOf(const MapInput& session) {
  SessionStream st;
  st.header.source = session.source;
  st.header.single_map = false;
  st.header.T_frame_scan = session.T_frame_scan;
  st.header.scan_times_s = session.scan_times_s;
  st.header.initial_guess = session.initial_guess;
  st.header.start_time_s = session.start_time_s;
  st.header.dropped_invalid = session.dropped_invalid;
  const MapInput* s = &session;
  st.read = [s](size_t first, size_t last, size_t* read, size_t*) -> Result<PointCloud> {
    const PointCloud& c = s->cloud;
    if (c.scan_index.size() != c.size())
      return Status::InvalidArgument(s->source + ": session points carry no scan index");
    std::vector<uint8_t> keep(c.size());
    size_t n = 0;
    for (size_t i = 0; i < c.size(); ++i) n += keep[i] = c.scan_index[i] >= first && c.scan_index[i] < last;
    if (read) *read += n;
    return c.Filter(keep);
  };
  return st;
}

std::vector<PointCloud> SensorFrameScans(const MapInput& session) {
  std::vector<PointCloud> scans(session.T_frame_scan.size());
  if (session.cloud.scan_index.size() != session.cloud.size()) return scans;
  std::vector<Eigen::Matrix4f> inv(scans.size());
  for (size_t i = 0; i < scans.size(); ++i) inv[i] = session.T_frame_scan[i].inverse().matrix().cast<float>();
  for (size_t i = 0; i < session.cloud.size(); ++i) {
    const uint32_t s = session.cloud.scan_index[i];
    if (s >= scans.size()) continue;
    scans[s].points.push_back((inv[s] * session.cloud.points[i].homogeneous()).head<3>());
  }
  return scans;
}

namespace {

// Place recognition for a session without any guess (ProcessParams::locate_if_no_guess).
std::optional<Isometry3d> LocateWithoutGuess(const MapInput& prior, const MapInput& session,
                                             const ProcessParams& params, LocateSummary& sum) {
  const auto t0 = Clock::now();
  if (session.single_map || session.T_frame_scan.empty()) {
    sum.note = "not tried: the session is a single map (place recognition needs its scans)";
    return std::nullopt;
  }
  sum.tried = true;
  place::PlaceDatabase built;
  const place::PlaceDatabase* db = params.place_db;
  if (!db) {
    built = place::PlaceDatabase::Build(prior.cloud, params.place_db_params);
    db = &built;
  }
  sum.places = db->places().size();
  auto r = place::LocateAndVerify(prior.cloud, *db, SensorFrameScans(session), session.T_frame_scan, params.locate);
  sum.seconds = Since(t0);
  if (!r.ok()) {
    sum.note = "refused: " + r.status().message();
    return std::nullopt;
  }
  sum.keyframes = r->keyframes;
  sum.candidates = r->candidates.size();
  if (!r->accepted()) {
    sum.note = "refused: no candidate passed screening and the gate";
    return std::nullopt;
  }
  sum.accepted = true;
  sum.accepted_rank = r->accepted_index;
  sum.screen_share = r->candidates[r->accepted_index].screen_score;
  sum.T_map_session = r->alignment()->T_map_session;
  return sum.T_map_session;
}

}  // namespace

Result<align::AlignResult> AlignStage(const MapInput& prior, const MapInput& session,
                                      const ProcessParams& params, LocateSummary* locate) {
  if (params.T_map_session) {
    align::AlignResult r;
    r.T_map_session = *params.T_map_session;
    r.accepted = true;
    r.path = "given";
    return r;
  }
  std::optional<Isometry3d> guess = session.initial_guess ? session.initial_guess : params.guess;
  align::AlignParams ap = params.align;
  if (ap.num_threads == 0) ap.num_threads = params.num_threads;
  LocateSummary sum;
  // Without a place database the global coarse search goes first (ProcessParams::
  // locate_if_no_guess); place recognition only when it is refused.
  std::optional<align::AlignResult> coarse_first;
  if (!guess && params.locate_if_no_guess && params.place_db == nullptr && !session.single_map &&
      !session.T_frame_scan.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(align::AlignResult r, align::AlignSession(prior.cloud, session.cloud, ap, std::nullopt));
    if (r.accepted) {
      sum.note = "not tried: the global coarse search placed the session";
      if (locate) *locate = sum;
      return r;
    }
    coarse_first = std::move(r);
  }
  if (!guess && params.locate_if_no_guess) guess = LocateWithoutGuess(prior, session, params, sum);
  if (locate) *locate = sum;
  if (coarse_first && !guess) return *coarse_first;  // refused by both: the coarse search's reasons
  if (coarse_first) ap.coarse_if_guess_fails = false;  // it ran already
  if (guess && params.align_prior_crop_margin_m > 0) {
    // Only the prior around the guessed session footprint (the daemon loads tiles likewise).
    Eigen::AlignedBox3f box = TransformedBox(session.cloud.Bounds(), *guess);
    const Eigen::Vector3f m = Eigen::Vector3f::Constant(params.align_prior_crop_margin_m);
    box.min() -= m;
    box.max() += m;
    std::vector<uint8_t> keep(prior.cloud.size());
    for (size_t i = 0; i < keep.size(); ++i) keep[i] = box.contains(prior.cloud.points[i]);
    const PointCloud region = prior.cloud.Filter(keep);
    if (region.size() >= 100) return align::AlignSession(region, session.cloud, ap, guess);
  }
  return align::AlignSession(prior.cloud, session.cloud, ap, guess);
}

Result<SessionMap> SessionInMapFrame(const MapInput& session, const Isometry3d& T_map_session) {
  SessionMap sm;
  sm.cloud_map = Transformed(session.cloud, T_map_session);
  sm.scan_times_s = session.scan_times_s;
  if (session.single_map || session.T_frame_scan.empty()) return sm;
  sm.T_map_scan = align::ComposeScanPoses(T_map_session, session.T_frame_scan);
  if (sm.cloud_map.scan_index.size() != sm.cloud_map.size())
    return Status::InvalidArgument(session.source + ": session points carry no scan index");
  return sm;
}

Result<SessionMap> BuildSessionMap(const MapInput& session, const Isometry3d& T_map_session,
                                   const ProcessParams& params, const std::vector<Eigen::Vector3f>* observed_at) {
  MAPKEEP_ASSIGN_OR_RETURN(SessionMap sm, SessionInMapFrame(session, T_map_session));
  if (sm.T_map_scan.empty()) {
    sm.observed = change::ObservedRegion::FromFootprint(
        change::Footprint2D(sm.cloud_map.points, params.prior_footprint_cell_m, params.prior_footprint_dilate_cells));
    return sm;
  }
  std::vector<Eigen::Vector3f> origins(sm.T_map_scan.size());
  for (size_t i = 0; i < origins.size(); ++i) origins[i] = sm.T_map_scan[i].translation().cast<float>();
  change::RayCastParams rp = params.rays;
  if (rp.num_threads == 0) rp.num_threads = params.num_threads;
  MAPKEEP_ASSIGN_OR_RETURN(
      change::ObservationGrid grid,
      observed_at ? change::CastRaysAt(sm.cloud_map.points, sm.cloud_map.scan_index, origins, *observed_at, rp)
                  : change::CastRays(sm.cloud_map.points, sm.cloud_map.scan_index, origins, rp));
  sm.observed = change::ObservedRegion::FromRays(std::move(grid));
  MAPKEEP_ASSIGN_OR_RETURN(sm.views, ViewsOfScans(sm.cloud_map, sm.T_map_scan, params));
  return sm;
}

Result<change::ScanViews> ViewsOfScans(const PointCloud& cloud_map, const std::vector<Isometry3d>& T_map_scan,
                                       const ProcessParams& params) {
  std::vector<Eigen::Vector3f> origins(T_map_scan.size());
  for (size_t i = 0; i < origins.size(); ++i) origins[i] = T_map_scan[i].translation().cast<float>();
  change::ScanViewParams vp = params.views;
  if (vp.num_threads == 0) vp.num_threads = params.num_threads;
  return change::BuildScanViews(cloud_map.points, cloud_map.scan_index, origins, vp);
}

Result<persistence::PersistenceResult> PersistenceStage(const PointCloud& prior_map,
                                                        const SessionMap& session,
                                                        const ProcessParams& params) {
  persistence::PersistenceInput in;
  in.prior_map = &prior_map;
  in.prior_time_s = params.prior_time_s;
  in.session_map = &session.cloud_map;
  in.T_map_scan = session.T_map_scan;
  in.scan_times_s = session.scan_times_s;
  in.session_start_s = params.session_start_s;
  in.history = params.history;
  in.registration_sigma_m = params.registration_sigma_m;
  in.registration_sigma_deg = params.registration_sigma_deg;
  persistence::PersistenceParams pp = params.persistence;
  if (pp.num_threads == 0) pp.num_threads = params.num_threads;
  MAPKEEP_ASSIGN_OR_RETURN(persistence::PersistenceResult result, persistence::RunPersistence(in, pp));
  if (params.history_out) {
    *params.history_out = params.history ? *params.history : persistence::PersistenceHistory();
    persistence::UpdateHistory(in, result, *params.history_out);
  }
  return result;
}

std::vector<uint8_t> ConfirmedPriorPoints(const persistence::PersistenceResult& result) {
  std::vector<uint8_t> confirmed(result.prior_cluster.size(), 0);
  for (size_t i = 0; i < confirmed.size(); ++i) {
    const int32_t c = result.prior_cluster[i];
    if (c < 0 || static_cast<size_t>(c) >= result.clusters.size()) continue;
    const persistence::ClusterReport& cl = result.clusters[static_cast<size_t>(c)];
    confirmed[i] = cl.in_prior && cl.mpe_state == 1 && cl.associated >= 0;
  }
  return confirmed;
}

Result<ChangeOutput> ChangeAndUpdateStage(const PointCloud& static_prior,
                                          const PointCloud& static_session,
                                          const SessionMap& session, const ProcessParams& params,
                                          const change::ScanViews* prior_views,
                                          const std::vector<uint8_t>* prior_confirmed) {
  const change::ObservedRegion prior_observed = change::ObservedRegion::FromFootprint(
      change::Footprint2D(static_prior.points, params.prior_footprint_cell_m, params.prior_footprint_dilate_cells));
  ChangeOutput out;
  change::MapUpdate update;
  if (params.detector == Detector::kVoxel) {
    change::VoxelChangeParams vp = params.voxel;
    if (vp.num_threads == 0) vp.num_threads = params.num_threads;
    MAPKEEP_ASSIGN_OR_RETURN(change::VoxelChangeResult ch,
                             change::DetectVoxelChanges(static_prior, static_session, session.observed,
                                                        prior_observed, vp, &session.views, prior_views,
                                                        prior_confirmed));
    out.prior_voxel_counts = ch.prior_voxel_counts;
    out.session_voxel_counts = ch.session_voxel_counts;
    // CAR for the voxel detector: changed voxels / overlap voxels.
    const auto ob = static_cast<size_t>(ChangeClass::kObsolete), em = static_cast<size_t>(ChangeClass::kEmerging),
               co = static_cast<size_t>(ChangeClass::kCoExisting);
    const double changed = double(ch.prior_voxel_counts[ob] + ch.session_voxel_counts[em]);
    const double overlap = changed + ch.prior_voxel_counts[co] + ch.session_voxel_counts[co];
    out.change_area_ratio = overlap > 0 ? changed / overlap : 0.0;
    out.objects_completed = ch.objects_completed;
    out.voxels_completed = ch.voxels_completed;
    out.changed_without_sight = ch.candidates_without_sight;
    out.band_seen_through = ch.band_seen_through;
    out.emerging_without_prior_behind = ch.emerging_without_prior_behind;
    out.emerging_seen_free = ch.emerging_seen_free;
    out.emerging_exposed = ch.emerging_exposed;
    out.emerging_by_object = ch.emerging_by_object;
    MAPKEEP_ASSIGN_OR_RETURN(update, change::UpdateMap(static_prior, static_session, ch, vp));
  } else {
    MAPKEEP_ASSIGN_OR_RETURN(change::ImageChangeResult ch,
                             change::DetectImageChanges(static_prior, static_session, session.observed,
                                                        prior_observed, params.image));
    out.change_area_ratio = ch.change_area_ratio;
    for (uint8_t c : ch.prior_class) ++out.prior_voxel_counts[c];     // per point for images
    for (uint8_t c : ch.session_class) ++out.session_voxel_counts[c];
    MAPKEEP_ASSIGN_OR_RETURN(update, change::UpdateMapFromImage(static_prior, static_session, ch));
  }
  out.lifelong_map = std::move(update.lifelong_map);
  out.delta_map = std::move(update.delta_map);
  out.lifelong_point_counts = update.lifelong_point_counts;
  out.delta_point_counts = update.delta_point_counts;
  return out;
}

Result<ProcessOutput> FirstSession(const MapInput& session, const ProcessParams& params,
                                   const ProgressFn& progress) {
  auto tick = [&](double f, const char* stage) {
    if (progress) progress(f, stage);
  };
  const auto t_all = Clock::now();
  if (session.cloud.empty()) return Status::InvalidArgument("first session: " + session.source + " has no points");
  if (std::string e = session.cloud.Validate(); !e.empty()) return Status::InvalidArgument("first session: " + e);
  ProcessOutput out;
  ProcessReport& rep = out.report;
  rep.detector = "none";
  rep.session_points = session.cloud.size();
  rep.T_map_session = params.T_map_session ? *params.T_map_session
                                           : session.initial_guess.value_or(Isometry3d::Identity());
  rep.alignment.T_map_session = rep.T_map_session;
  rep.alignment.accepted = true;
  rep.alignment.path = "first session";
  tick(0.1, "session map");
  Tick t;
  // Persistence needs the scans in the map frame; the observed region and the sight lines serve
  // the change detection against a prior, which a first session has not.
  MAPKEEP_ASSIGN_OR_RETURN(SessionMap sm, SessionInMapFrame(session, rep.T_map_session));
  AddTiming(rep, "session map", t, session.cloud.size());
  rep.session_observed_region = "none";
  if (!sm.T_map_scan.empty()) {
    tick(0.5, "persistence");
    t = Tick();
    PointCloud empty_prior;
    ProcessParams p = params;
    if (p.times_from_inputs && session.start_time_s && p.session_start_s == 0.0) {
      p.session_start_s = *session.start_time_s;
      p.prior_time_s = *session.start_time_s;
    }
    rep.prior_time_s = p.prior_time_s;
    rep.session_start_s = p.session_start_s;
    MAPKEEP_ASSIGN_OR_RETURN(persistence::PersistenceResult pr, PersistenceStage(empty_prior, sm, p));
    AddTiming(rep, "persistence", t, session.cloud.size());
    ReportPersistence(rep, pr);
    out.static_session = std::move(pr.static_session);
    if (params.output_sight_lines) {
      t = Tick();
      MAPKEEP_ASSIGN_OR_RETURN(change::ScanViews views, ViewsOfScans(sm.cloud_map, sm.T_map_scan, params));
      MAPKEEP_RETURN_IF_ERROR(out.sight_lines.AppendThinned(std::move(views), params.sight_line_spacing_m));
      AddTiming(rep, "sight lines", t, session.cloud.size());
    }
  } else {
    out.static_session = std::move(sm.cloud_map);
  }
  out.static_session.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  rep.static_session_points = out.static_session.size();
  out.lifelong_map = out.static_session;
  out.lifelong_map.change.assign(out.lifelong_map.size(), static_cast<uint8_t>(ChangeClass::kNewlyExplored));
  rep.lifelong_point_counts[static_cast<size_t>(ChangeClass::kNewlyExplored)] = out.lifelong_map.size();
  rep.lifelong_points = out.lifelong_map.size();
  rep.total_seconds = Since(t_all);
  rep.points_per_s = rep.total_seconds > 0 ? rep.session_points / rep.total_seconds : 0.0;
  rep.peak_rss_bytes = PeakRssBytes();
  tick(1.0, "done");
  return out;
}

Result<MapInput> CleanPriorSession(const MapInput& prior, const ProcessParams& params,
                                   size_t* removed) {
  ProcessParams p = params;
  p.T_map_session = Isometry3d::Identity();  // the prior's frame is the map frame
  p.history = nullptr;
  p.history_out = nullptr;
  p.output_sight_lines = false;  // RunProcess builds the prior's views itself
  MAPKEEP_ASSIGN_OR_RETURN(ProcessOutput first, FirstSession(prior, p));
  MapInput out;
  out.source = prior.source;
  out.single_map = true;
  out.cloud = std::move(first.static_session);
  out.points_read = prior.points_read;
  out.dropped_invalid = prior.dropped_invalid;
  out.start_time_s = prior.start_time_s;
  if (removed) *removed = prior.cloud.size() - out.cloud.size();
  return out;
}

namespace {

// The prior session cleaned of its own moving objects (CleanPriorSession), timed in `rep`.
Result<MapInput> CleanedPrior(const MapInput& prior_input, const ProcessParams& params, ProcessReport& rep) {
  const Tick tp;
  auto c = CleanPriorSession(prior_input, params, &rep.prior_in_session_removed);
  if (!c.ok()) return Status(c.status().code(), "process: prior session: " + c.status().message());
  AddTiming(rep, "prior session", tp, prior_input.cloud.size());
  return c;
}

}  // namespace

Result<ProcessOutput> RunProcess(const MapInput& prior_input, const MapInput& session,
                                 const ProcessParams& params, const ProgressFn& progress) {
  auto tick = [&](double f, const char* stage) {
    if (progress) progress(f, stage);
  };
  const auto t_all = Clock::now();
  ProcessOutput out;
  ProcessReport& rep = out.report;
  rep.detector = DetectorName(params.detector);
  rep.prior_points = prior_input.cloud.size();
  rep.session_points = session.cloud.size();
  if (prior_input.cloud.empty())
    return Status::InvalidArgument("process: the prior " + prior_input.source + " has no points");
  if (session.cloud.empty()) return Status::InvalidArgument("process: the session " + session.source + " has no points");
  if (std::string e = prior_input.cloud.Validate(); !e.empty()) return Status::InvalidArgument("process: prior: " + e);
  if (std::string e = session.cloud.Validate(); !e.empty()) return Status::InvalidArgument("process: session: " + e);

  // A prior of scans is a raw session: its own moving objects go before it serves as the map
  // (issue 21), exactly as the first session of a map in mapkeepd (FirstSession).
  MapInput cleaned;
  const bool prior_is_session = params.clean_prior_session && !prior_input.single_map && !prior_input.T_frame_scan.empty();
  if (prior_is_session) {
    tick(0.01, "prior");
    MAPKEEP_ASSIGN_OR_RETURN(cleaned, CleanedPrior(prior_input, params, rep));
  }
  const MapInput& prior = prior_is_session ? cleaned : prior_input;
  // The prior's own sight lines (map frame = the prior's frame), for the change detection's
  // emerging test: built from the raw prior scans, whose beams are what the prior saw.
  change::ScanViews prior_views;
  if (prior_is_session && params.detector == Detector::kVoxel) {
    const Tick tv;
    // The prior's frame is the map frame: its points and scan origins as given, no copy.
    MAPKEEP_ASSIGN_OR_RETURN(prior_views, ViewsOfScans(prior_input.cloud, prior_input.T_frame_scan, params));
    AddTiming(rep, "prior views", tv, prior_input.cloud.size());
  }

  tick(0.02, "align");
  Tick t;
  MAPKEEP_ASSIGN_OR_RETURN(rep.alignment, AlignStage(prior, session, params, &rep.locate));
  AddTiming(rep, "align", t, prior.cloud.size() + session.cloud.size());
  MAPKEEP_RETURN_IF_ERROR(align::GateStatus(rep.alignment));
  rep.T_map_session = rep.alignment.T_map_session;

  tick(0.35, "session map");
  t = Tick();
  // The observed region is only ever asked at the prior's points (restoring unobserved prior
  // points below, the change detection's overlap): the rays are cast for their voxels only.
  MAPKEEP_ASSIGN_OR_RETURN(SessionMap sm, BuildSessionMap(session, rep.T_map_session, params, &prior.cloud.points));
  AddTiming(rep, "session map", t, session.cloud.size());
  rep.session_observed_region = sm.observed.KindName();

  tick(0.5, "persistence");
  t = Tick();
  ProcessParams timed = params;
  if (params.times_from_inputs && params.prior_time_s == 0.0 && params.session_start_s == 0.0 &&
      prior.start_time_s && session.start_time_s) {
    timed.prior_time_s = *prior.start_time_s;
    timed.session_start_s = *session.start_time_s;
  } else if (params.times_from_inputs && params.session_start_s == 0.0 && params.prior_time_s != 0.0 &&
             session.start_time_s) {
    timed.session_start_s = *session.start_time_s;  // prior time given, session from its started_at
  }
  rep.prior_time_s = timed.prior_time_s;
  rep.session_start_s = timed.session_start_s;
  MAPKEEP_ASSIGN_OR_RETURN(persistence::PersistenceResult pr, PersistenceStage(prior.cloud, sm, timed));
  AddTiming(rep, "persistence", t, prior.cloud.size() + session.cloud.size());
  ReportPersistence(rep, pr);
  out.static_prior = std::move(pr.static_prior);
  std::vector<uint8_t> keep = pr.prior_keep;  // which prior points static_prior holds
  if (params.keep_unobserved_prior && pr.prior_keep.size() == prior.cloud.size()) {
    // The unit of persistence evidence is the object: a prior cluster the session gave a
    // verdict on (a scan hit or saw through it, or a session cluster took its place) was seen,
    // also where the session's rays did not reach each of its points (its back, the part a
    // car re-parked 0.3 m further along its bay now hides). Only the points of clusters the
    // session did not see at all are restored.
    std::vector<uint8_t> cluster_seen(pr.clusters.size(), 0);
    for (size_t c = 0; c < pr.clusters.size(); ++c) {
      const persistence::ClusterReport& cl = pr.clusters[c];
      cluster_seen[c] = cl.in_prior && (cl.scan_hits + cl.scan_passes > 0 || cl.associated >= 0);
    }
    auto seen_object = [&](size_t i) {
      if (pr.prior_reason[i] != static_cast<uint8_t>(persistence::RemovalReason::kQuasiStatic)) return false;
      const int32_t c = i < pr.prior_cluster.size() ? pr.prior_cluster[i] : -1;
      return c >= 0 && static_cast<size_t>(c) < cluster_seen.size() && cluster_seen[static_cast<size_t>(c)];
    };
    for (size_t i = 0; i < keep.size(); ++i)
      if (!keep[i] && !seen_object(i) && !sm.observed.Contains(prior.cloud.points[i])) {
        keep[i] = 1;
        ++rep.prior_unobserved_restored;
      }
    if (rep.prior_unobserved_restored) {
      const bool had_labels = out.static_prior.has_label();
      out.static_prior = prior.cloud.Filter(keep);
      if (!had_labels) out.static_prior.label.clear();
    }
  }
  out.static_session = std::move(pr.static_session);
  rep.static_prior_points = out.static_prior.size();
  rep.static_session_points = out.static_session.size();
  std::vector<uint8_t> confirmed;  // per static_prior point
  if (keep.size() == prior.cloud.size() && pr.prior_cluster.size() == prior.cloud.size()) {
    const std::vector<uint8_t> all = ConfirmedPriorPoints(pr);
    confirmed.reserve(out.static_prior.size());
    for (size_t i = 0; i < keep.size(); ++i)
      if (keep[i]) confirmed.push_back(all[i]);
    if (confirmed.size() != out.static_prior.size()) confirmed.clear();
  }

  tick(0.75, "change");
  t = Tick();
  const change::ScanViews* step7_views = !prior_views.empty() ? &prior_views
                                         : params.prior_sight_lines && !params.prior_sight_lines->empty()
                                             ? params.prior_sight_lines
                                             : nullptr;
  MAPKEEP_ASSIGN_OR_RETURN(ChangeOutput ch, ChangeAndUpdateStage(out.static_prior, out.static_session, sm, params,
                                                                        step7_views,
                                                                        confirmed.empty() ? nullptr : &confirmed));
  AddTiming(rep, "change+update", t, out.static_prior.size() + out.static_session.size());
  rep.prior_voxel_counts = ch.prior_voxel_counts;
  rep.session_voxel_counts = ch.session_voxel_counts;
  rep.lifelong_point_counts = ch.lifelong_point_counts;
  rep.delta_point_counts = ch.delta_point_counts;
  rep.change_area_ratio = ch.change_area_ratio;
  rep.objects_completed = ch.objects_completed;
  rep.voxels_completed = ch.voxels_completed;
  rep.changed_without_sight = ch.changed_without_sight;
  rep.band_seen_through = ch.band_seen_through;
  rep.emerging_without_prior_behind = ch.emerging_without_prior_behind;
  rep.emerging_seen_free = ch.emerging_seen_free;
  rep.emerging_exposed = ch.emerging_exposed;
  rep.emerging_by_object = ch.emerging_by_object;
  out.lifelong_map = std::move(ch.lifelong_map);
  out.delta_map = std::move(ch.delta_map);
  if (params.output_sight_lines) {
    MAPKEEP_RETURN_IF_ERROR(out.sight_lines.AppendThinned(std::move(prior_views), params.sight_line_spacing_m));
    MAPKEEP_RETURN_IF_ERROR(out.sight_lines.AppendThinned(std::move(sm.views), params.sight_line_spacing_m));
  }
  rep.lifelong_points = out.lifelong_map.size();
  rep.delta_points = out.delta_map.size();

  rep.total_seconds = Since(t_all);
  rep.points_per_s = rep.total_seconds > 0 ? (rep.prior_points + rep.session_points) / rep.total_seconds : 0.0;
  rep.peak_rss_bytes = PeakRssBytes();
  tick(1.0, "done");
  return out;
}

float SummaryVoxelM(const ProcessParams& params) {
  const std::vector<float>& schedule = params.align.fine.voxel_schedule_m;
  if (schedule.empty()) return std::max(params.align.prefilter_voxel_m, 0.05f);
  return *std::min_element(schedule.begin(), schedule.end());
}

Result<StreamedSession> ReadSessionForProcess(SessionStream stream, const ProcessParams& params) {
  StreamedSession out;
  out.input = stream.header;
  out.input.cloud.Clear();
  const size_t budget = params.stream_chunk_points;
  const float v = SummaryVoxelM(params);
  PointCloud& whole = out.input.cloud;
  PointCloud pending;          // scans not yet summarised (streamed)
  size_t summary_filtered = 0;  // summary size at its last re-filtering
  auto summarise_pending = [&]() {
    if (pending.empty()) return;
    whole.Append(VoxelDownsample(pending, v));
    pending.Clear();
    if (whole.size() > 2 * summary_filtered) {  // chunks of one place overlap: merge them again
      whole = VoxelDownsample(whole, v);
      summary_filtered = whole.size();
    }
  };
  for (size_t i = 0; i < stream.num_scans(); ++i) {
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan,
                             stream.read(i, i + 1, &out.input.points_read, &out.input.dropped_invalid));
    out.scan_points.push_back(scan.size());
    out.session_points += scan.size();
    if (!out.streamed) {
      whole.Append(scan);
      if (budget > 0 && whole.size() > budget) {
        out.streamed = true;
        pending = std::move(whole);
        whole = PointCloud();
        summarise_pending();
      }
    } else {
      pending.Append(scan);
      if (pending.size() >= budget) summarise_pending();
    }
  }
  if (out.streamed) {
    summarise_pending();
    whole = VoxelDownsample(whole, v);
    out.stream = std::move(stream);
  }
  return out;
}

Result<StreamedSession> LoadSessionForProcess(const std::string& path, const ProcessParams& params) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    Result<SessionStream> st = OpenSessionStream(path, params.ingest);
    if (st.ok()) return ReadSessionForProcess(std::move(st).value(), params);
    // single-map session directories: read whole below
  }
  StreamedSession out;
  MAPKEEP_ASSIGN_OR_RETURN(out.input, LoadMapInput(path, params.ingest));
  out.session_points = out.input.cloud.size();
  return out;
}

namespace {

// Positions of prior points, exactly (the running map keeps a prior point's coordinates).
struct PositionHash {
  size_t operator()(const Eigen::Vector3f& p) const {
    uint32_t b[3];
    std::memcpy(b, p.data(), sizeof b);
    return (size_t{b[0]} * 0x9E3779B97F4A7C15ull) ^ (size_t{b[1]} * 0xC2B2AE3D27D4EB4Full) ^ (b[2] * 0x165667B19E3779F9ull);
  }
};
struct PositionEqual {
  bool operator()(const Eigen::Vector3f& a, const Eigen::Vector3f& b) const {
    return std::memcmp(a.data(), b.data(), 3 * sizeof(float)) == 0;
  }
};

// Provenance of the running map's points through the chunks, in first_seen (which no stage
// reads): a prior point keeps its own value; a point a chunk added is tagged kAdded | its change
// class at that chunk. Map versions never reach 0xFFFFFF00.
constexpr uint32_t kAdded = 0xFFFFFF00u;
constexpr uint32_t kAddedPending = 0xFFFFFFFFu;  // a chunk's session point before its class is known
bool AddedBySession(uint32_t first_seen) { return first_seen >= kAdded; }

void AddStageTimings(ProcessReport& rep, const std::vector<StageTiming>& chunk) {
  for (const StageTiming& t : chunk) {
    auto it = std::find_if(rep.timings.begin(), rep.timings.end(), [&](const StageTiming& r) { return r.stage == t.stage; });
    if (it == rep.timings.end()) {
      rep.timings.push_back(t);
      continue;
    }
    it->seconds += t.seconds;
    it->points += t.points;
    it->points_per_s = it->seconds > 0 ? it->points / it->seconds : 0.0;
    if (t.cpu_seconds >= 0 && it->cpu_seconds >= 0) it->cpu_seconds += t.cpu_seconds;
  }
}

void AddCounts(change::ClassCounts& a, const change::ClassCounts& b) {
  for (size_t i = 0; i < a.size(); ++i) a[i] += b[i];
}

}  // namespace

Result<ProcessOutput> RunProcess(const MapInput& prior_input, const StreamedSession& session,
                                 const ProcessParams& params, const ProgressFn& progress) {
  if (!session.streamed) {
    MAPKEEP_ASSIGN_OR_RETURN(ProcessOutput out, RunProcess(prior_input, session.input, params, progress));
    out.report.peak_points_held = prior_input.cloud.size() + session.input.cloud.size();
    return out;
  }
  auto tick = [&](double f, const char* stage) {
    if (progress) progress(f, stage);
  };
  const auto t_all = Clock::now();
  ProcessOutput out;
  ProcessReport& rep = out.report;
  rep.detector = DetectorName(params.detector);
  rep.prior_points = prior_input.cloud.size();
  rep.session_points = session.session_points;
  if (prior_input.cloud.empty())
    return Status::InvalidArgument("process: the prior " + prior_input.source + " has no points");
  if (session.session_points == 0 || session.input.cloud.empty())
    return Status::InvalidArgument("process: the session " + session.input.source + " has no points");
  if (std::string e = prior_input.cloud.Validate(); !e.empty()) return Status::InvalidArgument("process: prior: " + e);
  if (session.scan_points.size() != session.stream.num_scans() || !session.stream.read)
    return Status::InvalidArgument("process: the streamed session " + session.input.source + " was not read through");

  MapInput cleaned;
  const bool prior_is_session = params.clean_prior_session && !prior_input.single_map && !prior_input.T_frame_scan.empty();
  if (prior_is_session) {
    tick(0.01, "prior");
    MAPKEEP_ASSIGN_OR_RETURN(cleaned, CleanedPrior(prior_input, params, rep));
  }
  const MapInput& prior = prior_is_session ? cleaned : prior_input;

  // One alignment for the whole session, on its summary (the chunks share the session frame).
  tick(0.02, "align");
  Tick t;
  MAPKEEP_ASSIGN_OR_RETURN(rep.alignment, AlignStage(prior, session.input, params, &rep.locate));
  AddTiming(rep, "align", t, prior.cloud.size() + session.input.cloud.size());
  MAPKEEP_RETURN_IF_ERROR(align::GateStatus(rep.alignment));
  rep.T_map_session = rep.alignment.T_map_session;

  // Chunks: consecutive scans, at most stream_chunk_points points each (at least one scan).
  std::vector<std::pair<size_t, size_t>> chunks;
  const size_t budget = std::max<size_t>(params.stream_chunk_points, 1);
  for (size_t a = 0, n = 0, i = 0; i <= session.scan_points.size(); ++i) {
    const bool end = i == session.scan_points.size();
    if (end || (i > a && n + session.scan_points[i] > budget)) {
      if (i > a) chunks.push_back({a, i});
      a = i;
      n = 0;
    }
    if (!end) n += session.scan_points[i];
  }
  rep.stream_chunks = chunks.size();
  rep.stream_summary_points = session.input.cloud.size();

  MapInput map;  // the running map: the prior, then each chunk's lifelong map
  map.source = prior.source;
  map.single_map = true;
  map.cloud = prior.cloud;
  map.start_time_s = prior.start_time_s;
  const bool prior_had_first_seen = !map.cloud.first_seen.empty();
  if (!prior_had_first_seen) map.cloud.first_seen.assign(map.cloud.size(), 0);
  std::unordered_set<Eigen::Vector3f, PositionHash, PositionEqual> prior_coexisting;
  // static_prior as an unchunked run's: the prior's points that persistence kept. A chunk's
  // static prior is a subsequence of its input map; the prior points missing from it were
  // removed by that chunk's persistence (found back in the prior by position).
  std::unordered_map<Eigen::Vector3f, uint32_t, PositionHash, PositionEqual> prior_index;
  prior_index.reserve(prior.cloud.size());
  for (size_t i = 0; i < prior.cloud.size(); ++i) prior_index.emplace(prior.cloud.points[i], static_cast<uint32_t>(i));
  std::vector<uint8_t> prior_kept(prior.cloud.size(), 1);
  PointCloud delta_prior;  // prior points some chunk called obsolete
  std::optional<persistence::PersistenceHistory> history;  // this session's evidence so far
  const auto kCo = static_cast<uint8_t>(ChangeClass::kCoExisting);
  const auto kOb = static_cast<uint8_t>(ChangeClass::kObsolete);
  bool first_chunk = true;
  std::array<FieldMask, 4> fields{};  // of the first chunk's lifelong, delta, static prior, static session
  for (size_t c = 0; c < chunks.size(); ++c) {
    const auto [a, b] = chunks[c];
    tick(0.05 + 0.9 * double(c) / chunks.size(), "chunk");
    MapInput chunk;
    chunk.source = session.input.source + " scans " + std::to_string(a) + "-" + std::to_string(b - 1);
    chunk.single_map = false;
    size_t read = 0, dropped = 0;
    MAPKEEP_ASSIGN_OR_RETURN(chunk.cloud, session.stream.read(a, b, &read, &dropped));
    for (uint32_t& s : chunk.cloud.scan_index) s -= static_cast<uint32_t>(a);
    chunk.cloud.first_seen.assign(chunk.cloud.size(), kAddedPending);
    chunk.T_frame_scan.assign(session.stream.header.T_frame_scan.begin() + a,
                              session.stream.header.T_frame_scan.begin() + b);
    if (!session.stream.header.scan_times_s.empty())
      chunk.scan_times_s.assign(session.stream.header.scan_times_s.begin() + a,
                                session.stream.header.scan_times_s.begin() + b);
    chunk.start_time_s = session.stream.header.start_time_s;  // one session: one timeline
    chunk.points_read = read;
    rep.peak_points_held =
        std::max(rep.peak_points_held, map.cloud.size() + chunk.cloud.size() + session.input.cloud.size());

    ProcessParams p = params;
    p.T_map_session = rep.T_map_session;
    p.clean_prior_session = false;
    p.stream_chunk_points = 0;
    // The history's lookups take entries before the session's start only: this session's own
    // entries (chunk by chunk) are carried to the output, never used as evidence.
    persistence::PersistenceHistory chunk_history;
    if (params.history_out) {
      p.history = history ? &*history : params.history;
      p.history_out = &chunk_history;
    }
    Result<ProcessOutput> r = RunProcess(map, chunk, p);
    if (!r.ok()) return r.status().WithContext(chunk.source);
    if (params.output_sight_lines)
      MAPKEEP_RETURN_IF_ERROR(out.sight_lines.AppendThinned(std::move(r->sight_lines), params.sight_line_spacing_m));
    if (params.history_out) history = std::move(chunk_history);
    ProcessReport& cr = r->report;
    AddStageTimings(rep, cr.timings);
    rep.clusters.insert(rep.clusters.end(), cr.clusters.begin(), cr.clusters.end());
    rep.dynamic_removed += cr.dynamic_removed;
    rep.moving_class_removed += cr.moving_class_removed;
    rep.isolated_movable_removed += cr.isolated_movable_removed;
    rep.dynamic_restored += cr.dynamic_restored;
    rep.prior_quasi_static_removed += cr.prior_quasi_static_removed;
    rep.session_quasi_static_removed += cr.session_quasi_static_removed;
    rep.prior_unobserved_restored += cr.prior_unobserved_restored;
    AddCounts(rep.prior_voxel_counts, cr.prior_voxel_counts);
    AddCounts(rep.session_voxel_counts, cr.session_voxel_counts);
    rep.objects_completed += cr.objects_completed;
    rep.voxels_completed += cr.voxels_completed;
    rep.changed_without_sight += cr.changed_without_sight;
    rep.band_seen_through += cr.band_seen_through;
    rep.emerging_without_prior_behind += cr.emerging_without_prior_behind;
    if (first_chunk) {  // its prior is the prior: its outputs have the fields an unchunked run's have
      fields = {r->lifelong_map.fields(), r->delta_map.fields(), r->static_prior.fields(), r->static_session.fields()};
      rep.session_observed_region = cr.session_observed_region;
      rep.prior_time_s = cr.prior_time_s;
      rep.session_start_s = cr.session_start_s;
      first_chunk = false;
    }
    {
      const PointCloud& kept = r->static_prior;
      size_t k = 0;
      for (size_t j = 0; j < map.cloud.size(); ++j) {
        if (k < kept.size() && PositionEqual()(kept.points[k], map.cloud.points[j])) {
          ++k;
        } else if (!AddedBySession(map.cloud.first_seen[j])) {
          const auto it = prior_index.find(map.cloud.points[j]);
          if (it != prior_index.end()) prior_kept[it->second] = 0;
        }
      }
      if (k != kept.size())
        return Status::Internal(chunk.source + ": the static prior is not a subsequence of the chunk's map");
    }
    PointCloud& lifelong = r->lifelong_map;
    if (lifelong.first_seen.size() != lifelong.size() || lifelong.change.size() != lifelong.size())
      return Status::Internal(chunk.source + ": the lifelong map lost its provenance (first_seen) or change field");
    for (size_t i = 0; i < lifelong.size(); ++i) {
      uint32_t& f = lifelong.first_seen[i];
      if (f == kAddedPending) {
        f = kAdded | lifelong.change[i];
        if (i < lifelong.scan_index.size()) lifelong.scan_index[i] += static_cast<uint32_t>(a);  // the session's index
      } else if (!AddedBySession(f) && lifelong.change[i] == kCo) prior_coexisting.insert(lifelong.points[i]);
    }
    const PointCloud& delta = r->delta_map;
    std::vector<uint8_t> from_prior(delta.size(), 0);
    for (size_t i = 0; i < delta.size(); ++i) {
      const bool added = delta.first_seen.size() == delta.size() && AddedBySession(delta.first_seen[i]);
      if (!added && delta.change[i] == kOb) from_prior[i] = 1;
      if (added && delta.change[i] == kOb) ++rep.stream_session_points_removed_later;
    }
    delta_prior.Append(delta.Filter(from_prior));
    map.cloud = std::move(lifelong);
    rep.stream_map_points.push_back(map.cloud.size());
  }

  // The outputs, from the prior's point of view.
  tick(0.97, "outputs");
  t = Tick();
  PointCloud& lifelong = map.cloud;
  std::vector<uint8_t> added(lifelong.size()), emerging(lifelong.size(), 0);
  const auto kEm = static_cast<uint8_t>(ChangeClass::kEmerging);
  for (size_t i = 0; i < lifelong.size(); ++i) {
    added[i] = AddedBySession(lifelong.first_seen[i]);
    if (added[i]) lifelong.change[i] = static_cast<uint8_t>(lifelong.first_seen[i] & 0xFFu);
    else if (lifelong.change[i] != kCo && prior_coexisting.count(lifelong.points[i])) lifelong.change[i] = kCo;
    emerging[i] = added[i] && lifelong.change[i] == kEm;
  }
  prior_coexisting = {};
  const bool delta_emerging = params.detector == Detector::kVoxel && params.voxel.delta_includes_emerging;
  out.delta_map = std::move(delta_prior);
  if (delta_emerging) out.delta_map.Append(lifelong.Filter(emerging));
  prior_index = {};
  out.static_prior = prior.cloud.Filter(prior_kept);
  out.static_session = lifelong.Filter(added);
  const std::array<PointCloud*, 4> maps = {&lifelong, &out.delta_map, &out.static_prior, &out.static_session};
  for (size_t k = 0; k < maps.size(); ++k) {
    for (uint32_t& f : maps[k]->first_seen)
      if (AddedBySession(f)) f = 0;  // as an unchunked run's session points (Append's default)
    FieldMask keep = fields[k];
    if (!prior_had_first_seen) keep &= ~static_cast<FieldMask>(Field::kFirstSeen);
    maps[k]->RemoveFields(maps[k]->fields() & ~keep);
    maps[k]->AddFields(keep);
  }
  out.lifelong_map = std::move(lifelong);
  if (params.history_out) {
    *params.history_out = history ? std::move(*history)
                                  : (params.history ? *params.history : persistence::PersistenceHistory());
  }
  AddTiming(rep, "stream outputs", t, out.lifelong_map.size());
  rep.static_prior_points = out.static_prior.size();
  rep.static_session_points = out.static_session.size();
  rep.lifelong_points = out.lifelong_map.size();
  rep.delta_points = out.delta_map.size();
  rep.lifelong_point_counts = {};
  rep.delta_point_counts = {};
  for (uint8_t c : out.lifelong_map.change) ++rep.lifelong_point_counts[c];
  for (uint8_t c : out.delta_map.change) ++rep.delta_point_counts[c];
  const double ob = double(rep.prior_voxel_counts[kOb] + rep.session_voxel_counts[kEm]);
  const double ov = ob + rep.prior_voxel_counts[kCo] + rep.session_voxel_counts[kCo];
  rep.change_area_ratio = ov > 0 ? ob / ov : 0.0;
  rep.total_seconds = Since(t_all);
  rep.points_per_s = rep.total_seconds > 0 ? (rep.prior_points + rep.session_points) / rep.total_seconds : 0.0;
  rep.peak_rss_bytes = PeakRssBytes();
  tick(1.0, "done");
  return out;
}

}  // namespace mapkeep::pipeline
