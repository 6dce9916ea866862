#pragma once
// Session alignment (issue 5): places a session in the map's frame without ever moving the map
// (LLMF, seed 001: annotated operational points of the prior stay valid). Only T_map_session is
// estimated; the caller applies it.
//
//   1. guess: when a guess is given (session.json "initial_guess" or the caller), GICP from it;
//      if the result passes the quality gate the coarse search is skipped (path "guess").
//   2. coarse (LLMF multi-view projection): BEV images of both clouds at the same resolution,
//      ORB features, NNDR ratio test, RANSAC over a rigid 2-D motion at known scale (x, y, yaw;
//      core/align/ransac.h) -> top-K hypotheses; z (and roll/pitch when they differ) from the
//      ground heights of the overlapping BEV cells (path "coarse").
//   3. fine: GICP (core/align/gicp.h) from each hypothesis; the best one that passes the gate
//      is taken.
//   4. quality gate: explicit thresholds (overlap, inlier ratio, RMSE, coarse/fine agreement);
//      a rejected session has accepted = false and a reason such as "overlap 12% below 30%".
//
// Frames: map_region in the map frame, session_map in the session frame; T_map_session maps
// session points into the map frame. Thread safety: a pure function of its inputs.

#include <optional>
#include <string>
#include <vector>

#include "core/align/gicp.h"
#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::align {

/// Quality gate thresholds. A result is accepted only when all hold.
///
/// Every ratio is measured on the overlap, not on the whole session (issue 21): robots explore
/// streets the map has never seen, so a right pose of a session that overlaps the map by a third
/// has two thirds of its points without a counterpart, and a ratio of the whole session refuses
/// it. The overlap of a session point is the map's occupancy around it (cells of
/// AlignParams::overlap_cell_m): in the BEV for the inlier ratio, in 3-D (the point's cell or a
/// neighbour holds map points) for structure, so that a facade the map saw only the foot of is
/// no evidence against the pose. Enough overlap is an absolute amount (area, matched
/// structure), which is what the pose's observability depends on, not its share.
struct QualityGate {
  /// Share of the session's occupied BEV cells that the map also occupies (whole session).
  /// 0 = not gated: the absolute overlap area below decides. Kept for callers that want the old
  /// behaviour (a survey that must lie inside the map).
  double min_overlap = 0.0;
  /// Overlap area (BEV cells of overlap_cell_m occupied by both, in m^2). 400 m^2 is a 20 m x
  /// 20 m patch, about what one scan of a street sees densely within 10 m of the sensor: less
  /// than that rarely holds structure in two directions, which GICP needs to fix x, y and yaw.
  double min_overlap_area_m2 = 100.0;
  /// GICP inlier ratio (points within fine.inlier_distance_m) of the session points in the
  /// map's BEV cells.
  double min_inlier_ratio = 0.40;
  /// Inlier ratio of the session's structure points (points more than 0.5 m above the lowest
  /// point of a 1 m cell spanning more than 1 m of height: walls, poles, trees) that have map
  /// points in their 3-D neighbourhood. Flat ground matches anywhere; structure does not, so this
  /// is what rejects another site.
  double min_structure_inlier_ratio = 0.40;
  /// Matched structure, as an area: structure inliers x prefilter voxel^2. 25 m^2 is one
  /// 5 m x 5 m facade patch; below that a pose rests on ground alone.
  double min_structure_inlier_area_m2 = 25.0;
  double max_rmse_m = 0.20;           // GICP RMSE over inliers
  double max_disagreement_m = 2.0;    // |coarse - fine| translation
  double max_disagreement_deg = 5.0;  // |coarse - fine| rotation
  /// |guess - fine| when GICP started from a given guess. A guess is a hint (GNSS, a robot's
  /// odometry frame, an operator's click): a few metres and degrees off are normal, and a fine
  /// pose that the evidence above supports is not wrong for having moved that far from it
  /// (align_bench: guesses 2 m / 5 deg off the truth converged to 0.003-0.016 m and were
  /// refused by the coarse limits). Beyond 6 m / 15 deg the coarsest GICP stage (correspondences
  /// of 3 m) cannot have walked there from the guess, so the result is another local minimum.
  double max_guess_disagreement_m = 6.0;
  double max_guess_disagreement_deg = 15.0;
};

/// Coarse (LLMF projection) parameters.
struct CoarseParams {
  double bev_resolution_m = 0.25;     // BEV pixel size; raised automatically to fit max_image_px
  int max_image_px = 2500;            // longer image side limit
  double feature_height_range_m = 6.0;  // height above ground mapped to 0..255 for ORB
  double ground_percentile = 5.0;     // percentile of z taken as each cloud's ground
  int orb_features = 5000;
  int orb_fast_threshold = 10;
  double nndr_ratio = 0.8;            // Lowe's ratio test (nearest / second nearest)
  bool cross_check = false;           // also require the reverse match to agree
  int ransac_iterations = 5000;
  double ransac_inlier_m = 0.75;
  int min_inliers = 8;
  int top_k = 4;                      // hypotheses refined through GICP when ambiguous
  double min_relative_inliers = 0.3;  // hypotheses with fewer RANSAC inliers than this share
                                      // of the best one's are not tried
  uint64_t seed = 42;
  bool estimate_tilt = true;          // roll/pitch from the ground-height differences
  double min_tilt_deg = 0.2;          // below this, roll/pitch are left at zero
};

struct AlignParams {
  CoarseParams coarse;
  GicpParams fine;
  QualityGate gate;
  float prefilter_voxel_m = 0.2f;     // both clouds are voxel-filtered before anything (0 = off)
  /// GICP stages whose voxel is below prefilter_voxel_m run on the clouds as given (not
  /// prefiltered): the session, and the map cropped to the cells of full_resolution_crop_cell_m
  /// the session occupies (after the coarser stages' T_map_session) and their neighbours.
  /// Otherwise such a stage sees only prefilter-sized detail (the 0.1 m stage of the default
  /// schedule ran on 0.2 m data). The gate's measures (overlap, inlier ratios, RMSE) stay on the
  /// prefiltered clouds, so its calibration does not move.
  /// Measured (2026-12-18): real Velodyne pair from a guess, prefilter 0.3 m: 0.159 deg from the
  /// reference pose (unprefiltered 0.156; off 0.255), 0.2 m: 0.159 (off 0.233). change_bench
  /// campus s12: no effect (0.001 deg either way since RunGicp re-centres). align_bench 1 M
  /// session on the 10 M map: the stage's map crop 8.4 M points, 687 k after its 0.1 m filter;
  /// 12.5-13.5 s (fine 9.8-11.6) off, 17.8-18.1 s (fine 15.5-16.2) on, back to back on a loaded
  /// 2-vCPU machine; prefilter 0.1 m instead took 50.6 s (fine 47.1).
  bool full_resolution_fine = true;
  /// Source points of those stages after their voxel filter; above it every k-th point is kept
  /// (GicpParams::max_source_points; 0 = all). Velodyne pair: half the 0.1 m stage's points
  /// move the pose by 0.017-0.027 deg, a third by 0.04. change_bench campus (1.55 M raw session
  /// points, 822 k at 0.1 m) thins to 164 k; align_bench's 10 M case (137 k at 0.1 m) is not capped.
  int full_resolution_max_source_points = 200000;
  /// Cell of the map crop of those stages (dilated by one cell; at least the stage's
  /// correspondence distance). 0.5 m kept 596 k instead of 687 k points on align_bench's 10 M
  /// map and saved no measurable time: the map is that dense around the session.
  float full_resolution_crop_cell_m = 1.0f;
  float overlap_cell_m = 1.0f;        // BEV cell size of the overlap measure
  /// Hypotheses are first screened with the GICP stages whose voxel is >= this (cheap); only
  /// the best screened ones are refined through the whole schedule.
  float screen_voxel_m = 0.5f;
  int screen_max_iterations = 15;     // GICP iterations per screening stage
  int max_refined = 2;                // screened hypotheses refined (best first) until accepted
  bool use_guess = true;              // try GICP from the guess first when one is given
  bool coarse_if_guess_fails = true;  // fall back to the coarse search
  int num_threads = 0;                // 0 = hardware concurrency
};

struct AlignResult {
  Isometry3d T_map_session = Isometry3d::Identity();
  // fine (GICP) quality of T_map_session
  double fitness = 0.0;
  double inlier_ratio = 0.0;
  double structure_inlier_ratio = 0.0;  // see QualityGate::min_structure_inlier_ratio
  double rmse_m = 0.0;
  double overlap = 0.0;                 // share of the session's BEV cells the map occupies
  double overlap_area_m2 = 0.0;         // BEV area both occupy
  /// Whole-session ratios (every prefiltered session point / structure point), for reports:
  /// the gate uses the overlap ratios above.
  double session_inlier_ratio = 0.0;
  double session_structure_inlier_ratio = 0.0;
  size_t structure_inliers = 0;         // structure points matched (in the overlap)
  double structure_inlier_area_m2 = 0.0;
  int iterations = 0;
  bool converged = false;
  /// Which path produced T_map_session: "guess" (GICP from the given guess), "coarse" (LLMF
  /// BEV ORB + RANSAC, then GICP), "coarse+tilt" (coarse with roll/pitch from the ground),
  /// "none" (nothing usable).
  std::string path = "none";
  // coarse stage
  Isometry3d T_map_session_coarse = Isometry3d::Identity();  // the start of the accepted GICP
  double coarse_fine_translation_m = 0.0;  // |coarse - fine|
  double coarse_fine_rotation_deg = 0.0;
  int coarse_matches = 0;      // after the ratio test
  int coarse_inliers = 0;      // RANSAC inliers of the chosen hypothesis
  int hypotheses_tried = 0;    // GICP runs (guess included)
  double coarse_time_s = 0.0;
  double fine_time_s = 0.0;
  // gate
  bool accepted = false;
  std::string rejection_reason;  // "" when accepted, e.g. "overlap 12% below 30%"
};

/// Aligns `session_map` (session frame) onto `map_region` (map frame). Returns a non-OK Status
/// only for unusable input (too few points, non-finite values); a session that cannot be
/// placed is an OK Result with accepted == false and a reason.
Result<AlignResult> AlignSession(const PointCloud& map_region, const PointCloud& session_map,
                                 const AlignParams& params = {},
                                 std::optional<Isometry3d> guess = std::nullopt);

/// FailedPrecondition carrying the rejection reason when !result.accepted, else OK.
Status GateStatus(const AlignResult& result);

/// BEV occupancy of the map at `cell_m` (the overlap measure of the quality gate).
class OverlapIndex {
 public:
  OverlapIndex(const std::vector<Eigen::Vector3f>& map_points, float cell_m);
  /// Share of the session's occupied cells (after T_map_session) occupied by the map.
  double Overlap(const std::vector<Eigen::Vector3f>& session_points,
                 const Isometry3d& T_map_session) const {
    return Measure(session_points, T_map_session).share;
  }
  struct Measures {
    double share = 0.0;    // of the session's occupied cells, those the map occupies
    double area_m2 = 0.0;  // area of the cells both occupy
  };
  Measures Measure(const std::vector<Eigen::Vector3f>& session_points,
                   const Isometry3d& T_map_session) const;
  /// Whether the map occupies the BEV cell of p (map frame).
  bool Contains(const Eigen::Vector3f& p) const;
  float cell_m() const { return cell_m_; }

 private:
  float cell_m_;
  std::vector<int64_t> cells_;  // sorted keys
};

/// A session made of scans + poses (T_session_scan), aligned as its accumulated session map.
struct ScanSessionAlignment {
  AlignResult alignment;
  std::vector<Isometry3d> T_map_scan;  // T_map_session * T_session_scan, per scan (the given
                                       // poses are kept; only the session frame moves)
  size_t session_map_points = 0;       // after voxel filtering
};

/// Accumulates the scans (sensor frame) through T_session_scan into one voxel-filtered
/// (`accumulate_voxel_m`) session map and aligns that.
Result<ScanSessionAlignment> AlignScanSession(const PointCloud& map_region,
                                              const std::vector<PointCloud>& scans_sensor,
                                              const std::vector<Isometry3d>& T_session_scan,
                                              const AlignParams& params = {},
                                              std::optional<Isometry3d> guess = std::nullopt,
                                              float accumulate_voxel_m = 0.1f);

/// T_map_scan[i] = T_map_session * T_session_scan[i].
std::vector<Isometry3d> ComposeScanPoses(const Isometry3d& T_map_session,
                                         const std::vector<Isometry3d>& T_session_scan);

}  // namespace mapkeep::align
