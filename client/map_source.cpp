#include "client/map_source.h"

#include <unistd.h>

#include <filesystem>
#include <random>

#include "client/map_service.h"

namespace mapkeep::cli {
namespace fs = std::filesystem;

Result<std::optional<StoreRef>> ParseStoreRef(const std::string& arg) {
  constexpr std::string_view kPrefix = "store:";
  if (arg.rfind(kPrefix, 0) != 0) return std::optional<StoreRef>();
  std::string rest = arg.substr(kPrefix.size());
  StoreRef r;
  const size_t at = rest.find('@');
  r.map = rest.substr(0, at);
  if (at != std::string::npos) {
    r.version = rest.substr(at + 1);
    if (r.version.empty()) return Status::InvalidArgument("'" + arg + "': nothing after '@' (store:NAME[@VERSION])");
  }
  if (r.map.empty()) return Status::InvalidArgument("'" + arg + "': no map name (store:NAME[@VERSION])");
  return std::optional<StoreRef>(r);
}

Result<std::string> TargetMapName(const std::string& arg) {
  MAPKEEP_ASSIGN_OR_RETURN(auto ref, ParseStoreRef(arg));
  if (!ref) return arg;
  if (!ref->version.empty())
    return Status::InvalidArgument("'" + arg + "': a new version goes on the head; give store:" + ref->map + " without @VERSION");
  return ref->map;
}

MapSource::MapSource(MapSource&& o) noexcept { *this = std::move(o); }
MapSource& MapSource::operator=(MapSource&& o) noexcept {
  std::swap(path_, o.path_);
  std::swap(temp_dir_, o.temp_dir_);
  std::swap(ref_, o.ref_);
  std::swap(exported_points_, o.exported_points_);
  return *this;
}
MapSource::~MapSource() {
  if (!temp_dir_.empty()) {
    std::error_code ec;
    fs::remove_all(temp_dir_, ec);
  }
}

Result<MapSource> MapSource::Resolve(const Globals& g, const std::string& arg, const std::string& what,
                                     std::optional<BBox2> bbox) {
  MapSource s;
  auto ref = ParseStoreRef(arg);
  if (!ref.ok()) return ref.status().WithContext(what);
  if (!*ref) {
    std::error_code ec;
    if (!fs::exists(arg, ec))
      return Status::NotFound(what + " " + arg + ": no such file or directory (a map file, a session directory or store:NAME[@VERSION])");
    s.path_ = arg;
    return s;
  }
  if (g.store.empty() && g.server.empty())
    return Status::InvalidArgument(what + " " + arg + ": a store version needs --store DIR or --server tcp://HOST:PORT");
  StoreRef r = **ref;
  auto service = OpenMapService(g);
  if (!service.ok()) return service.status().WithContext(what);
  std::optional<uint32_t> version;
  if (!r.version.empty()) {
    if (r.version.find_first_not_of("0123456789") == std::string::npos && r.version.size() <= 9) {
      version = static_cast<uint32_t>(std::stoul(r.version));
    } else {  // a tag label
      auto versions = (*service)->ListVersions(r.map);
      if (!versions.ok()) return versions.status().WithContext(what + " " + arg);
      for (const auto& v : (*versions)["versions"])
        for (const auto& t : v["tags"])
          if (t == r.version) version = v["version"].get<uint32_t>();
      if (!version) return Status::NotFound(what + " " + arg + ": map '" + r.map + "' has no version or tag '" + r.version + "'");
    }
  }
  std::random_device rd;
  s.temp_dir_ = (fs::temp_directory_path() / ("mapkeep-src-" + std::to_string(getpid()) + "-" + std::to_string(rd()))).string();
  std::error_code ec;
  fs::create_directories(s.temp_dir_, ec);
  if (ec) return Status::IoError(s.temp_dir_ + ": " + ec.message());
  s.path_ = s.temp_dir_ + "/" + r.map + ".pcd";
  auto done = (*service)->Export(r.map, version, bbox, s.path_, nullptr);
  if (!done.ok()) return done.status().WithContext(what + " " + arg);
  r.version = std::to_string((*done)["version"].get<uint32_t>());
  s.exported_points_ = done->value("points", uint64_t{0});
  s.ref_ = r;
  return s;
}

void ResolveOrExit(const Globals& g, std::string* arg, const std::string& what, std::vector<MapSource>* keep) {
  if (arg->empty()) return;
  auto s = MapSource::Resolve(g, *arg, what);
  if (!s.ok()) Exit(PrintError(g, s.status()));
  *arg = s->path();
  keep->push_back(std::move(*s));
}

}  // namespace mapkeep::cli
