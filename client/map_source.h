#pragma once
// One grammar for every --map / --prior / --session (and `update`'s SESSION): a map file
// (PCD/PLY/LAS/KITTI .bin), a session directory, or a version in a store,
// `store:NAME[@VERSION]` (VERSION a number or a tag; head when absent), read from --store DIR
// or, with --server, from mapkeepd. A store version is exported to a temporary PCD file that
// lives as long as the MapSource.

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "client/cli.h"
#include "client/map_service.h"
#include "core/common/cloud.h"
#include "core/common/status.h"

namespace mapkeep::cli {

struct StoreRef {
  std::string map;
  std::string version;  // "" = head; a number or a tag label otherwise
};

/// "store:site@3" -> {site, 3}; nullopt when `arg` does not start with "store:";
/// InvalidArgument for "store:" without a name.
Result<std::optional<StoreRef>> ParseStoreRef(const std::string& arg);

/// A resolved --map/--prior/--session value: path() is a file or directory to read.
class MapSource {
 public:
  /// `what` names the option in errors ("--prior"). With `bbox` (map-frame x-y, metres), a
  /// store version is read only where its tiles overlap the box and exported cropped to it
  /// (region-scoped `process`, issue 22); files and directories are returned as they are.
  static Result<MapSource> Resolve(const Globals& g, const std::string& arg, const std::string& what,
                                   std::optional<BBox2> bbox = std::nullopt);
  MapSource(MapSource&&) noexcept;
  MapSource& operator=(MapSource&&) noexcept;
  ~MapSource();

  const std::string& path() const { return path_; }
  /// The store reference when the argument was store:..., with the resolved version number.
  const std::optional<StoreRef>& ref() const { return ref_; }
  /// Points exported from the store version (0 for a file or directory).
  uint64_t exported_points() const { return exported_points_; }

 private:
  MapSource() = default;
  std::string path_;
  std::string temp_dir_;  // removed with the MapSource
  std::optional<StoreRef> ref_;
  uint64_t exported_points_ = 0;
};

/// Resolves `*arg` in place for a command about to run: a store version becomes the path of
/// its temporary export, kept alive in `keep`; an empty value is left alone (an unset
/// option). On error prints it and ends the command (cli::Exit).
void ResolveOrExit(const Globals& g, std::string* arg, const std::string& what, std::vector<MapSource>* keep);

/// The points of map file `path` inside `box` (x-y, inclusive, map frame), for a region-scoped
/// `process` (issue 22). Binary little-endian PLY (a vertex element of scalar properties) and
/// binary PCD are read in chunks of `chunk_points` records, each parsed by core/io and cropped
/// before the next is read: memory is the region's points plus one chunk, whatever the file's
/// size. Any other file (ASCII, binary_compressed PCD, big-endian PLY, LAS, KITTI .bin) is read
/// whole and cropped after. Errors as io::ReadCloud (a truncated file is Corruption).
struct MapFileRegion {
  PointCloud cloud;               // the points inside the box, in file order
  size_t points_in_file = 0;
  size_t dropped_non_finite = 0;
  bool streamed = false;          // false: read whole (why_whole says why)
  std::string why_whole;
};
Result<MapFileRegion> ReadMapFileInBox(const std::string& path, const BBox2& box, size_t chunk_points = size_t{1} << 18);

/// The map name of a target --map (upload, update): "site" or "store:site".
Result<std::string> TargetMapName(const std::string& arg);

}  // namespace mapkeep::cli
