#pragma once
// Place database of a map version and sequence matching of a session's first keyframes
// against it (SeqSLAM-style), giving candidate start poses (T_map_session) for the alignment's
// fine stage. Seed 002 section III; the quality gate of the alignment decides.

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/place/descriptor.h"
#include "core/place/dom.h"

namespace mapkeep::place {

struct PlaceDbParams {
  DomParams dom;
  DescriptorParams descriptor;
  float grid_spacing_m = 4.0f;        // database places on a regular grid over the map
  float sensor_height_m = 1.8f;       // sensor above the local ground at a database place
  float ground_cell_m = 1.0f;         // cell of the 2-D ground/free-space analysis
  float clearance_min_m = 0.4f;       // a place needs free space from ground+min ...
  float clearance_max_m = 2.2f;       // ... to ground+max (the robot must fit there)
  int min_points_in_window = 500;     // places that see too little are skipped
};

struct Place {
  Eigen::Vector3d position_map;  // sensor position (x, y, ground + sensor height)
  double ground_z = 0;
  PlaceDescriptor descriptor;    // computed in map axes (yaw 0)
};

class PlaceDatabase {
 public:
  /// Builds the database from a map (map frame). Cost ~ number of places x window points.
  static PlaceDatabase Build(const PointCloud& map, const PlaceDbParams& params,
                             const std::function<void(double)>& progress = {});

  const std::vector<Place>& places() const { return places_; }
  const PlaceDbParams& params() const { return params_; }
  /// Index of the place nearest to (x, y) within max_distance_m, or -1.
  int Nearest(double x, double y, double max_distance_m) const;

  /// Versioned little-endian bytes (for a map-store attachment) and back.
  std::vector<uint8_t> Serialize() const;
  static Result<PlaceDatabase> Deserialize(const std::vector<uint8_t>& bytes);

 private:
  void Index();
  PlaceDbParams params_;
  std::vector<Place> places_;
  // 2-D grid index over places.
  double x0_ = 0, y0_ = 0;
  int nx_ = 0, ny_ = 0;
  std::vector<int32_t> cell_place_;
};

/// One keyframe of the query session: its DOM descriptor and pose in the session frame.
struct QueryKeyframe {
  Eigen::Isometry3d T_session_robot = Eigen::Isometry3d::Identity();
  double ground_height_below_sensor_m = 1.8;  // sensor height above the ground it sees
  PlaceDescriptor descriptor;
  /// Descriptors of the same DOM projected at centres shifted by `offsets` (robot frame, x/y
  /// in metres; offsets[0] = 0 is `descriptor`). A database place is up to a grid half-diagonal
  /// from the robot, and the polar spectrum is rotation- but not translation-invariant: the
  /// shifted centres put one of them within ~1 m of a place wherever the robot is.
  std::vector<Eigen::Vector2d> offsets;
  std::vector<PlaceDescriptor> shifted;
};

struct KeyframeParams {
  DomParams dom;
  DescriptorParams descriptor;
  float keyframe_spacing_m = 3.0f;  // a keyframe every this much travel
  int max_keyframes = 8;            // the session's first N keyframes
  int min_scans_before_first = 3;   // let the DOM accumulate before the first keyframe
  int query_offset_steps = 1;       // shifted centres: (2n+1)^2 on a grid ...
  float query_offset_m = 1.35f;     // ... of this spacing (~ a third of the place grid)
};

/// Runs DOM over the session's scans (points in the sensor frame, T_session_scan poses) and
/// returns the first N keyframes.
std::vector<QueryKeyframe> BuildKeyframes(const std::vector<PointCloud>& scans_sensor,
                                          const std::vector<Eigen::Isometry3d>& T_session_scan,
                                          const KeyframeParams& params);

struct LocateParams {
  int candidates_per_keyframe = 8;  // top-K database matches per keyframe as seeds
  int max_results = 5;
  float max_predicted_offset_m = 0; // 0 = grid_spacing (a keyframe's nearest place)
  float merge_distance_m = 3.0f;    // hypotheses closer than this (and 15 deg) are merged
};

struct StartCandidate {
  Eigen::Isometry3d T_map_session = Eigen::Isometry3d::Identity();
  double score = 0;           // mean descriptor distance over the sequence (lower is better)
  int matched_keyframes = 0;  // keyframes whose predicted position had a place
  int seed_place = -1;
};

/// Sequence matching: every top-K match of every keyframe proposes T_map_session (position of
/// the place, yaw from the polar correlation); each proposal is scored by the descriptor
/// distances of all keyframes at the places their predicted positions fall on.
std::vector<StartCandidate> LocateSession(const PlaceDatabase& db,
                                          const std::vector<QueryKeyframe>& keyframes,
                                          const LocateParams& params = {});

}  // namespace mapkeep::place
