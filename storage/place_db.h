#pragma once
// The place-recognition database of a map version, kept as the version's "place_db" attachment
// (core/place PlaceDatabase::Serialize). Shared by `mapkeep locate` and mapkeepd's pipeline
// runner, which locate sessions without an initial guess against a stored map.

#include <cstdint>
#include <functional>
#include <string>

#include "core/common/cloud.h"
#include "core/place/place_db.h"
#include "storage/map_store.h"

namespace mapkeep::storage {

inline constexpr const char* kPlaceDbAttachment = "place_db";

struct VersionPlaceDb {
  place::PlaceDatabase db;
  std::string source;  // where it came from, for reports ("store attachment ...", "built ...")
};

/// The attachment of `version` when it parses; else the database built from `cloud` (the
/// version's points) and, when it holds any place, stored as the attachment. A failure to store
/// it is reported in `source`, not as an error: the database is still usable.
VersionPlaceDb LoadOrBuildPlaceDb(MapStore& store, const std::string& map, uint32_t version, const PointCloud& cloud,
                                  const place::PlaceDbParams& params,
                                  const std::function<void(double)>& progress = {});

}  // namespace mapkeep::storage
