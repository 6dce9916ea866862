#include "core/pipeline/process.h"

#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstring>
#include <filesystem>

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
    io::ReadReport rep;
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud scan, io::LoadScan(session, i, &rep));
    in.points_read += rep.points_in_file;
    in.dropped_invalid += rep.dropped_non_finite;
    in.dropped_invalid += FilterRange(scan, Eigen::Vector3f::Zero(), params);
    if (params.voxel_size_m > 0) scan = VoxelDownsample(scan, params.voxel_size_m);
    scan.scan_index.assign(scan.size(), static_cast<uint32_t>(i));
    TransformInPlace(scan, session.T_session_scan[i]);
    in.cloud.Append(scan);
  }
  return in;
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
  change::ScanViewParams vp = params.views;
  if (vp.num_threads == 0) vp.num_threads = params.num_threads;
  MAPKEEP_ASSIGN_OR_RETURN(sm.views, change::BuildScanViews(sm.cloud_map.points, sm.cloud_map.scan_index, origins, vp));
  return sm;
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
  persistence::PersistenceParams pp = params.persistence;
  if (pp.num_threads == 0) pp.num_threads = params.num_threads;
  MAPKEEP_ASSIGN_OR_RETURN(persistence::PersistenceResult result, persistence::RunPersistence(in, pp));
  if (params.history_out) {
    *params.history_out = params.history ? *params.history : persistence::PersistenceHistory();
    persistence::UpdateHistory(in, result, *params.history_out);
  }
  return result;
}

Result<ChangeOutput> ChangeAndUpdateStage(const PointCloud& static_prior,
                                          const PointCloud& static_session,
                                          const SessionMap& session, const ProcessParams& params,
                                          const change::ScanViews* prior_views) {
  const change::ObservedRegion prior_observed = change::ObservedRegion::FromFootprint(
      change::Footprint2D(static_prior.points, params.prior_footprint_cell_m, params.prior_footprint_dilate_cells));
  ChangeOutput out;
  change::MapUpdate update;
  if (params.detector == Detector::kVoxel) {
    change::VoxelChangeParams vp = params.voxel;
    if (vp.num_threads == 0) vp.num_threads = params.num_threads;
    MAPKEEP_ASSIGN_OR_RETURN(change::VoxelChangeResult ch,
                             change::DetectVoxelChanges(static_prior, static_session, session.observed,
                                                        prior_observed, vp, &session.views, prior_views));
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
    out.emerging_without_prior_behind = ch.emerging_without_prior_behind;
    out.emerging_seen_free = ch.emerging_seen_free;
    out.emerging_exposed = ch.emerging_exposed;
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
  const bool prior_is_session =
      params.clean_prior_session && !prior_input.single_map && !prior_input.T_frame_scan.empty();
  if (prior_is_session) {
    tick(0.01, "prior");
    const Tick tp;
    auto c = CleanPriorSession(prior_input, params, &rep.prior_in_session_removed);
    if (!c.ok()) return Status(c.status().code(), "process: prior session: " + c.status().message());
    cleaned = std::move(c).value();
    AddTiming(rep, "prior session", tp, prior_input.cloud.size());
  }
  const MapInput& prior = prior_is_session ? cleaned : prior_input;
  // The prior's own sight lines (map frame = the prior's frame), for the change detection's
  // emerging test: built from the raw prior scans, whose beams are what the prior saw.
  change::ScanViews prior_views;
  if (prior_is_session && params.detector == Detector::kVoxel) {
    const Tick tv;
    MAPKEEP_ASSIGN_OR_RETURN(SessionMap psm, SessionInMapFrame(prior_input, Isometry3d::Identity()));
    std::vector<Eigen::Vector3f> origins(psm.T_map_scan.size());
    for (size_t i = 0; i < origins.size(); ++i) origins[i] = psm.T_map_scan[i].translation().cast<float>();
    change::ScanViewParams vp = params.views;
    if (vp.num_threads == 0) vp.num_threads = params.num_threads;
    MAPKEEP_ASSIGN_OR_RETURN(prior_views, change::BuildScanViews(psm.cloud_map.points, psm.cloud_map.scan_index, origins, vp));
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
  if (params.keep_unobserved_prior && pr.prior_keep.size() == prior.cloud.size()) {
    std::vector<uint8_t> keep = pr.prior_keep;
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

  tick(0.75, "change");
  t = Tick();
  MAPKEEP_ASSIGN_OR_RETURN(ChangeOutput ch, ChangeAndUpdateStage(out.static_prior, out.static_session, sm, params,
                                                                        prior_views.empty() ? nullptr : &prior_views));
  AddTiming(rep, "change+update", t, out.static_prior.size() + out.static_session.size());
  rep.prior_voxel_counts = ch.prior_voxel_counts;
  rep.session_voxel_counts = ch.session_voxel_counts;
  rep.lifelong_point_counts = ch.lifelong_point_counts;
  rep.delta_point_counts = ch.delta_point_counts;
  rep.change_area_ratio = ch.change_area_ratio;
  rep.objects_completed = ch.objects_completed;
  rep.voxels_completed = ch.voxels_completed;
  rep.changed_without_sight = ch.changed_without_sight;
  rep.emerging_without_prior_behind = ch.emerging_without_prior_behind;
  rep.emerging_seen_free = ch.emerging_seen_free;
  rep.emerging_exposed = ch.emerging_exposed;
  out.lifelong_map = std::move(ch.lifelong_map);
  out.delta_map = std::move(ch.delta_map);
  rep.lifelong_points = out.lifelong_map.size();
  rep.delta_points = out.delta_map.size();

  rep.total_seconds = Since(t_all);
  rep.points_per_s = rep.total_seconds > 0 ? (rep.prior_points + rep.session_points) / rep.total_seconds : 0.0;
  rep.peak_rss_bytes = PeakRssBytes();
  tick(1.0, "done");
  return out;
}

}  // namespace mapkeep::pipeline
