// RemoteMapService: the MapService verbs over the mapkeepd protocol (docs/protocol.md). The
// server answers with the same JSON documents as LocalMapService (storage/store_json.h), so
// the result objects are returned unchanged. Exports and point-level diffs are streamed with
// export_chunk and checked against their checksum.

#include <unistd.h>

#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>

#include "client/cmd_remote_client.h"
#include "client/map_service.h"
#include "proto/checksum.h"
#include "proto/keys.h"

namespace mapkeep::cli {

// The name this client goes by: $MAPKEEP_CLIENT_NAME, else the --key file's name (robot-07.key
// -> robot-07), else $USER. A server without an allow-list records it as the author of the
// versions this client's uploads make (with CURVE the allow-list's name is used instead).
std::string ClientName(const Globals& g) {
  auto clean = [](std::string s) {
    for (char& c : s)
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.') c = '_';
    return s.substr(0, 40);
  };
  if (const char* n = std::getenv("MAPKEEP_CLIENT_NAME"); n && *n) return clean(n);
  if (!g.key_file.empty()) return clean(std::filesystem::path(g.key_file).stem().string());
  if (const char* u = std::getenv("USER"); u && *u) return clean(u);
  return "local";
}

Result<proto::ClientOptions> RemoteOptions(const Globals& g) {
  proto::ClientOptions o;
  o.endpoint = g.server;
  std::random_device rd;
  // "NAME/PID-RANDOM": unique per process (the server caches replies per client id); the
  // server takes the part before '/' as the name.
  o.client_id = ClientName(g) + "/" + std::to_string(getpid()) + "-" + std::to_string(rd() % 100000);
  if (o.endpoint.empty()) return Status::InvalidArgument("no server: give --server tcp://HOST:PORT");
  if (!g.key_file.empty()) {
    MAPKEEP_ASSIGN_OR_RETURN(auto k, proto::ReadKeyFile(g.key_file));
    if (k.secret_key.empty()) return Status::InvalidArgument(g.key_file + ": --key needs the .key file with the secret key");
    o.client_keys = k;
    if (g.server_key.empty()) return Status::InvalidArgument("--key needs --server-key FILE (the server's .pub file)");
    MAPKEEP_ASSIGN_OR_RETURN(auto sk, proto::ReadKeyFile(g.server_key));
    o.server_public_key = sk.public_key;
  }
  return o;
}

Result<std::unique_ptr<proto::Client>> ConnectRemote(const Globals& g) {
  MAPKEEP_ASSIGN_OR_RETURN(auto o, RemoteOptions(g));
  return proto::Client::Connect(o);
}

namespace {

using nlohmann::json;

json BoxJson(const BBox2& b) { return json::array({b.x0, b.y0, b.x1, b.y1}); }

/// Fetches an export descriptor's bytes into `path`, verifying the checksum.
Status FetchExport(proto::Client& c, const json& desc, const std::string& path, ProgressBar* progress) {
  const std::string id = desc.value("export_id", "");
  const uint64_t total = desc.value("total_bytes", uint64_t{0});
  const uint64_t chunk = desc.value("chunk_bytes", uint64_t{1} << 20);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return Status::IoError(path + ": cannot write");
  proto::Fnv1a64 h;
  uint64_t at = 0;
  while (at < total) {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, c.Call("export_chunk", {{"export_id", id}, {"offset", at}, {"length", chunk}}));
    if (r.payload.size() != 1 || r.payload[0].empty()) return Status::Corruption("export " + id + ": empty chunk at " + std::to_string(at));
    h.Update(r.payload[0]);
    out.write(r.payload[0].data(), static_cast<std::streamsize>(r.payload[0].size()));
    at += r.payload[0].size();
    if (progress) progress->Update(total ? static_cast<double>(at) / static_cast<double>(total) : 1.0, "downloading");
  }
  out.close();
  if (!out) return Status::IoError(path + ": write failed");
  if (h.Hex() != desc.value("checksum", "")) return Status::Corruption(path + ": downloaded bytes do not match the export checksum");
  return Status::Ok();
}

class RemoteMapService : public MapService {
 public:
  explicit RemoteMapService(std::unique_ptr<proto::Client> c) : c_(std::move(c)) {}

  Result<json> ListMaps() override { return Call("list_maps", json::object()); }
  Result<json> CreateMap(const std::string& name, double tile_size_m, const json& metadata) override {
    return Call("create_map", {{"name", name}, {"tile_size_m", tile_size_m}, {"metadata", metadata}});
  }
  Result<json> ListVersions(const std::string& map) override { return Call("list_versions", {{"map", map}}); }
  Result<json> ShowVersion(const std::string& map, std::optional<uint32_t> version) override {
    json a = {{"map", map}};
    if (version) a["version"] = *version;
    return Call("show_version", a);
  }
  Result<json> History(const std::string& map, std::optional<BBox2> bbox) override {
    json a = {{"map", map}};
    if (bbox) a["bbox"] = BoxJson(*bbox);
    return Call("history", a);
  }
  Result<json> Diff(const std::string& map, uint32_t a, uint32_t b, const std::string& out_added,
                    const std::string& out_removed) override {
    const bool points = !out_added.empty() || !out_removed.empty();
    MAPKEEP_ASSIGN_OR_RETURN(json d, Call("diff", {{"map", map}, {"a", a}, {"b", b}, {"points", points}}));
    if (!out_added.empty() && d.contains("added_export")) {
      MAPKEEP_RETURN_IF_ERROR(FetchExport(*c_, d["added_export"], out_added, nullptr));
      d["out_added"] = out_added;
    }
    if (!out_removed.empty() && d.contains("removed_export")) {
      MAPKEEP_RETURN_IF_ERROR(FetchExport(*c_, d["removed_export"], out_removed, nullptr));
      d["out_removed"] = out_removed;
    }
    d.erase("added_export");
    d.erase("removed_export");
    return d;
  }
  Result<json> Export(const std::string& map, std::optional<uint32_t> version, std::optional<BBox2> bbox,
                      const std::string& out_path, ProgressBar* progress) override {
    if (out_path.empty()) return Status::InvalidArgument("export needs --out FILE");
    std::string ext = out_path.size() > 4 ? out_path.substr(out_path.size() - 4) : "";
    std::string fmt = ext == ".pcd" ? "pcd" : "ply";
    if (ext != ".pcd" && ext != ".ply") return Status::InvalidArgument(out_path + ": remote export writes .ply or .pcd");
    json a = {{"map", map}, {"format", fmt}};
    if (version) a["version"] = *version;
    if (bbox) a["bbox"] = BoxJson(*bbox);
    if (progress) progress->Update(0.0, "server exporting");
    MAPKEEP_ASSIGN_OR_RETURN(json desc, Call("export", a));
    MAPKEEP_RETURN_IF_ERROR(FetchExport(*c_, desc, out_path, progress));
    json doc = desc.value("document", json::object());
    doc["path"] = out_path;
    if (progress) progress->Update(1.0, "done");
    return doc;
  }
  Result<json> Rollback(const std::string& map, uint32_t to_version, const std::string& message,
                        const std::string& author) override {
    json a = {{"map", map}, {"to_version", to_version}, {"message", message}};
    if (!author.empty()) a["author"] = author;
    return Call("rollback", a);
  }
  Result<json> Tag(const std::string& map, uint32_t version, const std::string& label) override {
    return Call("tag", {{"map", map}, {"version", version}, {"label", label}});
  }

 private:
  Result<json> Call(const std::string& type, json args) {
    MAPKEEP_ASSIGN_OR_RETURN(auto r, c_->Call(type, std::move(args)));
    return r.result;
  }
  std::unique_ptr<proto::Client> c_;
};

}  // namespace

Result<std::unique_ptr<MapService>> OpenRemoteMapService(const Globals& g) {
  MAPKEEP_ASSIGN_OR_RETURN(auto c, ConnectRemote(g));
  return std::unique_ptr<MapService>(new RemoteMapService(std::move(c)));
}

}  // namespace mapkeep::cli
