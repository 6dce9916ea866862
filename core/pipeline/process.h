#pragma once
// The offline pipeline (issue 7): prior + session -> next lifelong map, as ARCHITECTURE.md's
// "one upload, end to end" without the store:
//
//   ingest -> align -> session map -> persistence -> change -> update
//
// RunProcess runs them all; each stage is also callable on its own so the daemon can run the
// same code (and redo change + update on a new head: call PersistenceStage, ChangeStage and
// UpdateStage again with the new prior and the kept SessionMap). The prior is a MapInput: read
// from a map file or a session directory (LoadMapInput), or built from store tiles
// (MapInputFromCloud: a PointCloud in the map frame, optional per-scan data).
//
// Frames: the prior's frame IS the map frame and never moves (LLMF); only T_map_session is
// estimated. Errors: Status from every stage; an alignment rejected by the quality gate is
// FailedPrecondition with the gate's reason, and the map is left untouched.
// Thread safety: pure functions of their inputs (threads used inside, see num_threads).

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/align/aligner.h"
#include "core/change/image_change.h"
#include "core/change/observation.h"
#include "core/change/voxel_change.h"
#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"
#include "core/persistence/persistence.h"
#include "core/place/locate.h"
#include "core/place/place_db.h"

namespace mapkeep::pipeline {

/// A prior or a session, as read.
struct MapInput {
  std::string source;        // file or directory ("" for in-memory)
  bool single_map = true;    // false: scans with poses
  /// All valid points in the input's own frame (prior: the map frame; session: the session
  /// frame). With scans: scan_index per point.
  PointCloud cloud;
  std::vector<Isometry3d> T_frame_scan;  // per scan (empty for a single map)
  std::vector<double> scan_times_s;      // per scan, or empty
  std::optional<Isometry3d> initial_guess;  // T_map_session from session.json (sessions only)
  size_t points_read = 0;
  size_t dropped_invalid = 0;  // non-finite or outside the range limits
  /// When the input was recorded (seconds since 1970, UTC): session.json's started_at.
  std::optional<double> start_time_s;
};

/// "YYYY-MM-DD[THH:MM[:SS[.frac]]][Z|+HH:MM|-HH:MM]" -> seconds since 1970-01-01 UTC.
Result<double> ParseIsoTimeS(const std::string& text);

struct IngestParams {
  float min_range_m = 0.5f;    // scan points closer to the sensor are dropped (self-hits)
  float max_range_m = 0.0f;    // 0 = no limit
  float voxel_size_m = 0.0f;   // accumulation voxel filter; 0 = keep every point
};

/// Reads a map file (.pcd .ply .las .bin) or a session directory.
Result<MapInput> LoadMapInput(const std::string& path, const IngestParams& params = {});

/// A session of scans read a range of scans at a time (streaming sessions, issue 22): a long
/// session is never held whole.
struct SessionStream {
  /// Everything but the points: source, single_map = false, T_frame_scan, scan_times_s,
  /// initial_guess, start_time_s (cloud empty, points_read / dropped_invalid 0).
  MapInput header;
  /// Scans [first, last) in the session frame, ingested exactly as LoadMapInput ingests them
  /// (range and voxel filter, scan_index = the scan's index in the session), in scan order.
  /// Adds the points read from the files and the points dropped to the two counters.
  std::function<Result<PointCloud>(size_t first, size_t last, size_t* points_read, size_t* dropped_invalid)> read;
  size_t num_scans() const { return header.T_frame_scan.size(); }
};
/// A session directory of scans, read lazily: one scan file in memory at a time while reading
/// (io::LoadScan). Fails for a single-map session (a map file is read whole: LoadMapInput).
Result<SessionStream> OpenSessionStream(const std::string& dir, const IngestParams& params = {});
/// A view of an in-memory session of scans (scan_index per point); `session` must outlive it.
SessionStream StreamOf(const MapInput& session);
/// An in-memory map (e.g. store tiles in the map frame), optionally with scans.
MapInput MapInputFromCloud(PointCloud cloud, std::string source = "",
                           std::vector<Isometry3d> T_frame_scan = {});

enum class Detector { kVoxel, kImage };
const char* DetectorName(Detector d);
Result<Detector> ParseDetector(const std::string& name);  // "voxel" | "image"

struct ProcessParams {
  IngestParams ingest;
  // ---- align ----
  align::AlignParams align;
  /// When set, alignment is skipped and this T_map_session is used (tests, re-processing).
  std::optional<Isometry3d> T_map_session;
  /// The guess when the session carries none (else session.json's initial_guess).
  std::optional<Isometry3d> guess;
  float align_prior_crop_margin_m = 40.0f;  // prior cropped to the guessed session box + margin
  /// No guess at all (neither session.json's initial_guess nor `guess`) and a session of
  /// scans: place recognition (core/place, issue 9) locates the session in the prior, verified
  /// by its strict gate, and the located pose is the alignment's guess. With a place database
  /// at hand (`place_db`, e.g. the store's) it runs first, and when it refuses (or the session
  /// is a single map) the alignment's global coarse search runs. Without one, the global coarse
  /// search runs first and place recognition (building the database) only when the coarse
  /// search is refused: on a 60-scan 32-beam block session the coarse path places it in 5.8 s,
  /// place recognition with its database build took 12.9 s before the same alignment (issue 22).
  bool locate_if_no_guess = true;
  /// The prior's place database (e.g. the store attachment "place_db"); built from the prior
  /// with place_db_params when null (~1.6 s for a 1.2 M-point campus).
  const place::PlaceDatabase* place_db = nullptr;
  place::PlaceDbParams place_db_params;
  place::LocateVerifyParams locate;
  // ---- persistence ----
  persistence::PersistenceParams persistence;
  /// The alignment's accuracy, for persistence's surface-motion test (PersistenceInput::
  /// registration_sigma_m): a session's map-frame translation error per horizontal axis. The
  /// fine alignment (GICP on 0.1-0.2 m voxels) landed 0.015-0.021 m from the true pose on the
  /// simulated worlds (heldout_bench, align_bench), so an object seen unmoved by two sessions
  /// looks moved by ~3 cm; re-parks of 0.3 m and more stay far above it. With GICP's robust
  /// kernel the median error fell to ~0.005 m, but 0.005 here made unmoved persistent vehicles
  /// "moved" (development seed 1, hdl64e, labelled, s2: kept 0.910 -> 0.770) for at most 0.007
  /// less residue (17 sessions, kernel on every stage then): the views' own ICP scatter, not the
  /// registration, sets this scale now. Kept.
  double registration_sigma_m = 0.02;
  /// ... and its heading error (deg; PersistenceInput::registration_sigma_deg): the rotation
  /// errors of heldout_bench's development sessions (seeds 1-15, vlp32c and hdl64e, labelled
  /// and not, 180 sessions, all accepted) have an RMS of 0.030 deg (median 0.023, max 0.095),
  /// nearly all of it about the vertical: 4 cm per axis at 80 m from the session's scans.
  double registration_sigma_deg = 0.03;
  /// The map's timeline for persistence (survival over the prior's age). When both are 0 and
  /// times_from_inputs, the inputs' start_time_s are used (a session's started_at; a prior map
  /// file has none: give prior_time_s, e.g. `mapkeep process --prior-time`). Without times the
  /// prior counts as just observed, and every quasi-static object of the session persists.
  double prior_time_s = 0.0;
  double session_start_s = 0.0;
  bool times_from_inputs = true;
  /// A session never erases what it did not see (METRICS.md 4): prior points that persistence
  /// removes (quasi-static by the survival model alone) are kept when they lie outside the
  /// session's observed region; they go once a session looks at them. Seen is decided per
  /// object: the points of a prior cluster the session gave a verdict on (scan hits or passes,
  /// or a session cluster in its place) go with it, also those its rays did not reach.
  bool keep_unobserved_prior = true;
  /// A prior given as a session of scans is cleaned of its own moving objects first
  /// (CleanPriorSession). false: it is taken as it is (a session known to hold nothing that
  /// moves; benchmarks that isolate the cleaning).
  bool clean_prior_session = true;
  const persistence::PersistenceHistory* history = nullptr;
  /// When set: receives `history` (or an empty one) updated with this session's evidence
  /// (persistence::UpdateHistory) — what the daemon stores with the new version.
  persistence::PersistenceHistory* history_out = nullptr;
  // ---- change ----
  Detector detector = Detector::kVoxel;
  change::VoxelChangeParams voxel;
  change::RayCastParams rays;            // the session's observed region (finer voxels)
  change::ScanViewParams views;          // the session's line of sight (obsolete evidence)
  change::ImageChangeParams image;
  /// The sight lines of the sessions a map prior was built from (map frame; e.g. the previous
  /// run's ProcessOutput::sight_lines, or the store's "sight_lines" attachment). With them the
  /// change detection's step 7 asks, as for a prior of scans, whether an earlier beam went
  /// through a new surface's space (emerging) or never reached it (newly explored), instead
  /// of guessing from the map's points behind it (issue 21: from the second session on, 83-96%
  /// of the wrong emerging points were standing surface no earlier session had reached).
  /// Ignored for a prior of scans (its own views are built).
  const change::ScanViews* prior_sight_lines = nullptr;
  /// Fill ProcessOutput::sight_lines for later sessions. Off by default: they hold a range
  /// image per kept scan (~0.5 MB in memory, 0.1-0.2 MB serialised for 32-64 beams).
  bool output_sight_lines = false;
  /// One view kept per this much sensor travel (ScanViews::AppendThinned). 4 m: the scan
  /// spacing at which step 7 with stored sight lines is measured (heldout_bench --spacing 4,
  /// BENCHMARK.md "Issue 21, sixteenth session"); a 10 Hz sensor moves 0.5-1.5 m per scan, and
  /// keeping every scan would make a 6,000-scan session's views alone ~3 GB.
  float sight_line_spacing_m = 4.0f;
  float prior_footprint_cell_m = 2.0f;   // the prior's observed region when it has no scans
  int prior_footprint_dilate_cells = 1;
  int num_threads = 0;                   // 0 = hardware concurrency (passed to every stage)
  // ---- streaming sessions (issue 22) ----
  /// A session of scans with more points than this (after ingest) is processed in chunks of
  /// consecutive scans holding at most this many points (at least one scan each), each chunk as
  /// a sub-session against the map the previous chunks produced (RunProcess with a
  /// StreamedSession), so that peak memory is set by the chunk and the session's footprint, not
  /// by its length. The pipeline holds ~260 bytes per session point at its peak (measured:
  /// `mapkeep process` of 600 scans, 14.0 M points of a 32-beam sensor, 3.62 GB; BENCHMARK.md
  /// "Streaming sessions"), so 5 M points keep a chunk near 1.3 GB. 5 M holds ~20 s of a
  /// 32-beam sensor at 10 Hz (215 scans; a place within its range stays in view about that
  /// long at driving speed, so most in-session evidence falls in one chunk) and 6 s of a
  /// 128-beam one (60 scans, 4.9 M): every session the quality benchmarks use (16-60 scans) is
  /// one chunk, processed exactly as before. 0 = never chunk.
  size_t stream_chunk_points = 5'000'000;
};

struct StageTiming {
  std::string stage;
  double seconds = 0.0;
  size_t points = 0;            // points the stage consumed
  double points_per_s = 0.0;
  double cpu_seconds = -1.0;    // process CPU time over the stage (/ seconds = cores busy); -1 unknown
};

/// What place recognition did in the align stage (ProcessParams::locate_if_no_guess).
struct LocateSummary {
  bool tried = false;
  bool accepted = false;
  size_t keyframes = 0, candidates = 0, places = 0;
  int accepted_rank = -1;           // of the accepted candidate in place-recognition order
  double screen_share = 0.0;        // its screening score
  Isometry3d T_map_session = Isometry3d::Identity();  // the located pose (the guess)
  double seconds = 0.0;             // database (if built) + place recognition + verification
  std::string note;                 // why it was not tried / refused
};

struct ProcessReport {
  Isometry3d T_map_session = Isometry3d::Identity();
  LocateSummary locate;
  align::AlignResult alignment;             // path "given" when ProcessParams::T_map_session
  std::vector<persistence::ClusterReport> clusters;  // cluster decisions (mpe_state 1 = static)
  size_t dynamic_removed = 0, moving_class_removed = 0;
  size_t isolated_movable_removed = 0;  // confidently movable session points in no cluster
  size_t dynamic_restored = 0;  // free-space points given back to a cluster kept as static
  size_t prior_quasi_static_removed = 0, session_quasi_static_removed = 0;
  size_t prior_unobserved_restored = 0;     // persistence removals undone (keep_unobserved_prior)
  /// A prior given as a session of scans is cleaned like a first session first
  /// (CleanPriorSession): its points removed by in-session evidence.
  size_t prior_in_session_removed = 0;
  std::string detector = "voxel";
  std::string session_observed_region;      // "rays" | "footprint" | "none" (first session: no prior to compare)
  change::ClassCounts prior_voxel_counts{}, session_voxel_counts{};
  change::ClassCounts lifelong_point_counts{}, delta_point_counts{};
  double change_area_ratio = 0.0;           // CAR (image detector; voxel: changed / overlap voxels)
  size_t objects_completed = 0, voxels_completed = 0;  // voxel detector, step 6 (object completion)
  size_t changed_without_sight = 0;         // changed prior voxels kept: no beam saw through them
  size_t band_seen_through = 0;  // prior voxels beside another surface that beams went through (step 5)
  size_t emerging_without_prior_behind = 0;  // new session voxels called newly explored (step 7)
  /// With the prior's sight lines (a prior of scans, or ProcessParams::prior_sight_lines):
  /// emerging voxels whose space a prior beam went through / that a removal exposed / that
  /// belong to a new object a prior beam crossed (change::VoxelChangeResult).
  size_t emerging_seen_free = 0, emerging_exposed = 0, emerging_by_object = 0;
  double prior_time_s = 0.0, session_start_s = 0.0;  // the timeline persistence used
  size_t prior_points = 0, session_points = 0;
  size_t static_prior_points = 0, static_session_points = 0;
  size_t lifelong_points = 0, delta_points = 0;
  std::vector<StageTiming> timings;
  double total_seconds = 0.0;
  double points_per_s = 0.0;                // (prior + session points) / total_seconds
  size_t peak_rss_bytes = 0;                // of the process, at the end (VmHWM)
  // ---- streaming sessions (RunProcess with a StreamedSession) ----
  size_t stream_chunks = 0;                 // 0 = not streamed (one RunProcess on the whole session)
  /// The most points the pipeline held at once: the running map + the chunk in process + the
  /// session summary (not streamed: prior + session). What the pipeline's big structures (per
  /// point arrays, voxel hashes, ray grids) scale with; a streamed session's stays bounded by
  /// its footprint.
  size_t peak_points_held = 0;
  size_t stream_session_points_removed_later = 0;  // added by a chunk, obsolete in a later one
  size_t stream_summary_points = 0;         // the session's summary (alignment, region)
  std::vector<size_t> stream_map_points;    // the running map after each chunk
};

struct ProcessOutput {
  PointCloud lifelong_map;    // x y z label change (+ other fields present in both inputs)
  PointCloud delta_map;
  PointCloud static_prior;
  PointCloud static_session;  // map frame
  /// With ProcessParams::output_sight_lines: what this run's scans saw, for later sessions'
  /// step 7 (ProcessParams::prior_sight_lines): the views of the prior's own scans (a prior of
  /// scans) and of the session's, one per sight_line_spacing_m. Not the prior_sight_lines given:
  /// join these to them with ScanViews::AppendThinned (the daemon joins them to the store's).
  change::ScanViews sight_lines;
  ProcessReport report;
};

/// fraction in [0,1] and the current stage name ("ingest", "align", ...). May be empty.
using ProgressFn = std::function<void(double fraction, const char* stage)>;

// ---- stages ----
/// Align: returns the alignment (accepted or not; GateStatus tells). `locate` (may be null)
/// receives what place recognition did when the session came without a guess.
Result<align::AlignResult> AlignStage(const MapInput& prior, const MapInput& session,
                                      const ProcessParams& params, LocateSummary* locate = nullptr);

/// A session of scans split back into sensor-frame scans (the inverse of T_frame_scan per
/// point, by scan_index): what place recognition's keyframes integrate.
std::vector<PointCloud> SensorFrameScans(const MapInput& session);

/// The session in the map frame with what the change detector needs to know what it saw.
struct SessionMap {
  PointCloud cloud_map;                  // all session points, map frame, scan_index when scans
  std::vector<Isometry3d> T_map_scan;    // per scan
  std::vector<double> scan_times_s;
  change::ObservedRegion observed;       // rays (scans) or footprint (single map)
  change::ScanViews views;               // per-scan range images (empty for a single map)
};
/// With `observed_at`, the observed region is known at those points only (change::CastRaysAt:
/// the pipeline asks it at the prior map's points); without, everywhere the rays went.
Result<SessionMap> BuildSessionMap(const MapInput& session, const Isometry3d& T_map_session,
                                   const ProcessParams& params,
                                   const std::vector<Eigen::Vector3f>* observed_at = nullptr);
/// The sight lines (per-scan range images, change::BuildScanViews with params.views) of scans
/// given in the map frame: cloud_map with scan_index, one pose per scan.
Result<change::ScanViews> ViewsOfScans(const PointCloud& cloud_map, const std::vector<Isometry3d>& T_map_scan,
                                       const ProcessParams& params);
/// The session in the map frame (cloud, scan poses, times) without its observed region or sight
/// lines: what persistence needs on its own (a first session). Fails when scans lack indices.
Result<SessionMap> SessionInMapFrame(const MapInput& session, const Isometry3d& T_map_session);

/// Persistence (core/persistence): static prior and static session maps + cluster decisions.
Result<persistence::PersistenceResult> PersistenceStage(const PointCloud& prior_map,
                                                        const SessionMap& session,
                                                        const ProcessParams& params);

/// Change detection + update on the static maps.
struct ChangeOutput {
  PointCloud lifelong_map, delta_map;
  change::ClassCounts prior_voxel_counts{}, session_voxel_counts{};
  change::ClassCounts lifelong_point_counts{}, delta_point_counts{};
  double change_area_ratio = 0.0;
  size_t objects_completed = 0, voxels_completed = 0, changed_without_sight = 0;
  size_t band_seen_through = 0;              // voxel detector, step 5
  size_t emerging_without_prior_behind = 0;  // voxel detector, step 7
  size_t emerging_seen_free = 0, emerging_exposed = 0, emerging_by_object = 0;
};
/// `prior_views`: the prior's own sight lines when it is a session of scans (step 7 of the
/// voxel detector: emerging needs the prior to have reached the space); null for a map prior.
/// `prior_confirmed`: per static_prior point, 1 = an object persistence saw unmoved
/// (ConfirmedPriorPoints; change::DetectVoxelChanges), or null.
Result<ChangeOutput> ChangeAndUpdateStage(const PointCloud& static_prior,
                                          const PointCloud& static_session,
                                          const SessionMap& session, const ProcessParams& params,
                                          const change::ScanViews* prior_views = nullptr,
                                          const std::vector<uint8_t>* prior_confirmed = nullptr);
/// Per prior point (result.prior_keep's indexing), 1 = its cluster is a prior cluster kept
/// static and associated with a session cluster: the session saw the object where it stood.
std::vector<uint8_t> ConfirmedPriorPoints(const persistence::PersistenceResult& result);

/// The first session of a map (no prior): its frame becomes the map frame through
/// T_map_session = the given one, else the session's initial_guess, else identity; the
/// session map is built as for a prior, and persistence runs against an empty prior so that
/// in-session dynamic points (free-space passes by other scans, moving classes) are removed
/// before the map's version 1. Single-map sessions are returned as they are (no scans, no
/// dynamic evidence). static_session is the map; lifelong_map equals it with every point
/// newly explored.
Result<ProcessOutput> FirstSession(const MapInput& session, const ProcessParams& params,
                                   const ProgressFn& progress = {});

/// A prior given as a session of scans (a raw recording, not a map) without its own moving
/// objects: FirstSession with the prior's frame as the map frame (identity), no history. The
/// result is a single map (static_session of that run). `removed` (may be null) receives the
/// number of points it dropped. RunProcess calls it for every prior of scans.
Result<MapInput> CleanPriorSession(const MapInput& prior, const ProcessParams& params,
                                   size_t* removed = nullptr);

/// All stages. `progress` may be empty. A prior of scans is cleaned first (CleanPriorSession).
Result<ProcessOutput> RunProcess(const MapInput& prior, const MapInput& session,
                                 const ProcessParams& params, const ProgressFn& progress = {});

/// A session as RunProcess streams it (issue 22). Sessions of at most
/// ProcessParams::stream_chunk_points points (and single maps) are read whole (`input`, as
/// LoadMapInput reads them; `streamed` false). Longer ones are `streamed`: `input` then holds
/// the session's summary instead of its points (every scan voxel-filtered at
/// SummaryVoxelM into one cloud of the session's footprint, scan_index kept, header data and
/// counters as LoadMapInput sets them): what alignment, SessionRegion and SessionReach use.
struct StreamedSession {
  MapInput input;
  bool streamed = false;
  SessionStream stream;            // when streamed
  size_t session_points = 0;       // all ingested points (streamed: not held)
  std::vector<size_t> scan_points;  // ingested points per scan (streamed: plans the chunks)
};
/// The summary's voxel: the alignment's finest GICP stage (0.1 m by default; the prefilter
/// when the schedule is empty). That stage voxel-filters the session on the same grid, so it
/// sees the summary's centroids as it would see the raw points' (the coarser stages and the
/// gate's 0.2 m prefilter likewise), while the summary stays bounded by the footprint.
float SummaryVoxelM(const ProcessParams& params);
/// Reads a session for RunProcess: a session directory through OpenSessionStream (pass one:
/// every scan once, its points kept while the session fits in one chunk, else summarised),
/// a map file or single-map session through LoadMapInput.
Result<StreamedSession> LoadSessionForProcess(const std::string& path, const ProcessParams& params);
/// The same from a stream (e.g. StreamOf an in-memory session).
Result<StreamedSession> ReadSessionForProcess(SessionStream stream, const ProcessParams& params);

/// RunProcess on a streamed session: a session read whole goes through RunProcess unchanged
/// (byte-identical output). A streamed one is aligned once on its summary, then processed
/// chunk by chunk (ProcessParams::stream_chunk_points) with that alignment, each chunk as a
/// sub-session against the lifelong map the previous chunks produced (chunk 1: the prior), on
/// the session's timeline (session_start_s and scan times as in the whole session, so the
/// persistence history sees one session). The outputs refer to the prior as the unchunked run's
/// do: lifelong_map = the map after the last chunk, each point's change class taken from the
/// prior's point of view (a point the session added keeps the class of the chunk that added
/// it; a prior point is co-existing when any chunk saw it so, else the last chunk's class);
/// delta_map = the prior points that some chunk called obsolete (+ the session's emerging
/// points left in the lifelong map, when the voxel detector's delta includes them);
/// static_prior = the prior's points that no chunk's persistence removed (as unchunked);
/// static_session = the session's points in the lifelong map (unchunked it also holds the
/// session points ceded to the prior in co-existing voxels: a long session's would grow with
/// its length). Co-existing voxels of two chunks keep the denser chunk's points (the update's
/// merge by density), so a place seen by many chunks is not stored many times over. Report counts are sums over the chunks, timings sums
/// per stage, plus the chunks' counters below.
/// Known differences from one unchunked run (documented in BENCHMARK.md "Streaming sessions"):
/// in-session evidence (free-space passes, a cluster's scan sequence) reaches only as far as a
/// chunk; what a chunk leaves (a moving object at its end) a later chunk may remove as
/// obsolete: such points are in no output map and counted in
/// stream_session_points_removed_later.
Result<ProcessOutput> RunProcess(const MapInput& prior, const StreamedSession& session,
                                 const ProcessParams& params, const ProgressFn& progress = {});

/// Peak resident set size of this process (bytes, from /proc/self/status VmHWM; 0 if unknown).
size_t PeakRssBytes();

}  // namespace mapkeep::pipeline
