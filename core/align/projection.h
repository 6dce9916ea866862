#pragma once
// Multi-view projections of a point cloud (LLMF, seed 001, "multi-view point cloud projection"):
// a bird's-eye view (BEV, onto the x-y plane) and a front view (FV, onto the x-z plane) over a
// bounding box at a fixed resolution, with the exact pixel <-> 3-D cell mapping both ways and
// the list of points that fell in each pixel (for back-projecting image masks to points, as the
// image-based change detector does).
//
// Image code: OpenCV types appear in this header on purpose (cv::Mat images).
//
// Pixel convention (both views): an image axis u (columns) and an image axis v (rows, drawn
// upwards), with a collapsed depth axis w:
//   BEV: u = x, v = y, w = z          FV: u = x, v = z, w = y
// Column c covers u in [origin_u + c*res, origin_u + (c+1)*res); row r covers
// v in [origin_v + (height-1-r)*res, origin_v + (height-r)*res) (row 0 is the top = largest v),
// w in [depth_min, depth_max]. Cells are half-open on the upper side except at the box's far
// faces, where points on the face itself are counted in the last cell.
//
// HSV encoding (the seed's equations were lost in the text conversion; this is our reading of
// them): per pixel, hue = 120 * h (OpenCV hue units, 0..240 degrees: blue -> red) with h the
// cell's highest coordinate along the view's "height" axis normalised to [0,1] over the box
// (BEV: max z; FV: nearest depth, i.e. min y); saturation = 255 * d with d = log(1 + n) /
// log(1 + n_max) the normalised density (n points in the cell); value = 255 * i with i the mean
// intensity normalised over the 2nd..98th percentile, or 255 when the cloud has no intensity.
// Empty cells are black (V = 0).

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <opencv2/core.hpp>

#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::align {

enum class ProjectionView { kBev, kFront };

/// The geometry of a projection image: which 3-D cell each pixel stands for. Plain data, cheap
/// to copy; two clouds projected with the same grid have pixel-aligned images.
struct ProjectionGrid {
  ProjectionView view = ProjectionView::kBev;
  double origin_u_m = 0.0;   // lower corner along u (BEV: x_min, FV: x_min)
  double origin_v_m = 0.0;   // lower corner along v (BEV: y_min, FV: z_min)
  double resolution_m = 0.2; // pixel edge (m)
  int width_px = 0;
  int height_px = 0;
  double depth_min_m = 0.0;  // extent along the collapsed axis w (BEV: z, FV: y)
  double depth_max_m = 0.0;

  /// A grid covering `box` at `resolution_m` (at least 1x1 pixel).
  static ProjectionGrid Covering(const Eigen::AlignedBox3d& box, double resolution_m,
                                 ProjectionView view);

  size_t num_pixels() const { return static_cast<size_t>(width_px) * height_px; }
  /// (u, v, w) of a 3-D point for this view.
  Eigen::Vector3d ToUvw(const Eigen::Vector3d& p) const;
  /// The 3-D point of (u, v, w).
  Eigen::Vector3d FromUvw(const Eigen::Vector3d& uvw) const;
  /// Pixel of a point; false when outside the grid (u/v outside the image or w outside
  /// [depth_min, depth_max]).
  bool ToPixel(const Eigen::Vector3d& p, int* col, int* row) const;
  bool ToPixel(const Eigen::Vector3f& p, int* col, int* row) const {
    return ToPixel(Eigen::Vector3d(p.cast<double>()), col, row);
  }
  /// Continuous image coordinates (OpenCV convention: integer values at pixel centres).
  Eigen::Vector2d ToImage(const Eigen::Vector2d& uv) const;
  /// (u, v) in metres of continuous image coordinates (inverse of ToImage).
  Eigen::Vector2d FromImage(const Eigen::Vector2d& image_xy) const;
  /// The 3-D cell a pixel stands for (axis-aligned, in the cloud's frame).
  Eigen::AlignedBox3d CellBounds(int col, int row) const;
  /// Centre of the pixel's cell (the mid-depth along w).
  Eigen::Vector3d CellCenter(int col, int row) const;
  bool Contains(int col, int row) const {
    return col >= 0 && row >= 0 && col < width_px && row < height_px;
  }
  size_t PixelIndex(int col, int row) const {
    return static_cast<size_t>(row) * width_px + col;
  }
};

struct ProjectionParams {
  ProjectionView view = ProjectionView::kBev;
  double resolution_m = 0.2;
  /// Box to project; empty (default-constructed) = the cloud's bounds.
  Eigen::AlignedBox3d bounds;
  /// Refuse images larger than this (ResourceExhausted), a guard against a typo'd resolution.
  size_t max_pixels = size_t{64} << 20;
  /// Build the per-pixel point index lists (Projection::PointsInPixel).
  bool keep_point_indices = true;
};

/// Images of one cloud over one grid. All cv::Mat have grid.height_px rows and
/// grid.width_px columns.
struct Projection {
  ProjectionGrid grid;
  cv::Mat hsv;        // CV_8UC3, H S V as described above
  cv::Mat bgr;        // CV_8UC3, the HSV image converted to BGR (for writing / looking)
  cv::Mat height;     // CV_32F, normalised height h in [0,1] (0 where empty)
  cv::Mat max_w;      // CV_32F, BEV: max z (m); FV: min y (m); NaN where empty
  cv::Mat min_w;      // CV_32F, BEV: min z (m); FV: max y (m); NaN where empty
  cv::Mat density;    // CV_32F, normalised density d in [0,1]
  cv::Mat count;      // CV_32S, points per pixel
  cv::Mat intensity;  // CV_32F, normalised intensity in [0,1]; empty when the cloud has none
  // Per-pixel point lists (CSR): points of pixel k are point_index[offsets[k] .. offsets[k+1]).
  std::vector<uint32_t> offsets;
  std::vector<uint32_t> point_index;
  size_t points_projected = 0;  // points inside the grid

  /// Indices into the projected cloud of the points that fell in (col, row); empty when the
  /// index lists were not kept.
  std::span<const uint32_t> PointsInPixel(int col, int row) const;
};

/// Projects `cloud` (in its own frame). Fails on an empty box, a resolution <= 0 or an image
/// over max_pixels.
Result<Projection> Project(const PointCloud& cloud, const ProjectionParams& params);
/// Projects onto a given grid (pixel-aligned with other projections on the same grid).
Result<Projection> ProjectOnGrid(const PointCloud& cloud, const ProjectionGrid& grid,
                                 bool keep_point_indices = true);

/// The grey image ORB runs on (CV_8U): height above the cloud's ground, 255 * clamp((max_z -
/// ground_z) / height_range_m, 0, 1), with ground_z the 5th percentile of the cloud's z. It
/// does not depend on the cloud's z offset, so a map and a session in different frames give
/// comparable images. BEV only.
cv::Mat BevFeatureImage(const Projection& bev, double ground_z_m, double height_range_m);
/// The p-th percentile (0..100) of the cloud's z (0 for an empty cloud).
double PercentileZ(const PointCloud& cloud, double percentile);

}  // namespace mapkeep::align
