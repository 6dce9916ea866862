#pragma once
// The map-store verbs as JSON documents: the reply schemas of docs/protocol.md, shared by
// LocalMapService (client/local_service.cpp, `mapkeep --store DIR ... --json`) and the
// daemon's store backend, so local and remote commands print identical documents. Schemas are
// written down in docs/storage_format.md ("JSON documents").
//
// Separate library (mapkeep_storage_json) so mapkeep_storage itself stays free of JSON.

#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "storage/map_store.h"

namespace mapkeep::storage::json_api {

/// "2026-12-13T22:02:25Z" (UTC) from microseconds since the Unix epoch.
std::string IsoTime(int64_t us);
/// {"unknown": n, "previously_explored": n, ..., "emerging": n}
nlohmann::json ClassCountsToJson(const ClassCounts& c);
/// The map document.
nlohmann::json MapToJson(const MapRecord& m, uint32_t head);
/// The version document (tags: the labels pointing at this version).
nlohmann::json VersionToJson(const std::string& map, const VersionRecord& v,
                             const std::vector<std::string>& tags);
nlohmann::json FsckToJson(const FsckReport& r);
nlohmann::json GcToJson(const GcReport& r);

// ---- verbs ----
Result<nlohmann::json> ListMaps(MapStore& store);
Result<nlohmann::json> CreateMap(MapStore& store, const std::string& name, double tile_size_m,
                                 const nlohmann::json& metadata);
Result<nlohmann::json> ListVersions(MapStore& store, const std::string& map);
/// version nullopt = head. Adds "manifest": {"tiles": n, "bytes": n} and "attachments".
Result<nlohmann::json> ShowVersion(MapStore& store, const std::string& map,
                                   std::optional<uint32_t> version);
Result<nlohmann::json> History(MapStore& store, const std::string& map,
                               std::optional<BBox2d> bbox);
/// The diff document; `points` (optional out) receives the point-level delta clouds.
Result<nlohmann::json> Diff(MapStore& store, const std::string& map, uint32_t a, uint32_t b,
                            DiffResult* points);
Result<nlohmann::json> Rollback(MapStore& store, const std::string& map, uint32_t to,
                                const std::string& message, const std::string& author);
Result<nlohmann::json> Tag(MapStore& store, const std::string& map, uint32_t version,
                           const std::string& label);

}  // namespace mapkeep::storage::json_api
