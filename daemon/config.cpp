#include "daemon/config.h"

#include <fstream>
#include <set>
#include <sstream>

#include "proto/keys.h"

namespace mapkeep::daemon {
using nlohmann::json;

const char* RoleName(Role r) {
  switch (r) {
    case Role::kRobot: return "robot";
    case Role::kOperator: return "operator";
    case Role::kAdmin: return "admin";
  }
  return "robot";
}

bool ParseRole(const std::string& s, Role* out) {
  if (s == "robot") *out = Role::kRobot;
  else if (s == "operator") *out = Role::kOperator;
  else if (s == "admin") *out = Role::kAdmin;
  else return false;
  return true;
}

namespace {

Status CheckKeys(const json& j, const std::set<std::string>& allowed, const std::string& where) {
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!allowed.count(it.key())) return Status::InvalidArgument("config: unknown key '" + where + it.key() + "'");
  return Status::Ok();
}

template <typename T>
Status Read(const json& j, const char* key, T* out, const std::string& where) {
  if (!j.contains(key)) return Status::Ok();
  const json& v = j.at(key);
  if constexpr (std::is_same_v<T, std::string>) {
    if (!v.is_string()) return Status::InvalidArgument("config: '" + where + key + "' must be a string");
    *out = v.get<std::string>();
  } else if constexpr (std::is_same_v<T, uint64_t>) {
    if (!v.is_number_integer() || v.get<int64_t>() < 0) return Status::InvalidArgument("config: '" + where + key + "' must be a non-negative integer");
    *out = v.get<uint64_t>();
  } else if constexpr (std::is_same_v<T, int>) {
    if (!v.is_number_integer()) return Status::InvalidArgument("config: '" + where + key + "' must be an integer");
    *out = v.get<int>();
  }
  return Status::Ok();
}

}  // namespace

Result<ServerConfig> ParseConfig(const json& j) {
  if (!j.is_object()) return Status::InvalidArgument("config: not a JSON object");
  MAPKEEP_RETURN_IF_ERROR(CheckKeys(j, {"store", "backend", "postgres", "blobs", "endpoints", "workers", "limits",
                                        "pipeline", "auth", "http", "log"}, ""));
  ServerConfig c;
  MAPKEEP_RETURN_IF_ERROR(Read(j, "store", &c.store, ""));
  if (c.store.empty()) return Status::InvalidArgument("config: 'store' (the store directory) is required");
  MAPKEEP_RETURN_IF_ERROR(Read(j, "backend", &c.backend, ""));
  if (c.backend == "dir")
    return Status::InvalidArgument("config: backend 'dir' (a file-based test store) was removed: use 'store' "
                                   "(one machine) or 'postgres' (several nodes)");
  if (c.backend != "auto" && c.backend != "store" && c.backend != "postgres")
    return Status::InvalidArgument("config: 'backend' must be auto, store or postgres");
  MAPKEEP_RETURN_IF_ERROR(Read(j, "blobs", &c.blobs, ""));
  if (j.contains("postgres")) {
    const json& p = j["postgres"];
    if (!p.is_object()) return Status::InvalidArgument("config: 'postgres' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(p, {"conninfo", "node", "lease_s"}, "postgres."));
    MAPKEEP_RETURN_IF_ERROR(Read(p, "conninfo", &c.postgres.conninfo, "postgres."));
    MAPKEEP_RETURN_IF_ERROR(Read(p, "node", &c.postgres.node, "postgres."));
    if (p.contains("lease_s")) {
      if (!p["lease_s"].is_number() || !(p["lease_s"].get<double>() >= 1.0) || p["lease_s"].get<double>() > 3600)
        return Status::InvalidArgument("config: 'postgres.lease_s' must be a number of seconds in 1..3600");
      c.postgres.lease_s = p["lease_s"].get<double>();
    }
  }
  if (c.backend == "postgres") {
    if (c.postgres.conninfo.empty())
      return Status::InvalidArgument("config: backend 'postgres' needs 'postgres.conninfo' (a libpq connection string)");
    if (c.blobs.empty())
      return Status::InvalidArgument("config: backend 'postgres' needs 'blobs' (the directory shared by every node)");
    if (c.blobs == c.store)
      return Status::InvalidArgument("config: 'blobs' (shared by the nodes) and 'store' (this node's uploads and "
                                     "scratch) must be different directories");
  } else if (!c.blobs.empty() || j.contains("postgres")) {
    return Status::InvalidArgument("config: 'blobs' and 'postgres' belong to backend 'postgres' (backend is '" +
                                   c.backend + "')");
  }
  if (j.contains("endpoints")) {
    const json& e = j["endpoints"];
    if (!e.is_object()) return Status::InvalidArgument("config: 'endpoints' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(e, {"frontend", "events"}, "endpoints."));
    MAPKEEP_RETURN_IF_ERROR(Read(e, "frontend", &c.frontend_endpoint, "endpoints."));
    MAPKEEP_RETURN_IF_ERROR(Read(e, "events", &c.events_endpoint, "endpoints."));
  }
  MAPKEEP_RETURN_IF_ERROR(Read(j, "workers", &c.workers, ""));
  if (c.workers < 1 || c.workers > 64) return Status::InvalidArgument("config: 'workers' must be 1..64");
  if (j.contains("limits")) {
    const json& l = j["limits"];
    if (!l.is_object()) return Status::InvalidArgument("config: 'limits' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(l, {"max_upload_bytes", "max_queued_jobs", "min_free_disk_bytes", "max_open_uploads",
                                          "chunk_bytes", "reply_cache_entries", "upload_sync_bytes"}, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "max_upload_bytes", &c.limits.max_upload_bytes, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "max_queued_jobs", &c.limits.max_queued_jobs, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "min_free_disk_bytes", &c.limits.min_free_disk_bytes, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "max_open_uploads", &c.limits.max_open_uploads, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "chunk_bytes", &c.limits.chunk_bytes, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "reply_cache_entries", &c.limits.reply_cache_entries, "limits."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "upload_sync_bytes", &c.limits.upload_sync_bytes, "limits."));
    if (c.limits.chunk_bytes < 4096 || c.limits.chunk_bytes > (uint64_t{8} << 20))
      return Status::InvalidArgument("config: 'limits.chunk_bytes' must be 4 KiB .. 8 MiB");
  }
  if (j.contains("pipeline")) {
    if (!j["pipeline"].is_object()) return Status::InvalidArgument("config: 'pipeline' must be an object");
    c.pipeline = j["pipeline"];
  }
  if (j.contains("auth")) {
    const json& a = j["auth"];
    if (!a.is_object()) return Status::InvalidArgument("config: 'auth' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(a, {"server_key_file", "clients"}, "auth."));
    MAPKEEP_RETURN_IF_ERROR(Read(a, "server_key_file", &c.server_key_file, "auth."));
    if (a.contains("clients")) {
      if (!a["clients"].is_array()) return Status::InvalidArgument("config: 'auth.clients' must be an array");
      for (const auto& cl : a["clients"]) {
        if (!cl.is_object()) return Status::InvalidArgument("config: 'auth.clients' entries must be objects");
        AllowedClient ac;
        std::string role = "robot";
        MAPKEEP_RETURN_IF_ERROR(Read(cl, "name", &ac.name, "auth.clients[]."));
        MAPKEEP_RETURN_IF_ERROR(Read(cl, "public_key", &ac.public_key, "auth.clients[]."));
        MAPKEEP_RETURN_IF_ERROR(Read(cl, "role", &role, "auth.clients[]."));
        std::string http_token;
        MAPKEEP_RETURN_IF_ERROR(Read(cl, "http_token", &http_token, "auth.clients[]."));
        MAPKEEP_RETURN_IF_ERROR(CheckKeys(cl, {"name", "public_key", "role", "http_token"}, "auth.clients[]."));
        if (ac.name.empty()) return Status::InvalidArgument("config: auth client without a name");
        if (!proto::IsValidZ85Key(ac.public_key))
          return Status::InvalidArgument("config: auth client '" + ac.name + "' has no valid 40-char Z85 public_key");
        if (!ParseRole(role, &ac.role))
          return Status::InvalidArgument("config: auth client '" + ac.name + "' has role '" + role + "' (robot, operator or admin)");
        c.clients.push_back(ac);
        if (!http_token.empty()) {
          // A token is a password sent with every request: long enough not to be guessed.
          if (http_token.size() < 16)
            return Status::InvalidArgument("config: auth client '" + ac.name + "': http_token must be at least 16 characters");
          for (const auto& t : c.http.tokens)
            if (t.token == http_token)
              return Status::InvalidArgument("config: auth clients '" + t.name + "' and '" + ac.name + "' share an http_token");
          c.http.tokens.push_back({http_token, ac.name, ac.role});
        }
      }
    }
    if (!c.clients.empty() && c.server_key_file.empty())
      return Status::InvalidArgument("config: 'auth.clients' needs 'auth.server_key_file'");
  }
  if (j.contains("http")) {
    const json& h = j["http"];
    if (!h.is_object()) return Status::InvalidArgument("config: 'http' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(h, {"listen", "tile_cache_bytes"}, "http."));
    MAPKEEP_RETURN_IF_ERROR(Read(h, "listen", &c.http.listen, "http."));
    MAPKEEP_RETURN_IF_ERROR(Read(h, "tile_cache_bytes", &c.http.tile_cache_bytes, "http."));
    std::string host;
    int port = 0;
    MAPKEEP_RETURN_IF_ERROR(ParseHostPort(c.http.listen, &host, &port));
    if (!IsLoopbackHost(host)) {
      if (c.http.tokens.empty())
        return Status::InvalidArgument("config: 'http.listen' " + c.http.listen +
                                       " is not loopback: give clients an 'http_token' in auth.clients (the page would be open to the network otherwise)");
    }
  }
  if (j.contains("log")) {
    const json& l = j["log"];
    if (!l.is_object()) return Status::InvalidArgument("config: 'log' must be an object");
    MAPKEEP_RETURN_IF_ERROR(CheckKeys(l, {"file", "level", "max_bytes", "max_files"}, "log."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "file", &c.log_file, "log."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "level", &c.log_level, "log."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "max_bytes", &c.log_max_bytes, "log."));
    MAPKEEP_RETURN_IF_ERROR(Read(l, "max_files", &c.log_max_files, "log."));
  }
  return c;
}

Result<ServerConfig> LoadConfig(const std::string& path) {
  std::ifstream in(path);
  if (!in) return Status::NotFound(path + ": cannot open config");
  std::stringstream ss;
  ss << in.rdbuf();
  json j = json::parse(ss.str(), nullptr, false);
  if (j.is_discarded()) return Status::InvalidArgument(path + ": not valid JSON");
  auto c = ParseConfig(j);
  if (!c.ok()) return c.status().WithContext(path);
  return c;
}

bool IsLoopbackEndpoint(const std::string& ep) {
  if (ep.rfind("tcp://", 0) != 0) return ep.rfind("ipc://", 0) == 0 || ep.rfind("inproc://", 0) == 0;
  std::string host = ep.substr(6, ep.rfind(':') - 6);
  return host == "127.0.0.1" || host == "localhost" || host == "[::1]" || host == "::1";
}

bool IsLoopbackHost(const std::string& host) {
  return host == "127.0.0.1" || host == "localhost" || host == "::1" || host == "[::1]";
}

Status ParseHostPort(const std::string& listen, std::string* host, int* port) {
  const size_t colon = listen.rfind(':');
  if (listen.empty() || colon == std::string::npos || colon == 0 || colon + 1 >= listen.size())
    return Status::InvalidArgument("config: 'http.listen' must be HOST:PORT (e.g. 127.0.0.1:7480), got '" + listen + "'");
  const std::string p = listen.substr(colon + 1);
  if (p.find_first_not_of("0123456789") != std::string::npos || p.size() > 5 || std::stoi(p) > 65535)
    return Status::InvalidArgument("config: 'http.listen' port must be 0..65535, got '" + p + "'");
  *host = listen.substr(0, colon);
  if (host->size() > 2 && host->front() == '[' && host->back() == ']') *host = host->substr(1, host->size() - 2);
  *port = std::stoi(p);
  return Status::Ok();
}

std::string ForceLoopback(const std::string& ep, bool* changed) {
  *changed = false;
  if (IsLoopbackEndpoint(ep)) return ep;
  size_t colon = ep.rfind(':');
  if (ep.rfind("tcp://", 0) != 0 || colon == std::string::npos || colon < 6) return ep;
  *changed = true;
  return "tcp://127.0.0.1" + ep.substr(colon);
}

}  // namespace mapkeep::daemon
