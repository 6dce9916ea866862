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
    locate.max_results = 8;
    // Without any guess a wrong place that happens to fit (flat ground everywhere, repeated
    // building layouts) must not pass: the gate is stricter than for a session with a guess.
    // Measured on simulated sites: right places give inlier ratios 0.8-0.9, wrong ones <= 0.5.
    align.gate.min_inlier_ratio = 0.65;
    align.gate.min_overlap = 0.5;
  }
  KeyframeParams keyframes;
  LocateParams locate;
  align::AlignParams align;     // its gate decides; coarse search is not used here
  float session_voxel_m = 0.2f; // accumulated session map for the verification
  int max_verified = 8;         // candidates tried through GICP + gate, best score first
};

struct VerifiedCandidate {
  StartCandidate candidate;
  bool tried = false;
  align::AlignResult alignment;  // valid when tried
};

struct LocateResult {
  std::vector<VerifiedCandidate> candidates;  // best place-recognition score first
  int accepted_index = -1;                    // first candidate whose alignment passed the gate
  size_t keyframes = 0;
  double place_time_s = 0;                    // keyframes + database matching
  double verify_time_s = 0;
  bool accepted() const { return accepted_index >= 0; }
  const align::AlignResult* alignment() const {
    return accepted() ? &candidates[accepted_index].alignment : nullptr;
  }
};

/// Locates a session given as scans (sensor frame) + T_session_scan in `map` (map frame),
/// using `db` (built from the same map). A non-OK Status only for unusable input.
Result<LocateResult> LocateAndVerify(const PointCloud& map, const PlaceDatabase& db,
                                     const std::vector<PointCloud>& scans_sensor,
                                     const std::vector<Eigen::Isometry3d>& T_session_scan,
                                     const LocateVerifyParams& params = {});

}  // namespace mapkeep::place
