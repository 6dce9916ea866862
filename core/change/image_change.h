#pragma once
// Image-based change detection and map update (LLMF, seed 001): both static maps are projected
// to bird's-eye-view images on ONE pixel grid (core/align/projection.h), a change mask is found
// in 2-D, and its cells are back-projected to the 3-D points to remove (prior) and to add
// (session). The prior's points and frame are otherwise untouched:
//   M_t = (M_{t-1} \ P_remove) u P_add.
//
// Classical detector (default):
//  1. per-channel images: max height and occupancy of each map, the max height of each map's
//     3x3 neighbourhood (a max filter) and the ground (min filter of both maps' min height over
//     ground_window_px); an empty pixel counts as ground level, so sparse sampling (gaps between
//     beam rings) is not taken for change;
//  2. per-channel differences: removed where the prior's height exceeds the session's
//     neighbourhood height (or the session has nothing there), added where the session's
//     exceeds the prior's; the removed test only counts where the session observed the prior's
//     top point, the added test only where the prior observed the session's (observation.h);
//  3. an adaptive threshold on the height difference: max(min_height_change_m, median + k *
//     1.4826 * MAD) over pixels occupied in both (robust to the residual misalignment);
//  4. morphology: closing with a morph_kernel_px square (joins a wall's broken trace), then an
//     optional opening (open_kernel_px; off by default: walls are one pixel thin in a BEV and
//     an opening would erase exactly them);
//  5. connected components (8-connected), those under min_area_px dropped;
//  6. the change area ratio CAR = changed pixels / compared pixels (occupied in both or
//     changed), as LLMF's CAR over the overlap.
// Back-projection: a prior point in a removed cell is removed when it lies above the session's
// neighbourhood height + point_height_margin_m and the session observed it; a session point in
// an added cell is added when it lies above the prior's neighbourhood height + margin. Session
// points outside the prior's observed region are added as newly explored. Per-point update
// labels use ChangeClass: removed -> kObsolete, added -> kEmerging, new area -> kNewlyExplored,
// other prior points -> kCoExisting when the session observed them, else kPreviouslyExplored.
//
// Learned detector (optional, kind = kLearned): a user-provided ONNX model run through OpenCV
// dnn on 512x512 tiles (the last row/column of tiles overlaps the previous one). Contract:
//   input  "any name", float32 NCHW 1x4x512x512: channel 0 prior max height, 1 prior density,
//          2 session max height, 3 session density; heights normalised to [0,1] over the
//          common z range of both maps, density log(1+n)/log(1+n_max); 0 where empty.
//   output float32 1x1x512x512 (probability of change) or 1x2x512x512 (softmax; channel 1 =
//          change). mask = output > learned_threshold. Whether a changed pixel is removed or
//          added is decided by the sign of the height difference, as for the classical detector.
//
// Thread safety: pure functions.

#include <cstdint>
#include <string>
#include <vector>

#include "core/change/observation.h"
#include "core/change/voxel_change.h"
#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::change {

enum class ImageDetectorKind { kClassical, kLearned };

struct ImageChangeParams {
  double resolution_m = 0.25;          // BEV pixel size
  float min_height_change_m = 0.5f;    // floor of the adaptive threshold
  double adaptive_k = 4.0;             // threshold = max(floor, median + k * 1.4826 * MAD)
  int neighbourhood_px = 3;            // max-filter size for the other map's height
  int ground_window_px = 41;           // min-filter size of the ground image (~10 m)
  int morph_kernel_px = 3;             // closing kernel (odd; 1 = off)
  int open_kernel_px = 1;              // opening kernel after the closing (1 = off)
  int min_area_px = 6;                 // components smaller are dropped
  float point_height_margin_m = 0.3f;  // back-projection height gate
  size_t max_pixels = size_t{64} << 20;
  ImageDetectorKind kind = ImageDetectorKind::kClassical;
  std::string onnx_model_path;         // kLearned
  float learned_threshold = 0.5f;
};

struct ImageChangeResult {
  int width_px = 0, height_px = 0;
  double resolution_m = 0.0, origin_x_m = 0.0, origin_y_m = 0.0;
  /// Per pixel (row-major, row 0 = largest y): 0 none, 1 removed, 2 added.
  std::vector<uint8_t> mask;
  double height_threshold_m = 0.0;
  size_t compared_pixels = 0, removed_pixels = 0, added_pixels = 0;
  size_t components_kept = 0, components_dropped = 0;
  double change_area_ratio = 0.0;  // CAR
  std::vector<uint8_t> prior_class, session_class;  // ChangeClass per point
};

/// Errors: bad parameters, images over max_pixels, an unreadable ONNX model or one that does
/// not follow the contract (for kLearned).
Result<ImageChangeResult> DetectImageChanges(const PointCloud& prior_static_map,
                                             const PointCloud& session_static_map,
                                             const ObservedRegion& session_observed,
                                             const ObservedRegion& prior_observed,
                                             const ImageChangeParams& params = {});

/// M_t = prior points not obsolete + session points emerging or newly explored; delta = the
/// obsolete prior points + the emerging session points. Both carry `change`.
Result<MapUpdate> UpdateMapFromImage(const PointCloud& prior_static_map,
                                     const PointCloud& session_static_map,
                                     const ImageChangeResult& changes);

/// Loads an ONNX model with OpenCV dnn and checks that it runs on a 1x4x512x512 input with an
/// output following the contract above. NotFound / InvalidArgument with the reason otherwise.
Status CheckChangeModel(const std::string& onnx_path);

}  // namespace mapkeep::change
