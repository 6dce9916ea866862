#pragma once
// Autoware's divided point-cloud map (autoware_map_loader, "pointcloud_map_loader" with
// pointcloud_map_metadata.yaml): square tiles of the map frame's x-y plane, each a binary PCD
// of x y z intensity float32, named <x_min>_<y_min>.pcd, and a metadata file
//
//   x_resolution: 20
//   y_resolution: 20
//   0_-20.pcd: [0, -20]      # the tile holds x_min <= x < x_min + 20, y_min <= y < y_min + 20
//
// Grid corners are integer metres (multiples of the grid size), every tile has the same field
// layout (intensity 0 when the map has none), and empty tiles are not written.

#include <cstdint>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::io {

struct AutowareTile {
  std::string file;  // relative to the output directory
  int64_t x_min = 0, y_min = 0;
  size_t points = 0;
};

struct AutowareExport {
  int grid_m = 0;
  std::vector<AutowareTile> tiles;  // sorted by (x_min, y_min)
  size_t points = 0;
};

/// Writes the tiles and pointcloud_map_metadata.yaml into `dir` (created). grid_m >= 1.
/// Autoware's maps default to 20 m tiles (the loader's dynamic loading radius works on them).
Result<AutowareExport> WriteAutowareMap(const std::string& dir, const PointCloud& cloud_map,
                                        int grid_m = 20);

/// Reads pointcloud_map_metadata.yaml back (the subset written above: x_resolution,
/// y_resolution and `file: [x_min, y_min]` entries); errors name the line.
struct AutowareMetadata {
  double x_resolution = 0, y_resolution = 0;
  std::vector<AutowareTile> tiles;  // points = 0 (not in the file)
};
Result<AutowareMetadata> ReadAutowareMetadata(const std::string& path);

}  // namespace mapkeep::io
