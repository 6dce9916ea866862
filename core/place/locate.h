#pragma once
// Where does the session start? Place recognition proposes start poses, the alignment's fine
// stage and quality gate decide (issue 9). Nothing here moves the map.

#include <optional>
#include <string>
#include <vector>

#include "core/align/aligner.h"
#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/place/place_db.h"

namespace mapkeep::place {

struct LocateVerifyParams {
  LocateVerifyParams() {
    // Screening is cheap: many candidates, so that the right one is among them even when the
    // descriptor ranks a similar-looking place first.
    locate.max_results = 128;
    locate.candidates_per_keyframe = 32;
    // Without any guess a wrong place that happens to fit (flat ground everywhere, repeated
    // building layouts) must not pass: the gate is stricter than for a session with a guess.
    // Measured on simulated sites: right places give inlier ratios 0.8-0.9, wrong ones <= 0.5.
    // Both on the overlap (QualityGate): a session that explores beyond the map is not refused
    // for the part the map never saw (issue 21); its overlap is the gate's absolute area.
    align.gate.min_inlier_ratio = 0.65;
  }
  KeyframeParams keyframes;
  LocateParams locate;
  align::AlignParams align;     // its gate decides; coarse search is not used here
  float session_voxel_m = 0.2f; // accumulated session map for the verification
  // Verification in two steps. Screening: every candidate (up to max_verified, best
  // place-recognition score first) is corrected by a correlative search of the session's
  // structure cells (BEV cells with points 0.7-3 m above the local ground) over the map's, within
  // a grid place (screen_range_m) and a few degrees; its score is the share of the session's
  // structure cells that land on map structure. Refinement: the plausible candidates (share >=
  // screen_min_share), best share first, at most max_refined, go through GICP (the whole fine
  // schedule) from their screened pose and the alignment's gate; the first that passes is
  // accepted.
  int max_verified = 128;       // candidates screened (~10 ms each)
  int max_refined = 2;          // screened candidates refined through GICP + gate
  float screen_cell_m = 0.5f;
  int screen_max_cells = 4000;  // session structure cells used (evenly subsampled)
  double screen_range_m = 3.5;  // +- in x and y (a candidate is within a grid place of the truth)
  double screen_step_m = 0.5;
  double screen_yaw_range_deg = 6.0;
  double screen_yaw_step_deg = 1.5;
  double screen_min_share = 0.4;
  /// GICP schedule of the refinement (from a screened pose, within ~0.5 m and ~1 deg). Ends at
  /// 0.25 m: the start pose has to be good to decimetres and a degree, not better (the
  /// session's alignment refines it further); halves the cost of the 0.1 m stage.
  std::vector<float> refine_schedule_m = {0.5f, 0.25f};
  /// The accepted candidate is then polished by the alignment's own finest stages from its
  /// refined pose (one candidate only, so the 0.1 m stage is affordable): the returned pose is
  /// what the session's alignment would give from that guess. Empty: no polish.
  std::vector<float> polish_schedule_m = {0.25f, 0.1f};
  float crop_margin_m = 10.0f;  // map cropped to the session footprint at the candidate + this
};

struct VerifiedCandidate {
  StartCandidate candidate;
  bool tried = false;            // screened
  bool refined = false;          // went through the whole schedule and the gate
  bool polished = false;         // accepted and polished (polish_schedule_m) through the gate
  double screen_score = 0;       // share of the session structure on map structure
  align::AlignResult alignment;  // valid when tried (the refined result when refined)
};

struct LocateResult {
  std::vector<VerifiedCandidate> candidates;  // best place-recognition score first
  int accepted_index = -1;                    // the refined candidate that passed the gate
  size_t keyframes = 0;
  double place_time_s = 0;                    // keyframes + database matching
  double verify_time_s = 0;
  bool accepted() const { return accepted_index >= 0; }
  const align::AlignResult* alignment() const {
    return accepted() ? &candidates[accepted_index].alignment : nullptr;
  }
};

/// Map points within the session footprint (`session_box`, session frame) placed by
/// T_map_session, grown by margin_m in x and y (all heights kept).
PointCloud CropMapAround(const PointCloud& map, const Eigen::AlignedBox3f& session_box,
                         const Eigen::Isometry3d& T_map_session, float margin_m);

/// Screening of one candidate (see LocateVerifyParams): the correlative search of the session's
/// structure cells (session frame) over the map's (map_crop, map frame) around T_map_session,
/// rotating about `pivot_session` (a session-frame point, e.g. the trajectory's centre).
/// Returns the corrected T_map_session; `share` gets the share of the session's structure cells
/// that land on map structure there.
Eigen::Isometry3d ScreenCandidate(const PointCloud& map_crop, const PointCloud& session,
                                  const Eigen::Isometry3d& T_map_session,
                                  const Eigen::Vector2d& pivot_session,
                                  const LocateVerifyParams& params, double* share);

/// Locates a session given as scans (sensor frame) + T_session_scan in `map` (map frame),
/// using `db` (built from the same map). A non-OK Status only for unusable input.
Result<LocateResult> LocateAndVerify(const PointCloud& map, const PlaceDatabase& db,
                                     const std::vector<PointCloud>& scans_sensor,
                                     const std::vector<Eigen::Isometry3d>& T_session_scan,
                                     const LocateVerifyParams& params = {});

}  // namespace mapkeep::place
