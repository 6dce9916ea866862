#pragma once
// Voxel change detection and map update (ProbPer-LiLo section VI.B-VI.D, eq. 18-22).
//
// Inputs are the two STATIC maps in the map frame (after persistence): the prior M_{t-1}^S and
// the session's \hat M_t^S, plus the regions each could have observed (observation.h).
//
//  1. Both maps are voxelized on the same lattice (voxelize.h).
//  2. Overlap: V_{t-1}^o = prior voxels of which at least min_observed_fraction of the points
//     lie in the session's observed region (a ray traversed or ended in their observation
//     voxel; a finer observation grid than the change voxels keeps rays that graze a wall from
//     "observing" it); V_t^o likewise for session voxels in the prior's observed region.
//  3. Two-way comparison (VI.B): each voxel of V_t^o looks up its nearest prior voxel centroid
//     in a KD-tree, and each voxel of V_{t-1}^o its nearest session voxel centroid. With d the
//     centroid distance:
//       d <= tau_d                       -> unchanged;
//       tau_d < d <= absent_distance_m   -> change candidate, confirmed when the normals'
//                                          |cos| < tau_normal_cos or the labels differ (both
//                                          labelled);
//       d > absent_distance_m            -> changed (no structure within reach at all; the
//                                          paper's candidate test cannot be "unconfirmed" by a
//                                          surface metres away).
//     The results are the boolean arrays A_{t-1} and A_t. The KD-trees hold all voxels of the
//     other grid (a superset of V^o) so that voxels at the overlap's border are not falsely
//     changed.
//  4. Classes (eq. 18-22): prior voxels outside V_{t-1}^o are previously explored (18), session
//     voxels outside V_t^o newly explored (19); overlap voxels with A false are co-existing
//     (20); prior overlap voxels with A true are obsolete (21), session ones emerging (22).
//  5. Line of sight (when the session's ScanViews are given, i.e. it has scans): "observed" is
//     not enough to erase. A prior voxel whose comparison says changed (A computed for every
//     prior voxel, not only V^o) — or that it calls unchanged only for want of evidence (a
//     session voxel between tau_d and absent_distance_m, no normal or label change: another
//     surface near, such as the standing wall 0.6 m behind a demolished shed, without labels to
//     tell them apart) — is obsolete only when the session's beams saw through it: over
//     its points and the session's scans, >= min_through sight lines went on past the point
//     and they outnumber the sight lines that stopped at it by through_over_hit (ScanViews::Look,
//     which ignores grazing lines, e.g. along the ground; a sight line is a beam passing within
//     ScanViewParams::through_radius_m of the point, or a no-return direction bin away from any
//     surface's bin). Inside an obsolete voxel a point stays when its own lines hit it at least
//     as often as they saw through it, and at least once (class previously explored: the
//     session could not tell); the others go, also those no line looked at or that were only
//     occluded (a closer return in the same pixel, a kerb or the ground, hides one point long
//     before it hides the voxel: keeping them leaves a removed wall's foot; measured in
//     BENCHMARK.md, "Sight lines that pass near the point"). A changed voxel without that
//     evidence stays as previously explored; an unchanged one stays co-existing.
//     Without views (a session given as one map file) step 4's rule applies.
//  6. Object completion (with views; complete_objects): the changed-but-not-seen-through prior
//     voxels form 26-connected components (ground, vegetation and movable-class voxels left out:
//     the ground stays where a building went, a canopy is seen through while it stands, and
//     vehicles are persistence's business, not structural change). A component that touches
//     at least completion_min_obsolete obsolete voxels and at most completion_max_unchanged
//     unchanged voxels (of the same eligible kinds) per obsolete one is the unseen rest of a
//     removed object (the roof of a demolished house above the beams, the far side of a
//     removed container): it becomes obsolete too, its points removed by step 5's per-point
//     rule, except points whose own label is of the left-out kinds (the terrain at a demolished
//     wall's foot shares the wall's voxels). The unseen top of a standing wall touches the
//     wall's seen, unchanged part and stays.
//
//  7. Emerging needs the prior to have reached its space (with the prior's views: its own
//     scans, or the stored sight lines of a map's sessions), or the prior behind it (with
//     session views only; emerging_behind_m): see DetectVoxelChanges.
//
// Update (VI.D): lifelong map M_t = points of all voxels except obsolete ones; delta map =
// points of obsolete voxels (and, with delta_includes_emerging, those of emerging voxels, so a
// delta log holds both what was removed and what was added). Every output point carries its
// voxel's ChangeClass in `change`. Co-existing voxel keys held by BOTH maps keep the points of
// one side, chosen by CoexistPolicy:
//   kKeepPrior       the prior's points (the map's frame and annotations stay untouched);
//   kKeepSession     the session's points (the freshest geometry);
//   kMergeByDensity  (default) the denser side per voxel, so that a survey-grade prior is not
//                    thinned by a sparse SLAM session and a sparse prior gains density; plus the
//                    sparser side's points in the voxel's sub-cells the denser side leaves empty
//                    (a partial view of a voxel never erases the rest of it).
// Co-existing keys held by one side only keep that side's points under every policy.
//
// Thread safety: pure functions; they use num_threads worker threads.

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/change/observation.h"
#include "core/change/voxelize.h"
#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::change {

enum class CoexistPolicy { kKeepPrior, kKeepSession, kMergeByDensity };
const char* CoexistPolicyName(CoexistPolicy p);
/// "keep_prior" | "keep_session" | "merge_by_density".
Result<CoexistPolicy> ParseCoexistPolicy(const std::string& name);

struct VoxelChangeParams {
  float voxel_size_m = 0.5f;
  int min_points_for_normal = 4;
  float tau_d_m = 0.25f;            // centroid distance threshold tau_d (VI.B)
  float absent_distance_m = 1.0f;   // beyond this the change needs no confirmation
  float tau_normal_cos = 0.8f;      // tau_N: |cos| below confirms a change (~37 deg)
  float min_observed_fraction = 0.5f;  // share of a voxel's points the other map must observe
  bool use_labels = true;           // a differing label confirms a change (0 = unlabelled)
  /// Ground classes (road, parking, sidewalk, terrain, ...) count as one label: their borders
  /// move with label noise, not with the world.
  bool ground_labels_equal = true;
  // ---- line-of-sight evidence for obsolete (with ScanViews; see DetectVoxelChanges) ----
  int min_through = 3;              // point x scan sight lines that passed through the voxel
  float through_over_hit = 2.0f;    // ... and at least this many times its "hit" sight lines
  // ---- object completion (step 6; with ScanViews) ----
  bool complete_objects = true;
  /// Step 7 (with views): "emerging" means something appeared where the prior saw free space or
  /// another surface, not surface the session reaches first (issue 21: three quarters of a
  /// delta map were facades and ground the prior never saw). A connected set of session
  /// voxels that the comparison calls new is emerging only when, for one of them, the prior
  /// holds a point within 0.4 m of the session's sight line up to emerging_behind_m past it
  /// (the surface the new thing now hides from the session's nearest scan, e.g. the facade
  /// behind boards or a container, the yard ground beyond an extension's foot); else it is
  /// newly explored. 2 m: boards stand 0.5 m and containers a metre or two in front of what
  /// they hide; a building's back wall, seen by the prior from another street, is 8 m and
  /// more behind its front (0 = off: every new voxel in the prior's footprint is emerging).
  /// The sight line is also searched up to the same distance in front of the voxel (boards
  /// taken off a facade: the prior's surface stood before it).
  /// New ground (within 0.5 m of the lowest voxel of its column) is emerging only where the
  /// prior's points stand more than 0.5 m above it in the same column (a container taken
  /// away), or where it lies within the xy extent of a connected set of obsolete prior voxels
  /// (a demolished house's floor, whose roof the prior never saw), and it does not link the
  /// voxels standing on it. A set rising above the session's sensor may have been seen by one
  /// face only: its floor is taken as deep as that face is long, and new ground there is
  /// emerging also outside the prior's footprint (which ends a few metres behind the face).
  /// Development seeds 1-10, sessions 2-3: delta recall 0.53 / 0.48 -> 0.91 / 0.87, precision
  /// 0.52 / 0.46 -> 0.50 / 0.45 (BENCHMARK.md "Issue 21, thirteenth session").
  /// ON by default since the tenth session: off, it had been kept because on the held-out town
  /// worlds it cut the recall of the added surface (seed 101, vlp32c: 0.64 -> 0.27, 0.98 ->
  /// 0.36, 0.80 -> 0.02; BENCHMARK.md "Issue 21, seventh session"), most of which is the floor a
  /// demolished house exposed; the removal-extent rule is for that. Development town seeds 11
  /// and 12, sessions 2-3 (BENCHMARK.md "Issue 21, tenth session"): delta precision 0.13-0.46 ->
  /// 0.25-0.65, recall 0.33-0.86 -> 0.28-0.76, F1 better in all eight sessions. Used for a map
  /// prior; a prior of scans uses its own sight lines instead (DetectVoxelChanges).
  float emerging_behind_m = 2.0f;
  /// Sight lines of the emerging_origins nearest scans are tried (any one with the prior behind
  /// will do): the nearest scan alone may not have seen the voxel (occluded, out of its FOV).
  int emerging_origins = 1;
  int completion_min_obsolete = 2;       // obsolete voxels a component must touch
  float completion_max_unchanged = 0.25f;  // unchanged contacts per obsolete contact, at most
  CoexistPolicy coexist = CoexistPolicy::kMergeByDensity;
  /// kMergeByDensity: the sparser side's points also stay where the denser side has no point in
  /// the same sub-cell (voxel_size_m / merge_subdivisions; 1..8; 1 = denser side only).
  int merge_subdivisions = 5;
  bool delta_includes_emerging = true;
  int num_threads = 0;              // 0 = hardware concurrency
};

using ClassCounts = std::array<size_t, kNumChangeClasses>;  // indexed by ChangeClass

struct VoxelChangeResult {
  SemanticVoxelGrid prior_grid;     // V_{t-1}
  SemanticVoxelGrid session_grid;   // V_t
  std::vector<uint8_t> prior_in_overlap, session_in_overlap;  // membership of V^o
  std::vector<uint8_t> A_prior, A_session;  // A_{t-1}, A_t (0 outside the overlap)
  std::vector<uint8_t> prior_class, session_class;  // ChangeClass per voxel
  /// Per prior point, with line of sight (step 5): 1 = removed (obsolete): every point of an
  /// obsolete voxel except those seen as a surface (hit) at least as often as seen through.
  /// Empty without views: every point of an obsolete voxel is removed.
  std::vector<uint8_t> prior_point_removed;
  size_t emerging_without_prior_behind = 0;  // step 7: new session voxels made newly explored
  /// Step 7: emerging voxels whose space a prior beam went through (with the prior's views),
  /// and ground exposed by a removal (the prior's return in front of it is obsolete, or, for a
  /// map prior, it lies in the removal's footprint), counted also where the prior's footprint
  /// did not reach.
  size_t emerging_seen_free = 0, emerging_exposed = 0;
  /// Step 7 with the prior's views: voxels no prior beam passed that are emerging as part of a
  /// new object (a connected set) one of whose voxels a prior beam went through.
  size_t emerging_by_object = 0;
  ClassCounts prior_voxel_counts{}, session_voxel_counts{};
  size_t candidates_without_sight = 0;  // changed prior voxels kept for want of line of sight
  /// Step 5: prior voxels with another session surface within absent_distance_m and no normal
  /// or label change (unchanged for want of evidence) that the session's beams went through.
  size_t band_seen_through = 0;
  /// Per prior voxel with line of sight: 0 unchanged, 1 changed but not seen through, 2 obsolete,
  /// 3 obsolete by object completion (step 6).
  std::vector<uint8_t> prior_sight;
  size_t voxels_completed = 0, objects_completed = 0;  // step 6
};

/// Steps 1-6 above (5 and 6 with session_views), and step 7: with `prior_views` (the prior's
/// own scans when the prior is a session of scans, or the sight lines of the sessions a map
/// prior was built from) a new session voxel is emerging only where the prior's beams went
/// through its space; or where it belongs to a new object (a 26-connected set of new voxels
/// above the ground) through one of whose voxels they went, unless a prior beam toward it
/// stopped in front of it; or where the prior's return in front of it is obsolete now (exposed
/// by a removal: the floor of a removed house, taken as deep as its seen face is long when it
/// rises above the sensor, also beyond the prior's footprint); otherwise it is newly explored.
/// Without them, step 7 is emerging_behind_m's rule.
/// `prior_confirmed` (optional, one flag per prior_static_map point): 1 = the point belongs to
/// an object persistence saw standing where it stood (a prior cluster kept static whose place a
/// session cluster took). Step 5's band rule leaves a voxel whose points are at least half
/// confirmed unchanged; the other rules do not look at it.
/// Fails on invalid clouds or parameters, or a `prior_confirmed` of another size.
Result<VoxelChangeResult> DetectVoxelChanges(const PointCloud& prior_static_map,
                                             const PointCloud& session_static_map,
                                             const ObservedRegion& session_observed,
                                             const ObservedRegion& prior_observed,
                                             const VoxelChangeParams& params = {},
                                             const ScanViews* session_views = nullptr,
                                             const ScanViews* prior_views = nullptr,
                                             const std::vector<uint8_t>* prior_confirmed = nullptr);

struct MapUpdate {
  PointCloud lifelong_map;  // M_t, with `change`
  PointCloud delta_map;     // obsolete (+ emerging) points, with `change`
  ClassCounts lifelong_point_counts{};
  ClassCounts delta_point_counts{};
  size_t prior_points_dropped_coexisting = 0;    // replaced by denser/ chosen session points
  size_t session_points_dropped_coexisting = 0;  // the prior's points were kept instead
};

/// The update of VI.D from a detection over the same two clouds.
Result<MapUpdate> UpdateMap(const PointCloud& prior_static_map,
                            const PointCloud& session_static_map,
                            const VoxelChangeResult& changes, const VoxelChangeParams& params = {});

/// Per-point class from per-voxel classes (points of voxel v get classes[v]).
std::vector<uint8_t> PointClasses(const SemanticVoxelGrid& grid,
                                  const std::vector<uint8_t>& voxel_classes, size_t num_points);

}  // namespace mapkeep::change
