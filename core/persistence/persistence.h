#pragma once
// The persistence stage of ProbPer-LiLo (V.A-V.C) plus mapkeep's per-location history.
//
// Given the prior map and a new session aligned to it (both in the map frame), RunPersistence
//  1. transfers labels to an unlabelled prior (nearest session point within a radius);
//  2. removes in-session dynamic points: a point is dynamic when rays of other scans of the
//     session pass through its voxel (3-D DDA over a voxel hash of the session's hits) in more
//     than dynamic_pass_ratio (2) times as many scans as hit it, or when its label is a moving
//     class (252+). Skipped for single-file sessions (no scans);
//  3. selects candidates (quasi-static-capable classes, default semantic::IsMovableClass, and
//     points with label confidence below a threshold) and clusters them with DBSCAN in the prior
//     and in the session (V.C.1); session candidates left in no cluster that carry a confident
//     movable label (after neighbours outvoted isolated label noise) are removed: the smear of
//     a moving object across scans;
//  4. associates prior and session clusters one-to-one by centroid distance with a gate (greedy
//     on sorted distances);
//  5. builds each cluster's observations. Its feature is its surface at its place. Per session
//     scan: Z = 1 when the scan's points land in the cluster's voxels (for a prior cluster whose
//     voxels hold an unassociated session cluster, that cluster's surface there must be the
//     same, as for an associated pair: another car re-parked into its voxels is not it), 0 when
//     its rays pass within ray_clearance_m of the cluster's points before they end (grazing a
//     surface voxel is not seeing through it) and do not end on the cluster itself (a ray along
//     its flank that hits it further on), none when out of range/occluded; the scans collapse
//     into ONE verdict of this session, "seen empty" only with passes in
//     dynamic_min_pass_scans scans or more (plus scan-level zeros after the last hit: the object
//     left in-session).
//     Every past session at the place (history entries whose centroid lies in the cluster's
//     footprint or whose footprint holds the cluster's centroid, the associated prior cluster,
//     the prior map's points) is one more observation: the same surface unmoved (surface
//     agreement + SurfaceDisplacement + EstimateSurfaceMotion, see PersistenceParams; the
//     session's view of a prior cluster that disagrees as registered is compared again with the
//     registration offset of the static points around it undone; a sighting that matches none is compared again with the cluster plus the sightings that
//     matched it) -> Z = 1 with the small same-object P_F; another surface (another car in the
//     slot, this one moved) -> Z = 0 for this feature; space seen empty -> Z = 0. A past
//     session whose view shared surface with this one and lay off it (moved) ends an earlier
//     stay: it and everything before it are dropped (an object that comes and goes goes).
//     Leading zeros are dropped (the feature appears at its first sighting), so an object seen
//     once has only the survival prior (pi < 0.5: not static) and one seen unmoved in two sessions
//     months apart is static;
//  6. computes survival posteriors (survival.h, eq. 1-10) at the query time, builds the factor
//     graph of eq. 15-17 (unary factors from the posteriors, eta(beta, gamma) between associated
//     clusters whose surfaces agree: another object in a cluster's place has its own state) and
//     decodes the MPE with max-product (factor_graph.h, DecodeClusterStates); points that step 2
//     flagged on the surface of a session cluster decoded static (connected to it, inside its
//     footprint, not labelled another candidate class) are given back: rays grazing a staying
//     object;
//  7. returns the static prior map, the static session map, per-point removal reasons and a
//     per-cluster report.
// State convention: 1 = static (kept), 0 = quasi-static (removed).
// Frames: everything in the map frame; T_map_scan per session scan. Times: absolute seconds on
// the map's timeline (session scan time = session_start_s + scan_times_s[i]).
// Thread safety: pure function of its inputs (threads used internally, see num_threads).

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/common/cloud.h"
#include "core/common/kdtree.h"
#include "core/common/status.h"
#include "core/common/transform.h"
#include "core/persistence/dbscan.h"
#include "core/persistence/factor_graph.h"
#include "core/persistence/history.h"
#include "core/persistence/objects.h"
#include "core/persistence/survival.h"

namespace mapkeep::persistence {

enum class RemovalReason : uint8_t {
  kKept = 0,
  kDynamicFreeSpace = 1,  // rays of the session passed through its space
  kMovingClass = 2,       // labelled moving-* (252+)
  kQuasiStatic = 3,       // in a cluster whose MPE state is 0
  kIsolatedMovable = 4,   // confidently labelled movable, in no cluster (a moving object's smear)
};
const char* RemovalReasonName(RemovalReason r);

struct PersistenceInput {
  const PointCloud* prior_map = nullptr;    // map frame; label/confidence optional
  double prior_time_s = 0.0;                // when the prior was observed
  /// The session map: all scans' points in the map frame with scan_index (required when
  /// T_map_scan is given); label/confidence optional.
  const PointCloud* session_map = nullptr;
  std::vector<Isometry3d> T_map_scan;       // per scan (sensor origin); empty = single-file
  std::vector<double> scan_times_s;         // per scan, since session_start_s (empty: 0.1 s each)
  double session_start_s = 0.0;
  const PersistenceHistory* history = nullptr;  // optional evidence of past sessions
  /// How well the session's poses (and those of the prior's and the history's sessions, each
  /// aligned the same way) are registered to the map frame: the standard deviation of a
  /// session's translation error per horizontal axis (m). Two sessions' views of one unmoved
  /// object are then offset by up to ~2 sigma; the surface-motion test (EstimateSurfaceMotion)
  /// counts that offset as registration, not motion. 0 = exact poses (simulated truth).
  double registration_sigma_m = 0.0;
  /// ... and the standard deviation of its heading error (deg). The alignment fits the session
  /// best where its scans were; its heading error turns the rest about there, so the offset at a
  /// place grows with the lever arm r from the scans' mean position by r * sigma_heading per
  /// axis (HeadingLeverSigma). 0 = none.
  double registration_sigma_deg = 0.0;
};

struct PersistenceParams {
  // ---- label transfer ----
  float label_transfer_radius_m = 0.5f;   // beyond it a prior point stays unlabelled (0)
  // ---- in-session dynamic removal ----
  bool remove_dynamic = true;
  bool remove_moving_classes = true;
  float voxel_m = 0.2f;                   // free-space and observation voxels
  float ray_end_margin_m = 0.3f;          // stop traversal this short of the hit
  float min_range_m = 0.5f;               // start traversal this far from the sensor
  int ray_stride = 1;                     // use every n-th ray of a scan (speed)
  float ray_clearance_m = 0.05f;          // a ray passes a voxel's point when this close to it
  /// A cluster is "seen empty" by a session only with passes in this many scans (one scan's rays
  /// past a far object's edge are no verdict), and a voxel is dynamic when its pass scans >= this
  int dynamic_min_pass_scans = 2;
  /// ... and pass scans > ratio * hit scans. A moving object's voxel is hit in one or two scans
  /// and seen through in many; a static surface's is "seen through" only by rays grazing its
  /// edges and faces (campus s5, 5%, points of flagged voxels by pass/hit: static 5.8 k in
  /// (1, 1.5], 3.5 k in (1.5, 2], 3.7 k above; dynamic 0.1 k, 1.1 k, 46 k). 2.0 (was 1.0): campus
  /// SA +0.001-0.002 on every seed, DA -0.0006..+0.0004 (block DA -0.005..-0.007).
  double dynamic_pass_ratio = 2.0;
  /// Voxels at most this many layers above the lowest occupied voxel of their xy column are
  /// never declared dynamic by free space: rays graze the ground on their way to farther ground
  /// returns (moving objects' lowest part is left to the cluster stage).
  int ground_layers = 2;
  /// Points flagged by free space that connect (steps <= this) to a session cluster kept as
  /// static, inside its footprint (oriented rectangle grown by half this) and height range, are
  /// restored: grazed voxels of a staying object's surface (0 = off).
  float restore_dynamic_radius_m = 0.2f;
  // ---- candidates and clustering ----
  std::vector<uint16_t> candidate_classes;  // empty: semantic::IsMovableClass
  float low_confidence = 0.5f;            // points with confidence below are candidates
  /// Low-confidence points first take the majority label of confident points within this radius
  /// (0 = off); they stay candidates when no confident neighbour vouches for a label.
  float label_smoothing_radius_m = 0.3f;
  /// Model for clusters whose majority class is not a candidate class (selected for uncertain
  /// labels, e.g. a car confused as building): a generic movable object.
  ClassPersistence uncertain_model = DefaultClassPersistence(99);
  bool labels_required = false;           // false: unlabelled points are never candidates
  /// Label-free operation (issue 21): a map without labels (the session's none, the prior's
  /// none given and none transferred) takes as candidates the objects that look movable by
  /// size and shape (objects.h); off: such a map has no candidates, only in-session free space
  /// acts on it.
  bool geometric_objects = true;
  GeometricObjectParams geometric;
  DbscanParams dbscan{0.5f, 8};
  size_t min_cluster_points = 10;         // smaller clusters ...
  float attach_radius_m = 1.0f;           // ... join a cluster within this; else they are left:
  /// Session candidates left in no cluster whose (smoothed) label is a candidate class with
  /// confidence >= low_confidence are removed (kIsolatedMovable): the sparse smear a moving car
  /// or walker leaves across scans, which never gathers into a cluster; kept where the prior map
  /// has a point within 0.15 m or a remembered present surface (history) one within 0.2 m (a
  /// parked car seen before, from afar), or within 2 m of a session cluster kept as static (the
  /// sparse far side of a staying object); in a map's first session (no prior, no history)
  /// also where a candidate point of another scan lies within the DBSCAN radius (a far object's
  /// returns, spaced by the sensor's steps at range, are hit again by the next scans; a moving
  /// object's at one place come from one moment). Confident candidate
  /// labels inside static structure (isolated label noise) are first outvoted by their
  /// neighbours (isolated_vote_ratio); false keeps every unclustered point.
  bool remove_isolated_movable = true;
  /// A confident candidate-class point whose confident neighbours within
  /// label_smoothing_radius_m carry one non-candidate label this many times more often than its
  /// own label takes that label (0 = off); and the mirror, in the session and the prior: a
  /// confident non-candidate point outvoted by one candidate label takes it (a car's points
  /// labelled "building" go with the car; a ground point does not count the object above it). Ground-class neighbours more than 5 cm below the point
  /// do not vote: a walker's feet stand on the ground, label noise on the ground lies in it
  /// (campus s8, 5%: 0.61 k of the 1.2 k dynamic points kept were walkers' feet below 0.2 m).
  double isolated_vote_ratio = 3.0;
  float association_gate_m = 1.0f;        // centroid distance gate (one-to-one)
  // ---- observations ----
  int min_hits = 3;        // a scan observes a cluster (Z=1) with >= min_hits rays ending in it
  int min_passes = 3;      // Z=0 needs >= min_passes rays passing through it ...
  double hit_ratio = 0.5;  // ... and hits < hit_ratio * (hits + passes); Z=1 needs hits >= that
  /// Scans after the last hit that saw it empty: "left in-session", when the first of them
  /// passes it with at least half the rays the last hit scan had on it or more than twice that
  /// scan's passes (an object that only drops out of view keeps the few passes of rays
  /// skimming its edges).
  int min_trailing_passes = 3;
  // Session-level observations (the prior, the history, this session's verdict): P_M, P_F of a
  // whole session's verdict. The scans of one session are not independent evidence about
  // identity across sessions (another car parked in the same slot produces every hit), so the
  // session's scan sequence enters the cross-session survival model as ONE verdict (hits in more
  // scans than passes -> 1, else 0), plus every scan after the last hit that saw the space empty
  // (the object left during the session) at scan level.
  double session_p_miss = 0.05;
  double session_p_false = 0.15;
  /// Identity across sessions. A cluster's feature is its surface at its place; an earlier
  /// sighting at the place (history entry, associated prior/session cluster) is compared with it
  /// by surface agreement = the larger of the two one-sided shares of points on the other
  /// surface (SurfaceAgreement: within overlap_distance_m of the plane through the other set's
  /// points within surface_plane_radius_m; views from different sides share part of the
  /// surface). Agreement >= same_object_overlap: the same object unmoved (z = 1, P_F =
  /// same_object_p_false: another object in exactly its pose); below: another object, or this one
  /// moved (z = 0 for the feature, P_M = different_object_p_miss: one object whose views share
  /// too little surface). A session cluster associated with a prior cluster of the same surface
  /// counts that as the prior session's sighting, whatever the history's sample of it said.
  /// overlap_distance_m sits at the sensor's noise level (core/sim: 0.02 m
  /// range noise; a noisier sensor needs more): a car moved or replaced by another shifts most
  /// of its surface by more. The plane matters because two sessions' scan lines cross one
  /// surface at different heights: point-to-point agreement (surface_plane_radius_m = 0) needs
  /// the lines to cross and missed sparse views of one car. Measured on core/sim sites
  /// (persistence_bench with PERSISTENCE_BENCH_SHAPES, pairs of sightings within 1 m, together
  /// with max_object_shift_m; BENCHMARK.md 2026-12-18): same-object pairs counted the same
  /// 0.91 / 0.96 / 0.95 / 0.93 (campus s1 / s2 / s3, block s1), other objects in the slot
  /// 2/34, 1/21, 0/42, 0/43; point-to-point at 0.05 m / 0.12: 0.89 / 0.96 / 0.90 / 0.88 and
  /// 3/34, 1/21, 1/42, 0/43.
  float overlap_distance_m = 0.03f;
  double same_object_overlap = 0.2;
  float surface_plane_radius_m = 0.3f;
  /// The same test against the prior map's own points around a session cluster ("the prior map
  /// already holds this surface"), point-to-point: the prior holds the ground and the structure
  /// next to every object, and a plane test counts cluster points on their planes (measured:
  /// planes there, campus s7 5% QA 0.928 and s1 15% 0.953; point-to-point 0.947 and 0.974).
  float prior_overlap_distance_m = 0.05f;
  double prior_same_object_overlap = 0.12;
  /// ... and neither surface has to move more than this (SurfaceDisplacement, point-to-point,
  /// RMS xy) to lie on the other, in quadrature with 3.72 sigmas of the views' registration
  /// offset (SameObjectUnmoved's registration_sigma_m: an unmoved object's views are that
  /// offset apart) ...
  double max_object_shift_m = 0.1;
  /// ... nor, where a view has >= min_shift_constraints points on the other's vertical planes
  /// (and the other way round, if that way has an estimate at all, sees as much),
  /// more than min_object_shift_m with a significance (EstimateSurfaceMotion: squared
  /// Mahalanobis norm of the estimated yaw and translation) above shift_significance_chi2
  /// (chi-square, 3 dof, 0.999; both views need that many points, the planes are fitted to
  /// the other view): a car re-parked 7 cm off, or another car of nearly the same
  /// size in the same bay. Point-to-point ICP stops short of such small motions (campus s7: it
  /// measured 0.067 m for a re-park by 0.07 m and 0.025 rad, 0.079 m for a look-alike car
  /// 0.047 m / 0.024 rad off the earlier one, both < max_object_shift_m); point-to-plane on sparse
  /// views matches faces across corners and claims motions of 0.2-1.5 m for unmoved objects
  /// (campus s3: significance up to 36 with 56 correspondences), hence the density condition.
  double min_object_shift_m = 0.03;
  double shift_significance_chi2 = 16.27;
  int min_shift_constraints = 100;
  double same_object_p_false = 0.05;
  double different_object_p_miss = 0.1;
  // ---- model and inference ----
  std::function<ClassPersistence(uint16_t)> class_model = DefaultClassPersistence;
  double horizon_s = -1.0;       // query time = session end + horizon; < 0: the prior's age
  double beta = 0.8, gamma = 0.2;  // eta of eq. 16
  MaxProductParams inference;
  bool use_history = true;
  float history_radius_m = 1.0f;
  /// The longest candidate object (a bus): a remembered sighting whose footprint holds this
  /// cluster's centroid may lie up to half of it away (a partial view's centroid is off the
  /// whole object's).
  float max_object_length_m = 12.0f;
  int num_threads = 0;
};

struct ClusterReport {
  int id = 0;                      // index in PersistenceResult::clusters
  bool in_prior = false;           // prior cluster (else session cluster)
  bool geometric = false;          // found by shape (no labels), decided with uncertain_model
  uint16_t semantic_class = 0;     // majority label
  size_t num_points = 0;
  Eigen::Vector3f centroid_m = Eigen::Vector3f::Zero();
  std::vector<Observation> observations;  // the sequence used for the posterior
  int scan_hits = 0, scan_passes = 0, scan_none = 0;  // per-scan verdict counts (session scans)
  int history_entries = 0;
  double posterior = 0.0;          // P(S = 1 | Z), unary factor
  int mpe_state = 1;               // after inference
  int associated = -1;             // the other map's cluster id, or -1
  float association_distance_m = 0.0f;
  float overlap = 0.0f;            // surface agreement with the associated cluster (0..1)
  /// SurfaceDisplacement to it, or the dense plane motion's shift if larger (-1: not computed,
  /// overlap too low).
  float shift_m = -1.0f;
};

struct PersistenceResult {
  std::vector<uint8_t> prior_keep, session_keep;        // 1 = static
  std::vector<uint8_t> prior_reason, session_reason;    // RemovalReason per point
  PointCloud static_prior, static_session;
  std::vector<uint16_t> prior_labels;                   // transferred labels (if prior had none)
  std::vector<int32_t> prior_cluster, session_cluster;  // cluster id per point or -1
  std::vector<ClusterReport> clusters;
  size_t num_dynamic_free_space = 0, num_moving_class = 0, num_isolated_movable = 0;
  size_t num_restored_dynamic = 0;  // free-space points given back to a kept cluster (params)
  size_t prior_quasi_static_points = 0, session_quasi_static_points = 0;
  bool inference_exact = false;
  double time_dynamic_s = 0, time_clustering_s = 0, time_observations_s = 0, time_inference_s = 0;
};

/// Errors: missing clouds, scan_index missing or out of range, sizes of T_map_scan/scan_times
/// inconsistent, non-finite points.
Result<PersistenceResult> RunPersistence(const PersistenceInput& input, const PersistenceParams& params);

/// Share of `a`'s points that lie on `b`'s surface: within distance_m of the plane fitted to
/// b's points within plane_radius_m of the point (at least 3, spanning two directions), else
/// within distance_m of the nearest b point. Two sightings of one surface
/// by different scan lines agree even where their lines do not cross (point-to-point
/// agreement needs the lines to cross). plane_radius_m = 0: point-to-point only. b_tree is a
/// KdTree3f over b.
double SurfaceAgreement(const std::vector<Eigen::Vector3f>& a, const std::vector<Eigen::Vector3f>& b,
                        const KdTree3f& b_tree, float distance_m, float plane_radius_m);

/// How far `moved` has to move to lie on `fixed`: point-to-point ICP in the xy plane (rotation
/// about z and translation: parked objects move on the ground), correspondences within
/// max_correspondence_m, from the identity. Returns the RMS xy displacement of `moved`'s points
/// under the estimated motion (0 when either set is empty). An object seen twice unmoved gives
/// ~0; another object in nearly the same place, or the object moved, its offset.
double SurfaceDisplacement(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                           float max_correspondence_m = 0.5f, int iterations = 20,
                           const KdTree3f* fixed_tree = nullptr);  // a KdTree3f over fixed, if built

/// How far `moved` has to move to lie on `fixed`, and how sure that is: point-to-plane
/// Gauss-Newton in the xy plane (yaw about moved's centroid and translation: parked objects
/// move on the ground) against the vertical planes of `fixed` (PCA within 0.3 m; roofs and
/// hoods constrain nothing on the ground), correspondences within max_correspondence_m, from
/// the identity; a direction no plane constrains (one face seen) is not moved. shift_m = RMS xy
/// displacement of moved's points under the motion (0 when either set is empty or fewer than
/// kMinConstraints points lie on planes: no estimate); significance = squared Mahalanobis norm
/// of (yaw, tx, ty) under the covariance sigma^2 H^-1 (sigma from the Huber-weighted
/// residuals, never below noise_floor_m, a LiDAR's range noise). An object seen twice unmoved
/// gives ~0; another object in nearly the same place, or the object moved, its offset,
/// significant when both views are dense.
/// registration_sigma_m: the standard deviation per horizontal axis of the translation offset
/// between the frames of the two views (e.g. two sessions aligned each with its own error): it is
/// added to the translation part of the motion's covariance, so that an offset the registration
/// can explain is not significant (0: the views share one exact frame).
struct SurfaceMotion {
  double shift_m = 0.0;
  double significance = 0.0;
  size_t constraints = 0;  // point-to-plane correspondences of the last iteration
  static constexpr size_t kMinConstraints = 6;  // fewer: no estimate (shift and significance 0)
};
SurfaceMotion EstimateSurfaceMotion(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                                    float max_correspondence_m = 0.4f, int iterations = 20,
                                    double noise_floor_m = 0.02,
                                    const KdTree3f* fixed_tree = nullptr,  // over fixed, if built
                                    double registration_sigma_m = 0.0);

/// What two views of a surface must share to be one surface: points within distance_m of the
/// other's plane (fitted within plane_radius_m; 0: point-to-point), a share of at least
/// min_share in one direction (SurfaceAgreement).
struct AgreementTest {
  float distance_m = 0.03f, plane_radius_m = 0.3f;
  double min_share = 0.2;
};

/// The identity test of step 5: `other` is the same object as `mine` (tree over mine), unmoved.
/// The surfaces agree (t); the point-to-point ICP moves neither by max_object_shift_m (in
/// quadrature with 3.72 registration_sigma_m, the 0.999 quantile of the frames' offset); and, when
/// one of the two plane motions (EstimateSurfaceMotion each way, registration_sigma_m = the
/// sigma of the offset between the two views' frames) is dense (min_shift_constraints), the one
/// of the two with an estimate that sees the smaller shift is not a significant motion of at
/// least min_object_shift_m while the ICP also sees min_object_shift_m (a motion must be seen
/// both ways). overlap / shift (may be null) receive the agreement and the larger of the shifts
/// computed.
/// lever_sigma_m: the offset's sigma that the session's heading error adds at the object's place
/// (HeadingLeverSigma); where neither view is dense, the ICP's limit is max_object_shift_m in
/// quadrature with 3.72 of it alone, never more than the limit above.
bool SameObjectUnmoved(const std::vector<Eigen::Vector3f>& mine, const KdTree3f& mine_tree,
                       const std::vector<Eigen::Vector3f>& other, const AgreementTest& t,
                       const PersistenceParams& p, double registration_sigma_m = 0.0,
                       float* overlap = nullptr, float* shift = nullptr, double lever_sigma_m = 0.0);

/// The sigma per horizontal axis that the session's heading error (in.registration_sigma_deg)
/// adds to its registration offset at `where`: the heading sigma (rad) times the distance in xy
/// from `pivot_xy` (the mean position of the session's scans, in.T_map_scan) to `where`; 0
/// without scans.
double HeadingLeverSigma(const PersistenceInput& in, const Eigen::Vector2f& pivot_xy, const Eigen::Vector3f& where);

/// Step 6: the MPE of the clusters' states (1 static) under the factor graph of eq. 15-17: a
/// unary factor per cluster from its survival posterior and eta(beta, gamma) between each pair
/// the identity test found to be the same object unmoved (same_as[c] = its partner's index, or
/// -1; a pair may be given from one side or both). An associated pair whose surfaces disagree is
/// not coupled: another object in a cluster's place (another car in its bay) has its own state.
/// InvalidArgument when same_as does not match posterior in size or names a cluster not there.
Result<MaxProductResult> DecodeClusterStates(const std::vector<double>& posterior, const std::vector<int32_t>& same_as,
                                             const PersistenceParams& params);

/// Adds this session's evidence to `history`: every session cluster (present, at its centroid,
/// with a <= 512-point sample of its surface) and every prior cluster that the session saw empty
/// (absent). Time = the session's start. Without an input history (null or empty) nothing
/// has recorded the prior's own sightings yet, so every prior cluster is added too, present at
/// prior_time_s with its shape (when the prior is older than the session). A remembered surface
/// that overlaps a later cluster (same_object_overlap) makes that sighting count as the same
/// object (see PersistenceParams).
void UpdateHistory(const PersistenceInput& input, const PersistenceResult& result,
                   PersistenceHistory& history);

}  // namespace mapkeep::persistence
