// LocalMapService: the MapService verbs over a local storage::MapStore directory. The JSON
// documents come from storage/store_json.h (shared with the daemon), so `--store` and
// `--server` print the same thing.

#include <memory>

#include "client/map_service.h"
#include "core/io/cloud_io.h"
#include "storage/map_store.h"
#include "storage/store_json.h"

namespace mapkeep::cli {
namespace {

namespace api = storage::json_api;

storage::BBox2d ToBox(const BBox2& b) { return {b.x0, b.y0, b.x1, b.y1}; }

class LocalMapService : public MapService {
 public:
  explicit LocalMapService(std::unique_ptr<storage::MapStore> store) : store_(std::move(store)) {}

  Result<nlohmann::json> ListMaps() override { return api::ListMaps(*store_); }
  Result<nlohmann::json> CreateMap(const std::string& name, double tile_size_m,
                                   const nlohmann::json& metadata) override {
    return api::CreateMap(*store_, name, tile_size_m, metadata);
  }
  Result<nlohmann::json> ListVersions(const std::string& map) override {
    return api::ListVersions(*store_, map);
  }
  Result<nlohmann::json> ShowVersion(const std::string& map,
                                     std::optional<uint32_t> version) override {
    return api::ShowVersion(*store_, map, version);
  }
  Result<nlohmann::json> History(const std::string& map, std::optional<BBox2> bbox) override {
    std::optional<storage::BBox2d> b;
    if (bbox) b = ToBox(*bbox);
    return api::History(*store_, map, b);
  }
  Result<nlohmann::json> Diff(const std::string& map, uint32_t a, uint32_t b,
                              const std::string& out_added,
                              const std::string& out_removed) override {
    const bool want = !out_added.empty() || !out_removed.empty();
    storage::DiffResult points;
    MAPKEEP_ASSIGN_OR_RETURN(nlohmann::json j,
                             api::Diff(*store_, map, a, b, want ? &points : nullptr));
    if (!out_added.empty()) {
      MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_added, points.added));
      j["out_added"] = out_added;
    }
    if (!out_removed.empty()) {
      MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_removed, points.removed));
      j["out_removed"] = out_removed;
    }
    return j;
  }
  Result<nlohmann::json> Export(const std::string& map, std::optional<uint32_t> version,
                                std::optional<BBox2> bbox, const std::string& out_path,
                                ProgressBar* progress) override {
    if (out_path.empty()) return Status::InvalidArgument("export needs --out FILE");
    MAPKEEP_ASSIGN_OR_RETURN(storage::VersionRecord v, store_->GetVersion(map, version.value_or(0)));
    if (progress) progress->Update(0.0, "reading tiles");
    std::optional<storage::BBox2d> b;
    if (bbox) b = ToBox(*bbox);
    MAPKEEP_ASSIGN_OR_RETURN(PointCloud cloud, store_->ReadVersion(map, v.version, b));
    if (progress) progress->Update(0.6, "writing " + out_path);
    MAPKEEP_RETURN_IF_ERROR(io::WriteCloud(out_path, cloud));
    if (progress) progress->Update(1.0, "done");
    nlohmann::json j = {{"map", map}, {"version", v.version}, {"points", cloud.size()},
                        {"path", out_path}};
    if (bbox) j["bbox"] = {bbox->x0, bbox->y0, bbox->x1, bbox->y1};
    else j["bbox"] = nullptr;
    return j;
  }
  Result<nlohmann::json> Rollback(const std::string& map, uint32_t to_version,
                                  const std::string& message, const std::string& author) override {
    return api::Rollback(*store_, map, to_version, message, author);
  }
  Result<nlohmann::json> Tag(const std::string& map, uint32_t version,
                             const std::string& label) override {
    return api::Tag(*store_, map, version, label);
  }

 private:
  std::unique_ptr<storage::MapStore> store_;
};

}  // namespace

Result<std::unique_ptr<MapService>> OpenLocalMapService(const std::string& store_dir,
                                                        const std::string& postgres_conninfo) {
  storage::StoreOptions o;
  o.postgres_conninfo = postgres_conninfo;
  o.postgres.node_id = "mapkeep-cli";
  MAPKEEP_ASSIGN_OR_RETURN(auto store, storage::MapStore::Open(store_dir, o));
  return std::unique_ptr<MapService>(new LocalMapService(std::move(store)));
}

}  // namespace mapkeep::cli
