#pragma once
// mapkeepd configuration (JSON file, `mapkeepd --config FILE`; deploy/mapkeepd.json is the
// documented default). Unknown keys are rejected so that typos do not silently fall back to
// defaults.

#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/common/status.h"

namespace mapkeep::daemon {

enum class Role { kRobot = 0, kOperator = 1, kAdmin = 2 };
const char* RoleName(Role r);
bool ParseRole(const std::string& s, Role* out);

struct AllowedClient {
  std::string name;        // shown in logs and as job owner
  std::string public_key;  // Z85
  Role role = Role::kRobot;
};

/// A client's bearer token for the web page (auth.clients[].http_token).
struct HttpToken {
  std::string token;
  std::string name;  // the client's name and role (as on the ZeroMQ side)
  Role role = Role::kRobot;
};

/// The operator's web page and its /api (daemon/http_server.h); off when `listen` is empty.
struct HttpConfig {
  std::string listen;  // "127.0.0.1:7480" (":0" picks a free port)
  std::vector<HttpToken> tokens;
  /// Rendered tile PNGs kept in memory (versions are immutable, so a tile is rendered once).
  /// 64 MiB holds ~2000 tiles: a few screens at every zoom level of several versions.
  uint64_t tile_cache_bytes = uint64_t{64} << 20;
};

struct Limits {
  uint64_t max_upload_bytes = uint64_t{8} << 30;
  uint64_t max_queued_jobs = 100;
  uint64_t min_free_disk_bytes = uint64_t{1} << 30;
  uint64_t max_open_uploads = 64;
  uint64_t chunk_bytes = uint64_t{1} << 20;  // server-preferred chunk size (<= 8 MiB)
  uint64_t reply_cache_entries = 4096;
  uint64_t upload_sync_bytes = uint64_t{8} << 20;  // upload state made durable every N bytes (0 = every chunk)
};

/// The shared store of several nodes (backend "postgres", issue 25, deploy/MULTINODE.md).
struct PostgresConfig {
  std::string conninfo;    // libpq connection string (required)
  std::string node;        // this node's name in the jobs it claims; empty = host name + frontend endpoint
  double lease_s = 30.0;   // a claimed job's lease, renewed every lease_s / 3 while it runs
};

struct ServerConfig {
  std::string store;                                   // store directory (required); with backend
                                                       // "postgres": this node's uploads and scratch
  std::string backend = "auto";                        // "store" (= "auto") or "postgres"
  std::string blobs;                                   // backend "postgres": the shared blob/session directory
  PostgresConfig postgres;                             // backend "postgres"
  std::string frontend_endpoint = "tcp://127.0.0.1:7450";
  std::string events_endpoint = "tcp://127.0.0.1:7451";
  int workers = 2;
  Limits limits;
  nlohmann::json pipeline = nlohmann::json::object();  // {"runner": "auto"|"pipeline"|"as_is", ...}
  std::string server_key_file;                         // empty = no CURVE (loopback only)
  std::vector<AllowedClient> clients;                  // CURVE allow-list (+ web tokens)
  HttpConfig http;
  std::string log_file;                                // empty = console only
  std::string log_level = "info";
  uint64_t log_max_bytes = uint64_t{10} << 20;
  int log_max_files = 5;
};

Result<ServerConfig> ParseConfig(const nlohmann::json& j);
Result<ServerConfig> LoadConfig(const std::string& path);

/// "tcp://0.0.0.0:7450" -> "tcp://127.0.0.1:7450" (and reports whether it changed): without
/// CURVE the server binds loopback only.
std::string ForceLoopback(const std::string& endpoint, bool* changed);
bool IsLoopbackEndpoint(const std::string& endpoint);
/// "127.0.0.1:7480" -> host "127.0.0.1", port 7480; InvalidArgument naming the value otherwise.
Status ParseHostPort(const std::string& listen, std::string* host, int* port);
bool IsLoopbackHost(const std::string& host);

}  // namespace mapkeep::daemon
