#include "storage/place_db.h"

#include <utility>

namespace mapkeep::storage {

VersionPlaceDb LoadOrBuildPlaceDb(MapStore& store, const std::string& map, uint32_t version, const PointCloud& cloud,
                                  const place::PlaceDbParams& params, const std::function<void(double)>& progress) {
  const std::string v = std::to_string(version);
  auto bytes = store.GetAttachment(map, version, kPlaceDbAttachment);
  if (bytes.ok()) {
    auto parsed = place::PlaceDatabase::Deserialize(*bytes);
    if (parsed.ok()) return {std::move(*parsed), std::string("store attachment place_db of version ") + v};
  }
  VersionPlaceDb out{place::PlaceDatabase::Build(cloud, params, progress), ""};
  if (out.db.places().empty()) {
    out.source = "built (no place: nothing stored)";
    return out;
  }
  const Status put = store.PutAttachment(map, version, kPlaceDbAttachment, out.db.Serialize());
  out.source = put.ok() ? "built and stored as attachment place_db of version " + v
                        : "built (not stored: " + put.message() + ")";
  return out;
}

}  // namespace mapkeep::storage
