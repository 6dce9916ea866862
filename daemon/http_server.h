#pragma once
// The operator's web page and its JSON API, served by mapkeepd next to the ZeroMQ front end
// (config "http": {"listen": "127.0.0.1:7480"}; off when absent; deploy/FLEET.md "The web
// page"). Built on cpp-httplib (Debian 12: libcpp-httplib-dev 0.11.4). Debian also ships
// civetweb (libcivetweb-dev); cpp-httplib was chosen because it is a C++ API (std::function
// handlers on regex routes, no C callbacks with void* user data or string-array options), has
// its own bounded thread pool, binds port 0 and reports the port (tests), and is one header
// plus a small shared library with no configuration files.
//
// Routes (every JSON reply is the document of docs/protocol.md for the same verb):
//   GET  /                                      the page (daemon/web/, embedded in the binary)
//   GET  /api/whoami                            {"name", "role"}
//   GET  /api/maps                              list_maps
//   GET  /api/maps/M/versions                   list_versions
//   GET  /api/maps/M/versions/V                 show_version (V: number, tag or "head")
//   GET  /api/maps/M/history[?bbox=x0,y0,x1,y1] history (versions that changed the region)
//   GET  /api/maps/M/diff?a=A&b=B               diff (tile and point counts)
//   GET  /api/maps/M/extent?version=V           {"version", "extent": [x0, y0, x1, y1]}
//   GET  /api/maps/M/tiles/V/Z/X/Y.png?color=change|height[&diff=A]   a BEV tile (http_tiles.h)
//   GET  /api/jobs[?map=M&state=S&limit=N]      list_jobs (robots: their own)
//   POST /api/maps/M/rollback {"to", "message"} operator/admin
//   POST /api/maps/M/tag {"version", "label"}   operator/admin
// POSTs need Content-Type: application/json (a cross-site form cannot send it, so a page on
// another origin cannot roll a map back through an operator's browser).
//
// Access, the same roles as the ZeroMQ side: without an allow-list (no "auth" in the config)
// every request is the local admin and the page must listen on loopback; with one, each
// request carries a client's token ("Authorization: Bearer T" or "?token=T", the client's
// "http_token" in auth.clients) and gets that client's name and role; others get 401.
//
// Thread safety: the server runs its own threads; Backend and MapStore are thread-safe.

#include <memory>
#include <string>

#include <spdlog/logger.h>

#include "daemon/backend.h"
#include "daemon/config.h"

namespace mapkeep::storage {
class MapStore;
}

namespace mapkeep::daemon {

class HttpServer {
 public:
  /// Binds config.http.listen (port 0 picks a free one) and starts serving. `backend` and
  /// `store` (nullptr: no tiles, e.g. the file backend) are not owned and must outlive it.
  static Result<std::unique_ptr<HttpServer>> Start(const ServerConfig& config, Backend* backend,
                                                   storage::MapStore* store,
                                                   std::shared_ptr<spdlog::logger> log);
  ~HttpServer();
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  /// Stops accepting and joins the threads (idempotent).
  void Stop();
  /// "http://127.0.0.1:7480" (the bound port).
  const std::string& url() const { return url_; }

 private:
  HttpServer() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string url_;
};

}  // namespace mapkeep::daemon
