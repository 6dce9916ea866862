#pragma once
// MapService: the map-store verbs as the CLI sees them, whether the store is local
// (--store DIR, LocalMapService over storage::MapStore) or remote (--server URL,
// RemoteMapService over the ZeroMQ protocol). Both return the SAME JSON documents — the schema
// is the one of docs/protocol.md's replies — so each CLI command is written once: it calls the
// service, prints the JSON with --json, or renders a table from it.
//
// Ownership: LocalMapService — storage engineer (client/local_service.cpp);
// RemoteMapService — daemon engineer (client/remote_service.cpp);
// OpenMapService — client/map_service.cpp.

#include <memory>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "client/cli.h"
#include "core/common/status.h"

namespace mapkeep::cli {

struct BBox2 {
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
};

class MapService {
 public:
  virtual ~MapService() = default;

  virtual Result<nlohmann::json> ListMaps() = 0;
  /// tile_size_m <= 0: the store's default. metadata: free-form object.
  virtual Result<nlohmann::json> CreateMap(const std::string& name, double tile_size_m,
                                           const nlohmann::json& metadata) = 0;
  virtual Result<nlohmann::json> ListVersions(const std::string& map) = 0;
  /// version nullopt = head.
  virtual Result<nlohmann::json> ShowVersion(const std::string& map,
                                             std::optional<uint32_t> version) = 0;
  virtual Result<nlohmann::json> History(const std::string& map, std::optional<BBox2> bbox) = 0;
  /// Tile-level summary and point counts; when out_added/out_removed are non-empty the
  /// point-level delta is written there (PCD/PLY by extension).
  virtual Result<nlohmann::json> Diff(const std::string& map, uint32_t a, uint32_t b,
                                      const std::string& out_added,
                                      const std::string& out_removed) = 0;
  /// Writes the version (or a bbox of it) to out_path (format by extension).
  virtual Result<nlohmann::json> Export(const std::string& map, std::optional<uint32_t> version,
                                        std::optional<BBox2> bbox, const std::string& out_path,
                                        ProgressBar* progress) = 0;
  virtual Result<nlohmann::json> Rollback(const std::string& map, uint32_t to_version,
                                          const std::string& message,
                                          const std::string& author) = 0;
  virtual Result<nlohmann::json> Tag(const std::string& map, uint32_t version,
                                     const std::string& label) = 0;
};

/// Local when g.store is set, remote when g.server is set; InvalidArgument when neither.
Result<std::unique_ptr<MapService>> OpenMapService(const Globals& g);

/// postgres_conninfo non-empty: a multi-node store (metadata in PostgreSQL, store_dir shared).
Result<std::unique_ptr<MapService>> OpenLocalMapService(const std::string& store_dir,
                                                        const std::string& postgres_conninfo = "");
Result<std::unique_ptr<MapService>> OpenRemoteMapService(const Globals& g);

}  // namespace mapkeep::cli
