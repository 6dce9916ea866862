#pragma once
// Objects without labels, and objects no larger than an object can be (issue 21).
//
// Most robots run no segmentation network, so the persistence stage must find the things that
// can come and go by geometry alone: FindGeometricObjects takes the points between
// min_height_m and max_height_m above the local ground (the lowest point within a few cells),
// links them into connected components, and keeps the components whose size and shape are
// those of a movable object — a walker, a bin, a car, a van, a trailer: no longer than the
// longest vehicle, no wider than a truck, not a thin wall, not the lower part of something that
// goes on above the height slice (a trunk, a pole, a facade). What such an object is (parked
// for good, re-parked, gone) is then decided by the same cross-session evidence as for labelled
// clusters. Labels, when present, add evidence; they are not required.
//
// SplitOversized cuts a cluster longer than any object of its kind at the emptiest places along
// its principal axis (the gaps between cars parked in a row, which DBSCAN bridges through a few
// points), so that a row of parked cars is not one "object".
//
// Thread safety: pure functions.

#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace mapkeep::persistence {

/// The rectangle on the principal xy axes of a point set, spanning the 1st-99th percentile along
/// each (a few stray points do not stretch it). axes.col(0) is the major axis.
struct PrincipalFootprint {
  bool valid = false;
  Eigen::Matrix2f axes = Eigen::Matrix2f::Identity();
  Eigen::Vector2f centre = Eigen::Vector2f::Zero();
  float lo[2] = {0, 0}, hi[2] = {0, 0};  // along axes.col(0), axes.col(1)
  float length() const { return hi[0] - lo[0]; }
  float width() const { return hi[1] - lo[1]; }
  /// Coordinates of q on the principal axes.
  Eigen::Vector2f Local(const Eigen::Vector3f& q) const {
    return axes.transpose() * (q.head<2>() - centre);
  }
};
PrincipalFootprint ComputePrincipalFootprint(const std::vector<Eigen::Vector3f>& pts);

struct GeometricObjectParams {
  /// Ground: the lowest point within ground_window_cells of a cell of ground_cell_m. A car is
  /// at most ~2.6 m wide and a sensor sees no ground under it, so the cells under its middle
  /// find ground within 2 cells of 1 m.
  float ground_cell_m = 1.0f;
  int ground_window_cells = 2;
  /// The height slice of movable objects. Below 0.3 m: the ground itself (range noise, kerbs,
  /// relief within the window). Above 4.5 m: nothing movable (a truck or a bus is 4 m tall).
  float min_height_m = 0.3f;
  float max_height_m = 4.5f;
  /// A second, lower slice (FindGeometricObjects runs both): a car or a van with a roof box is
  /// below 2.5 m, and street trees' crowns begin above what traffic needs to pass under them, so
  /// a car parked under a tree is its own component here.
  float car_max_height_m = 2.5f;
  /// Components: slice points linked through cells of link_m (DBSCAN's eps, 0.5 m).
  float link_m = 0.5f;
  /// A movable object: the longest is an articulated bus or a trailer (13 m), the widest a
  /// truck (3.5 m with its mirrors); its top is at least 0.8 m above the ground (a bin, a child)
  /// and lies below max_height_m - top_margin_m (otherwise the component is the lower part of
  /// something taller, cut by the slice: a trunk, a pole, a facade).
  float max_length_m = 13.0f;
  float max_width_m = 3.5f;
  float min_top_m = 0.8f;
  float top_margin_m = 0.3f;
  /// Thin walls and fences: narrower than this and longer than wall_min_length_m. A car seen
  /// from one side still shows its roof, 0.5 m and more across.
  float wall_max_width_m = 0.35f;
  float wall_min_length_m = 2.5f;
  /// Objects linked through the gap between them are cut there: 0.4 m is less than the space
  /// left between cars parked in a row or side by side (a door's clearance); a gap must also be
  /// three times the points' median spacing along the object (SplitOversized).
  float min_gap_m = 0.4f;
  size_t min_points = 10;
};

struct GeometricObjects {
  std::vector<std::vector<uint32_t>> objects;  // point indices per object
  std::vector<uint8_t> is_object;              // per point: in some object
  size_t components = 0;                       // components of the slice before the shape test
};

/// Movable-looking objects among `points` (map frame, z up). `use` (may be empty) masks the
/// points to consider (e.g. those not already removed as dynamic).
GeometricObjects FindGeometricObjects(const std::vector<Eigen::Vector3f>& points,
                                      const std::vector<uint8_t>& use,
                                      const GeometricObjectParams& params = {});

/// The longest object of a SemanticKITTI class (m): cars and vans 6.5, trucks, buses and other
/// vehicles 13, people 1.5, two-wheelers 2.5, anything else 13 (the geometric limit).
float MaxObjectLength(uint16_t semantic_class);

/// Splits the point set `members` (indices into points) along its principal xy axis,
/// recursively: at the widest empty stretch when it exceeds min_gap_m and three times the
/// points' median spacing along the axis, with 10 points on either side (0 = no gap cuts: two
/// objects linked through the gap between them); else, while its footprint is longer than
/// max_length_m, at the emptiest 0.2 m bin at least 1 m from either end, or in the middle when
/// no bin holds less than a quarter of the median bin (two touching cars are still two
/// objects, and halves of one long object are compared across sessions as halves). Pieces keep
/// the input order of their points.
std::vector<std::vector<uint32_t>> SplitOversized(const std::vector<Eigen::Vector3f>& points,
                                                  std::vector<uint32_t> members, float max_length_m,
                                                  float min_gap_m = 0.0f);

}  // namespace mapkeep::persistence
