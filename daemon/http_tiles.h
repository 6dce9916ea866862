#pragma once
// Bird's-eye-view tiles of map versions for the web page (daemon/http_server.h), rendered on
// demand from the map store with core/render and cached.
//
// Tile grid (map frame, metres): level z has square tiles of side TileSideM(z) = 2^(12 - z) m
// (z = 0: 4096 m ... z = 16: 6.25 cm); tile (x, y) covers [x * side, (x + 1) * side) in x and
// the same in y (y grows north; the page flips it). Each tile is kTilePx x kTilePx pixels.
//
// Cost model (a 40 M-point map must stay responsive): versions are immutable, so a tile PNG
// is rendered once and served from an LRU cache afterwards. Tiles coarser than
// kOverviewCellM per pixel are drawn from the version's overview, a 2-D grid of the highest
// point per kOverviewCellM cell built once per version by streaming the manifest's store
// tiles (never the whole cloud in memory); finer tiles read only the store tiles under them
// (MapStore::ReadVersion with a bbox). The overview also fixes the height ramp (2nd..98th
// percentile of z) so height colours agree across tiles.
//
// Thread safety: every method may be called from any thread (the HTTP thread pool).

#include <array>
#include <cstdint>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "storage/map_store.h"

namespace mapkeep::daemon {

inline constexpr int kTilePx = 256;
inline constexpr int kMaxTileLevel = 16;
/// Overview cell: half a metre keeps a 1 km^2 site's overview at <= 4 M cells (~64 MB) and is
/// finer than a pixel at every level it is used for.
inline constexpr double kOverviewCellM = 0.5;

double TileSideM(int z);

enum class TileColor { kChange, kHeight };
bool ParseTileColor(const std::string& s, TileColor* out);

struct TileRequest {
  std::string map;
  uint32_t version = 0;  // resolved (never 0)
  int z = 0;
  int64_t x = 0, y = 0;
  TileColor color = TileColor::kChange;
  uint32_t diff_from = 0;  // != 0: a diff tile (version diff_from grey, added/removed drawn over it)
};

struct TileStats {
  uint64_t rendered = 0;    // tiles rendered
  uint64_t cache_hits = 0;  // tiles served from the cache
  uint64_t overviews = 0;   // overviews built
};

class TileRenderer {
 public:
  /// `store` is not owned and must outlive the renderer.
  TileRenderer(storage::MapStore* store, uint64_t cache_bytes);

  /// The PNG of one tile; InvalidArgument for a level outside 0..kMaxTileLevel, NotFound for
  /// an unknown map or version.
  Result<std::shared_ptr<const std::vector<uint8_t>>> Tile(const TileRequest& r);

  /// The x-y extent of a version, metres: {x0, y0, x1, y1} of every point; an empty version
  /// gives all zeros.
  Result<std::array<double, 4>> Extent(const std::string& map, uint32_t version);
  /// Where the page opens: the 1st..99th percentile of the overview cells in x and y, so a few
  /// stray far points (a long beam through a window) do not shrink the map to a dot.
  Result<std::array<double, 4>> ViewBox(const std::string& map, uint32_t version);

  TileStats stats() const;

 private:
  struct Overview {
    std::vector<Eigen::Vector3f> points;
    std::vector<uint8_t> change;
    bool has_change = false;
    float z_lo = 0, z_hi = 1;
    std::array<double, 4> extent{};
    std::array<double, 4> view{};
  };
  struct DiffPoints {
    std::vector<Eigen::Vector3f> added, removed;
  };
  Result<std::shared_ptr<const Overview>> GetOverview(const std::string& map, uint32_t version);
  Result<std::shared_ptr<const DiffPoints>> GetDiff(const std::string& map, uint32_t a, uint32_t b);
  Result<std::vector<uint8_t>> Render(const TileRequest& r);

  storage::MapStore* store_;
  uint64_t cache_bytes_;

  mutable std::mutex mu_;
  // LRU of rendered tiles: key -> (PNG, position in lru_).
  std::list<std::string> lru_;
  std::unordered_map<std::string, std::pair<std::shared_ptr<const std::vector<uint8_t>>, std::list<std::string>::iterator>> tiles_;
  uint64_t tile_bytes_ = 0;
  // A few overviews and diffs (the versions being looked at); oldest dropped first.
  std::list<std::pair<std::string, std::shared_ptr<const Overview>>> overviews_;
  std::list<std::pair<std::string, std::shared_ptr<const DiffPoints>>> diffs_;
  std::mutex build_mu_;  // one overview/diff build at a time (they are memory-heavy)
  TileStats stats_;
};

}  // namespace mapkeep::daemon
