#include "storage/store_json.h"

#include <ctime>

namespace mapkeep::storage::json_api {

using nlohmann::json;

std::string IsoTime(int64_t us) {
  const std::time_t t = static_cast<std::time_t>(us / 1000000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

json ClassCountsToJson(const ClassCounts& c) {
  json j = json::object();
  for (int i = 0; i < kNumChangeClasses; ++i) {
    j[ChangeClassName(static_cast<ChangeClass>(i))] = c[static_cast<size_t>(i)];
  }
  return j;
}

json MapToJson(const MapRecord& m, uint32_t head) {
  json meta = json::parse(m.metadata_json, nullptr, /*allow_exceptions=*/false);
  if (meta.is_discarded()) meta = json::object();
  return {{"name", m.name},           {"frame", m.frame},
          {"tile_size_m", m.tile_size_m}, {"created", IsoTime(m.created_us)},
          {"created_us", m.created_us}, {"head", head},
          {"metadata", meta}};
}

json VersionToJson(const std::string& map, const VersionRecord& v,
                   const std::vector<std::string>& tags) {
  json T = json::array();
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) T.push_back(v.T_map_session.matrix()(r, c));
  }
  return {{"map", map},
          {"version", v.version},
          {"parent", v.parent},
          {"created", IsoTime(v.created_us)},
          {"created_us", v.created_us},
          {"author", v.author},
          {"message", v.message},
          {"session_id", v.session_id},
          {"job_id", v.job_id},
          {"T_map_session", T},
          {"points", v.num_points},
          {"tiles", v.num_tiles},
          {"tiles_changed", v.tiles_changed},
          {"points_added", v.points_added},
          {"points_removed", v.points_removed},
          {"changes", ClassCountsToJson(v.class_counts)},
          {"rollback_of", v.rollback_of},
          {"tags", tags}};
}

json FsckToJson(const FsckReport& r) {
  return {{"ok", r.ok()},
          {"blobs_checked", r.blobs_checked},
          {"bytes_checked", r.bytes_checked},
          {"references", r.references},
          {"errors", r.errors},
          {"orphan_blobs", r.orphan_blobs.size()},
          {"orphan_bytes", r.orphan_bytes},
          {"stale_tmp", r.stale_tmp}};
}

json GcToJson(const GcReport& r) {
  return {{"blobs_removed", r.blobs_removed},
          {"bytes_removed", r.bytes_removed},
          {"orphans_kept", r.orphans_kept},
          {"sessions_removed", r.sessions_removed}};
}

namespace {

Result<std::map<uint32_t, std::vector<std::string>>> TagsByVersion(MapStore& store,
                                                                   const std::string& map) {
  MAPKEEP_ASSIGN_OR_RETURN(auto tags, store.ListTags(map));
  std::map<uint32_t, std::vector<std::string>> out;
  for (auto& t : tags) out[t.version].push_back(t.label);
  return out;
}

json Keys(const std::vector<TileKey>& keys) {
  json a = json::array();
  for (const auto& k : keys) a.push_back({k.ix, k.iy});
  return a;
}

}  // namespace

Result<json> ListMaps(MapStore& store) {
  MAPKEEP_ASSIGN_OR_RETURN(auto maps, store.ListMaps());
  json arr = json::array();
  for (const auto& m : maps) {
    MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, store.metadata()->Head(m.id));
    arr.push_back(MapToJson(m, head));
  }
  return json{{"maps", arr}};
}

Result<json> CreateMap(MapStore& store, const std::string& name, double tile_size_m,
                       const json& metadata) {
  if (!metadata.is_null() && !metadata.is_object()) {
    return Status::InvalidArgument("map metadata must be a JSON object");
  }
  MAPKEEP_ASSIGN_OR_RETURN(
      MapRecord m, store.CreateMap(name, tile_size_m, "map",
                                   metadata.is_object() ? metadata.dump() : std::string("{}")));
  return MapToJson(m, 0);
}

Result<json> ListVersions(MapStore& store, const std::string& map) {
  MAPKEEP_ASSIGN_OR_RETURN(auto versions, store.ListVersions(map));
  MAPKEEP_ASSIGN_OR_RETURN(auto tags, TagsByVersion(store, map));
  json arr = json::array();
  for (const auto& v : versions) arr.push_back(VersionToJson(map, v, tags[v.version]));
  return json{{"map", map}, {"versions", arr}};
}

Result<json> ShowVersion(MapStore& store, const std::string& map,
                         std::optional<uint32_t> version) {
  MAPKEEP_ASSIGN_OR_RETURN(VersionRecord v, store.GetVersion(map, version.value_or(0)));
  MAPKEEP_ASSIGN_OR_RETURN(auto tags, TagsByVersion(store, map));
  MAPKEEP_ASSIGN_OR_RETURN(auto manifest, store.GetManifest(map, v.version));
  MAPKEEP_ASSIGN_OR_RETURN(auto attachments, store.ListAttachments(map, v.version));
  MAPKEEP_ASSIGN_OR_RETURN(MapRecord m, store.GetMap(map));
  json j = VersionToJson(map, v, tags[v.version]);
  uint64_t bytes = 0;
  for (const auto& e : manifest) bytes += e.bytes;
  j["manifest"] = {{"tiles", manifest.size()}, {"bytes", bytes}, {"tile_size_m", m.tile_size_m}};
  json att = json::array();
  for (const auto& a : attachments) {
    att.push_back({{"name", a.name}, {"bytes", a.bytes}, {"created", IsoTime(a.created_us)}});
  }
  j["attachments"] = att;
  return j;
}

Result<json> History(MapStore& store, const std::string& map, std::optional<BBox2d> bbox) {
  MAPKEEP_ASSIGN_OR_RETURN(auto entries, store.History(map, bbox));
  MAPKEEP_ASSIGN_OR_RETURN(auto tags, TagsByVersion(store, map));
  json arr = json::array();
  for (const auto& h : entries) {
    json j = VersionToJson(map, h.version, tags[h.version.version]);
    j["region"] = {{"tiles_changed", h.tiles_changed},
                   {"points_added", h.points_added},
                   {"points_removed", h.points_removed},
                   {"changes", ClassCountsToJson(h.class_counts)}};
    arr.push_back(std::move(j));
  }
  json out = {{"map", map}, {"versions", arr}};
  if (bbox) out["bbox"] = {bbox->x0, bbox->y0, bbox->x1, bbox->y1};
  else out["bbox"] = nullptr;
  return out;
}

Result<json> Diff(MapStore& store, const std::string& map, uint32_t a, uint32_t b,
                  DiffResult* points) {
  MAPKEEP_ASSIGN_OR_RETURN(DiffResult d, store.Diff(map, a, b, points != nullptr));
  json j = {{"map", map},
            {"a", d.from},
            {"b", d.to},
            {"tiles",
             {{"added", d.tiles.added.size()},
              {"removed", d.tiles.removed.size()},
              {"modified", d.tiles.modified.size()},
              {"unchanged", d.tiles.unchanged},
              {"added_keys", Keys(d.tiles.added)},
              {"removed_keys", Keys(d.tiles.removed)},
              {"modified_keys", Keys(d.tiles.modified)}}},
            {"points",
             {{"added", d.points_added},
              {"removed", d.points_removed},
              {"added_by_class", ClassCountsToJson(d.added_by_class)},
              {"removed_by_class", ClassCountsToJson(d.removed_by_class)}}}};
  if (points) *points = std::move(d);
  return j;
}

Result<json> Rollback(MapStore& store, const std::string& map, uint32_t to,
                      const std::string& message, const std::string& author) {
  MAPKEEP_ASSIGN_OR_RETURN(CommitResult r, store.Rollback(map, to, message, author));
  MAPKEEP_ASSIGN_OR_RETURN(VersionRecord v, store.GetVersion(map, r.version));
  return VersionToJson(map, v, {});
}

Result<json> Tag(MapStore& store, const std::string& map, uint32_t version,
                 const std::string& label) {
  MAPKEEP_RETURN_IF_ERROR(store.Tag(map, version, label));
  return json{{"map", map}, {"version", version}, {"label", label}};
}

}  // namespace mapkeep::storage::json_api
