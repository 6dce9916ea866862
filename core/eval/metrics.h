#pragma once
// Evaluation metrics of ../shared/docs/METRICS.md (mirrored in docs/metrics.md): map quality
// (MapEval-compatible AC/COM/CD/MME/AWD/SCS and the plain coverage/ghost_ratio/RMSE), removal
// of dynamic and quasi-static points (SA/QA/DA/AA/HA), change detection (removed_residue,
// added_coverage, unobserved_kept, change-class confusion) and alignment errors.
//
// Conventions: E = the estimated map, G = the ground truth, distances in metres, nn(p, X) =
// distance from p to its nearest neighbour in X. All functions are pure (no I/O, no logging),
// return Result/Status and are thread-safe for concurrent calls on different inputs. Work is
// spread with ParallelFor / std::thread over `num_threads` (0 = hardware concurrency); the
// figures are the same to the bit for any thread count (sums are taken in point order; GICP
// registration, owned by core/align, aside).

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::eval {

// ------------------------------------------------------------------------------------------
// Map quality (METRICS.md §1 and §2)
// ------------------------------------------------------------------------------------------

struct MapQualityParams {
  /// Both maps are voxel-downsampled (centroid per voxel) first; 0 = use the points as given.
  float downsample_voxel_m = 0.01f;
  /// Register E to G with GICP (align::RunGicp) before measuring. When the library was built
  /// without mapkeep_align the call fails with kUnsupported unless this is false.
  bool register_to_gt = true;
  double gicp_max_correspondence_m = 1.0;
  /// Source (E) points per GICP stage: above this every k-th is kept (align::GicpParams::
  /// max_source_points, deterministic; 0 = all). A pose needs far fewer points than a 10 M map
  /// holds: on eval_bench's 10 M pair all points took 251 s on 2 cores, 200 k per stage gave
  /// the figures in BENCHMARK.md "Evaluation speed" (a pose within a millimetre).
  int gicp_max_source_points = 200000;
  /// Points of each cloud handed to GICP: above this every k-th point is kept first
  /// (deterministic; 0 = all), so that GICP's stage filters and target KD-trees cost O(budget)
  /// instead of O(map). 2.5x the source budget above, so the target stays denser than the
  /// source. Measured on eval_bench's 10 M pair (BENCHMARK.md "Evaluation speed"): the pose
  /// within 1.3 mm of the all-points registration (its own error vs the truth: 0.9 mm), the
  /// figures within 1e-3; registration 29.5 s -> 2.4 s.
  size_t registration_max_points = 500000;
  /// Initial guess for the registration (T_gt_map).
  Eigen::Isometry3d T_gt_map_guess = Eigen::Isometry3d::Identity();
  /// MapEval's correspondence set C: e with nn(e, G) <= this.
  float correspondence_max_m = 1.0f;
  /// Thresholds tau (m) for AC, COM, coverage, ghost_ratio, RMSE. The first is "the" tau.
  std::vector<float> taus_m = {0.2f, 0.1f, 0.05f};
  // MME: neighbours within mme_radius_m (the point itself excluded), at least
  // mme_min_neighbors of them, else the point is skipped.
  bool compute_mme = true;
  float mme_radius_m = 0.1f;
  int mme_min_neighbors = 10;
  /// MME on a random subset of at most this many points of E (0 = all). Deterministic.
  size_t mme_max_points = 0;
  // AWD / SCS: voxels of awd_voxel_m holding >= awd_min_points of both maps.
  bool compute_awd = true;
  float awd_voxel_m = 3.0f;
  int awd_min_points = 100;
  int scs_window_voxels = 5;  // SCS neighbourhood: +-this many voxels on each axis
  /// Keep per-point nn(e, G) of the evaluated E (for renders) in the result.
  bool keep_distances = false;
  int num_threads = 0;
};

/// The metrics that depend on tau.
struct TauMetrics {
  float tau_m = 0.0f;
  double ac_m = 0.0;           // AC_tau = sqrt(sum_{i in C, d_i <= tau} d_i^2 / |C|)
  double com = 0.0;            // COM_tau = |{i in C : d_i <= tau}| / |E|
  double coverage = 0.0;       // |{g : nn(g, E) <= tau}| / |G|
  double ghost_ratio = 0.0;    // |{e : nn(e, G) > tau}| / |E|
  double rmse_m = 0.0;         // RMSE of nn(e, G) over e with nn <= tau
  size_t inliers = 0;          // |{e : nn(e, G) <= tau}|
};

struct AwdResult {
  double awd_m = 0.0;          // mean W over the valid voxels (0 when there are none)
  double scs = 0.0;            // mean over valid voxels of std/mean of W in the window
  size_t voxels = 0;           // valid voxels (>= min points of both maps)
  std::vector<Eigen::Vector3i> voxel_keys;  // valid voxels, in the order of voxel_w_m
  std::vector<double> voxel_w_m;            // W per valid voxel
};

struct MapQualityResult {
  size_t map_points_input = 0, gt_points_input = 0;
  size_t map_points = 0, gt_points = 0;  // after downsampling (what the metrics count)
  // Registration (E -> G). registered is false with --no-register.
  bool registered = false;
  bool registration_converged = false;
  double registration_fitness = 0.0;     // GICP's, on the points it registered (thinned)
  size_t registration_map_points = 0, registration_gt_points = 0;  // handed to GICP
  Eigen::Isometry3d T_gt_map = Eigen::Isometry3d::Identity();
  // MapEval-compatible
  size_t correspondences = 0;            // |C|
  std::vector<TauMetrics> per_tau;       // one per params.taus_m, same order
  double chamfer_m = 0.0;                // CD = mean nn(e, G) + mean nn(g, E)
  double mean_map_to_gt_m = 0.0;
  double mean_gt_to_map_m = 0.0;
  double mme = 0.0;                      // NaN-free: 0 when no point qualifies
  size_t mme_points = 0;                 // points that entered the mean
  AwdResult awd;
  // Per-point nn(e, G) of the evaluated (downsampled, registered) E and those points, only
  // when params.keep_distances.
  std::vector<Eigen::Vector3f> map_points_evaluated;
  std::vector<float> map_to_gt_m;
  // Seconds per step (for the benchmark report).
  double seconds_prepare = 0, seconds_register = 0, seconds_distances = 0, seconds_mme = 0,
         seconds_awd = 0;
};

/// All §1 and §2 metrics of E against G. Fails on empty clouds or invalid params.
Result<MapQualityResult> EvaluateMapQuality(const PointCloud& map, const PointCloud& gt,
                                            const MapQualityParams& params = {});
/// Same on bare positions.
Result<MapQualityResult> EvaluateMapQuality(const std::vector<Eigen::Vector3f>& map,
                                            const std::vector<Eigen::Vector3f>& gt,
                                            const MapQualityParams& params = {});

/// Mean map entropy of `points` (METRICS.md §1, MapEval-compatible):
/// mean over points with >= min_neighbors neighbours within radius_m (itself excluded) of
/// 0.5 ln(2 pi e det(Sigma)), Sigma the neighbours' sample covariance (n-1). Points whose
/// det(Sigma) <= 0 are skipped. `used_points` (optional) receives how many entered the mean.
double MeanMapEntropy(const std::vector<Eigen::Vector3f>& points, float radius_m = 0.1f,
                      int min_neighbors = 10, size_t* used_points = nullptr,
                      size_t max_points = 0, int num_threads = 0);

/// 2-Wasserstein distance between N(mu_a, S_a) and N(mu_b, S_b):
/// W^2 = |mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_b^1/2 S_a S_b^1/2)^1/2); returns W (m).
/// Matrix square roots by SelfAdjointEigenSolver (negative eigenvalues clamped to 0).
double GaussianW2(const Eigen::Vector3d& mu_a, const Eigen::Matrix3d& S_a,
                  const Eigen::Vector3d& mu_b, const Eigen::Matrix3d& S_b);

/// AWD and SCS of E against G (METRICS.md §1). Covariances are sample covariances (n-1),
/// divided once (MapEval divides three times; see docs/metrics.md).
AwdResult AverageWassersteinDistance(const std::vector<Eigen::Vector3f>& map,
                                     const std::vector<Eigen::Vector3f>& gt,
                                     float voxel_m = 3.0f, int min_points = 100,
                                     int scs_window_voxels = 5, int num_threads = 0);

// ------------------------------------------------------------------------------------------
// Removal of dynamic and quasi-static points (METRICS.md §3)
// ------------------------------------------------------------------------------------------

/// Ground-truth point states written by the simulator (gt/states/NNNNNN.bin).
enum class PointState : uint8_t { kStatic = 0, kQuasiStatic = 1, kDynamic = 2 };

struct StatesParams {
  float r_keep_m = 0.1f;  // a point is kept when the output map has a point within this
  int num_threads = 0;
};

struct StatesResult {
  size_t static_total = 0, static_kept = 0;
  size_t quasi_total = 0, quasi_removed = 0;
  size_t dynamic_total = 0, dynamic_removed = 0;
  size_t ignored = 0;   // points whose state byte is not 0/1/2
  double sa = 0.0;      // kept static / all static
  double qa = 0.0;      // removed quasi-static / all quasi-static
  double da = 0.0;      // removed dynamic / all dynamic
  double da_all = 0.0;  // removed (quasi-static + dynamic) / all (quasi-static + dynamic)
  double aa = 0.0;      // sqrt(SA * DA_all)
  double ha = 0.0;      // 2 SA DA_all / (SA + DA_all)
};

/// `input_points` (in the output map's frame) with one state per point against `output_map`.
/// A ratio whose denominator is 0 is reported as 1 (nothing to keep / nothing to remove).
Result<StatesResult> EvaluateStates(const std::vector<Eigen::Vector3f>& input_points,
                                    const std::vector<uint8_t>& states,
                                    const std::vector<Eigen::Vector3f>& output_map,
                                    const StatesParams& params = {});

// ------------------------------------------------------------------------------------------
// Change detection and update (METRICS.md §4)
// ------------------------------------------------------------------------------------------

struct ChangeTruth {
  std::vector<Eigen::Vector3f> removed_surface;  // samples of the truly removed structure
  std::vector<Eigen::Vector3f> added_surface;    // samples of the truly added structure
  /// Static surface samples of the session's epoch, and whether the session could observe
  /// each (gt/static_map.ply `observable`). Optional (empty = unknown).
  std::vector<Eigen::Vector3f> static_surface;
  std::vector<uint8_t> observed_by_session;
  /// Same samples: could the prior's sessions observe them (previous epoch's flags, after
  /// matching samples). Optional; needed to tell co-existing from newly explored.
  std::vector<uint8_t> observed_by_prior;
  /// Prior static points outside the session's observed region (for unobserved_kept).
  std::vector<Eigen::Vector3f> prior_unobserved;
};

struct ChangeParams {
  float tau_m = 0.2f;         // "still in the map" / "covered" distance
  /// Truth of a classified map point: the nearest truth sample within this distance.
  float truth_radius_m = 0.2f;
  int num_threads = 0;
};

struct ChangeResult {
  double removed_residue = 0.0;   // share of removed_surface within tau of the map
  double added_coverage = 0.0;    // share of added_surface within tau of the map
  double unobserved_kept = 1.0;   // share of prior_unobserved within tau of the map
  size_t removed_samples = 0, added_samples = 0, unobserved_samples = 0;
  /// Confusion of change classes: confusion[truth][predicted] (ChangeClass values 0..5),
  /// over map points whose truth is known (truth != kUnknown). Filled only when the map has a
  /// change field.
  bool has_confusion = false;
  std::array<std::array<size_t, kNumChangeClasses>, kNumChangeClasses> confusion{};
  size_t points_without_truth = 0;
  std::array<double, kNumChangeClasses> precision{};  // per predicted class (0 when unused)
  std::array<double, kNumChangeClasses> recall{};     // per true class
  double accuracy = 0.0;                              // trace / total over known truth
};

/// Truth class of every point of `map` from `truth`: the nearest truth sample within
/// truth_radius_m decides (removed surface -> kObsolete, added surface -> kEmerging, static
/// sample observed by the session and by the prior -> kCoExisting, by the session only ->
/// kNewlyExplored, not by the session -> kPreviouslyExplored); kUnknown when nothing is within
/// truth_radius_m or the flags needed are absent.
std::vector<uint8_t> ChangeTruthClasses(const std::vector<Eigen::Vector3f>& map,
                                        const ChangeTruth& truth, const ChangeParams& params);

/// The §4 metrics of a lifelong map (and the confusion when `map` carries a change field:
/// then points classified kObsolete are not counted as "still in the map").
Result<ChangeResult> EvaluateChanges(const PointCloud& map, const ChangeTruth& truth,
                                     const ChangeParams& params = {});

/// Delta map quality (docs/metrics.md §4a, issue 21): is the change report trustworthy?
struct DeltaResult {
  size_t delta_points = 0;
  size_t delta_true = 0;         // delta points within tau of the removed or added surface
  double precision = 1.0;        // delta_true / delta_points (1 for an empty delta map)
  size_t added_samples = 0, added_found = 0;    // added samples within tau of a delta point
  double recall_added = 1.0;     // added_found / added_samples (1 when nothing was added)
  size_t removed_samples = 0, removed_found = 0;
  double recall_removed = 1.0;   // the same for the removed surface
  /// By the delta points' own class (when the delta map has a change field): emerging points
  /// within tau of the added surface, obsolete points within tau of the removed surface.
  size_t emerging_points = 0, emerging_true = 0;
  size_t obsolete_points = 0, obsolete_true = 0;
};

/// Precision of `delta_map` against the true change (truth.removed_surface + added_surface,
/// the samples the session could observe) and recall of the added (and removed) surface, with
/// params.tau_m as the distance. Fails on an invalid cloud or tau <= 0.
Result<DeltaResult> EvaluateDeltaMap(const PointCloud& delta_map, const ChangeTruth& truth,
                                     const ChangeParams& params = {});
/// The same with precision judged against `precision_truth` (e.g. every removed / added
/// sample) and recall against `recall_truth` (e.g. only the samples the session could observe).
Result<DeltaResult> EvaluateDeltaMap(const PointCloud& delta_map, const ChangeTruth& recall_truth,
                                     const ChangeTruth& precision_truth, const ChangeParams& params);

// ------------------------------------------------------------------------------------------
// Alignment (METRICS.md §5)
// ------------------------------------------------------------------------------------------

struct AlignParams {
  double success_translation_m = 0.2, success_rotation_deg = 1.0;
  double tight_translation_m = 0.05, tight_rotation_deg = 0.2;
};

struct AlignResult {
  double translation_error_m = 0.0;  // |t_est - t_gt|
  double rotation_error_deg = 0.0;   // angle(R_est^T R_gt)
  bool success = false;              // both under the success thresholds
  bool tight_success = false;        // both under the tight thresholds
};

AlignResult EvaluateAlignment(const Eigen::Isometry3d& T_map_session_estimated,
                              const Eigen::Isometry3d& T_map_session_true,
                              const AlignParams& params = {});

/// True when the library was built with GICP registration (mapkeep_align).
bool RegistrationAvailable();

}  // namespace mapkeep::eval
