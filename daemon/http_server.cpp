#include "daemon/http_server.h"

#include <atomic>
#include <chrono>
#include <sstream>
#include <thread>

#include "daemon/http_tiles.h"
#include "daemon/web_assets.h"
#include "proto/wire.h"
#include "storage/map_store.h"

// Last: httplib.h pulls in <resolv.h>, whose `_res` macro breaks Eigen headers included after it.
#include <httplib.h>

namespace mapkeep::daemon {
namespace {

using nlohmann::json;

// Request threads: tiles are rendered on them, and a browser opens ~6 connections per host.
constexpr size_t kHttpThreads = 4;
constexpr const char* kMapRe = "([A-Za-z0-9_.-]{1,128})";

struct Caller {
  std::string name;
  Role role = Role::kRobot;
};

int HttpCode(const Status& s) {
  switch (s.code()) {
    case StatusCode::kNotFound: return 404;
    case StatusCode::kInvalidArgument: return 400;
    case StatusCode::kAlreadyExists: return 409;
    case StatusCode::kFailedPrecondition: return 409;
    case StatusCode::kUnsupported: return 501;
    case StatusCode::kResourceExhausted: return 503;
    default: return 500;
  }
}

void SendJson(httplib::Response& res, const json& j, int code = 200) {
  res.status = code;
  res.set_header("Cache-Control", "no-store");
  res.set_content(j.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

void SendError(httplib::Response& res, int code, const std::string& status_code, const std::string& message) {
  SendJson(res, {{"error", {{"code", status_code}, {"message", message}}}}, code);
}

// The protocol's stable error codes ("NOT_FOUND"), as the ZeroMQ side answers.
void SendStatus(httplib::Response& res, const Status& s) {
  SendError(res, HttpCode(s), proto::ErrorCodeName(proto::ErrorCodeFromStatus(s)), s.message());
}

template <typename T>
void SendResult(httplib::Response& res, const Result<T>& r) {
  if (r.ok()) SendJson(res, *r);
  else SendStatus(res, r.status());
}

Result<uint32_t> ParseVersionNumber(const std::string& s, const char* what) {
  if (s.empty() || s.size() > 9 || s.find_first_not_of("0123456789") != std::string::npos)
    return Status::InvalidArgument(std::string(what) + " must be a version number, got '" + s + "'");
  return static_cast<uint32_t>(std::stoul(s));
}

Result<int64_t> ParseInt(const std::string& s, const char* what) {
  const size_t start = (!s.empty() && s[0] == '-') ? 1 : 0;
  if (s.size() <= start || s.size() > 12 || s.find_first_not_of("0123456789", start) != std::string::npos)
    return Status::InvalidArgument(std::string(what) + " must be an integer, got '" + s + "'");
  return std::stoll(s);
}

Result<BBox> ParseBBox(const std::string& s) {
  BBox b{};
  std::stringstream ss(s);
  std::string part;
  int n = 0;
  while (std::getline(ss, part, ',')) {
    if (n >= 4) break;
    char* end = nullptr;
    b[n] = std::strtod(part.c_str(), &end);
    if (part.empty() || end != part.c_str() + part.size() || !std::isfinite(b[n]))
      return Status::InvalidArgument("bbox: '" + part + "' is not a number (bbox=x0,y0,x1,y1 in metres)");
    ++n;
  }
  if (n != 4 || std::getline(ss, part, ','))
    return Status::InvalidArgument("bbox must be x0,y0,x1,y1 (metres), got '" + s + "'");
  if (b[2] < b[0]) std::swap(b[0], b[2]);
  if (b[3] < b[1]) std::swap(b[1], b[3]);
  return b;
}

}  // namespace

struct HttpServer::Impl {
  ServerConfig config;
  Backend* backend = nullptr;
  storage::MapStore* store = nullptr;
  std::shared_ptr<spdlog::logger> log;
  std::unique_ptr<TileRenderer> tiles;
  httplib::Server svr;
  std::thread thread;
  std::atomic<bool> stopped{false};
  std::atomic<bool> listen_returned{false};

  // Who is asking: nullopt (and a 401 reply) when credentials are required and wrong.
  std::optional<Caller> Authenticate(const httplib::Request& req, httplib::Response& res) const {
    if (config.clients.empty()) return Caller{"local", Role::kAdmin};
    std::string token;
    const std::string auth = req.get_header_value("Authorization");
    if (auth.rfind("Bearer ", 0) == 0) token = auth.substr(7);
    else if (req.has_param("token")) token = req.get_param_value("token");
    if (!token.empty())
      for (const auto& t : config.http.tokens)
        if (t.token == token) return Caller{t.name, t.role};
    res.set_header("WWW-Authenticate", "Bearer realm=\"mapkeep\"");
    SendError(res, 401, "UNAUTHENTICATED",
              token.empty() ? "this mapkeepd needs a token: open the page as /?token=YOUR_HTTP_TOKEN (auth.clients[].http_token)"
                            : "unknown token");
    return std::nullopt;
  }

  using Handler = std::function<void(const httplib::Request&, httplib::Response&, const Caller&)>;

  // Wraps a handler: authentication, minimum role, and no exception ever escapes.
  httplib::Server::Handler Wrap(Role min_role, Handler h) {
    return [this, min_role, h](const httplib::Request& req, httplib::Response& res) {
      auto caller = Authenticate(req, res);
      if (!caller) return;
      if (static_cast<int>(caller->role) < static_cast<int>(min_role)) {
        SendError(res, 403, "PERMISSION_DENIED",
                  std::string("role '") + RoleName(caller->role) + "' may not do this (needs " + RoleName(min_role) + ")");
        return;
      }
      try {
        h(req, res, *caller);
      } catch (const std::exception& e) {
        log->error("http {} {}: {}", req.method, req.path, e.what());
        SendError(res, 500, "INTERNAL", std::string("internal error: ") + e.what());
      }
    };
  }

  Result<uint32_t> Resolve(const std::string& map, const std::string& v) {
    if (!store) return Status::Unsupported("this mapkeepd's backend has no point data (the file backend): no renders");
    if (v.empty() || v == "head") {
      MAPKEEP_ASSIGN_OR_RETURN(uint32_t head, store->Head(map));
      if (head == 0) return Status::NotFound("map '" + map + "' has no version yet");
      return head;
    }
    return store->ResolveVersion(map, v);
  }

  Result<json> PostBody(const httplib::Request& req) {
    if (req.get_header_value("Content-Type").rfind("application/json", 0) != 0)
      return Status::InvalidArgument("POST needs Content-Type: application/json");
    json j = json::parse(req.body, nullptr, false);
    if (j.is_discarded() || !j.is_object()) return Status::InvalidArgument("the request body is not a JSON object");
    return j;
  }

  void Routes() {
    svr.Get("/", [](const httplib::Request&, httplib::Response& res) {
      const WebAsset* a = FindWebAsset("index.html");
      res.set_content(reinterpret_cast<const char*>(a->data), a->size, a->content_type);
    });
    svr.Get(R"(/static/([A-Za-z0-9_.-]+))", [](const httplib::Request& req, httplib::Response& res) {
      const WebAsset* a = FindWebAsset(req.matches[1]);
      if (!a) return SendError(res, 404, "NOT_FOUND", "no such file");
      res.set_header("Cache-Control", "no-cache");
      res.set_content(reinterpret_cast<const char*>(a->data), a->size, a->content_type);
    });
    svr.Get("/api/whoami", Wrap(Role::kRobot, [](const auto&, auto& res, const Caller& c) {
      SendJson(res, {{"name", c.name}, {"role", RoleName(c.role)}});
    }));
    svr.Get("/api/maps", Wrap(Role::kRobot, [this](const auto&, auto& res, const Caller&) {
      SendResult(res, backend->ListMaps());
    }));
    svr.Get(std::string("/api/maps/") + kMapRe + "/versions", Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
      SendResult(res, backend->ListVersions(req.matches[1]));
    }));
    svr.Get(std::string("/api/maps/") + kMapRe + "/versions/([A-Za-z0-9_.-]+)",
            Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
              const std::string map = req.matches[1], v = req.matches[2];
              std::optional<uint32_t> version;
              if (v != "head") {
                auto n = store ? store->ResolveVersion(map, v) : ParseVersionNumber(v, "version");
                if (!n.ok()) return SendStatus(res, n.status());
                version = *n;
              }
              SendResult(res, backend->ShowVersion(map, version));
            }));
    svr.Get(std::string("/api/maps/") + kMapRe + "/history", Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
      std::optional<BBox> bbox;
      if (req.has_param("bbox")) {
        auto b = ParseBBox(req.get_param_value("bbox"));
        if (!b.ok()) return SendStatus(res, b.status());
        bbox = *b;
      }
      SendResult(res, backend->History(req.matches[1], bbox));
    }));
    svr.Get(std::string("/api/maps/") + kMapRe + "/diff", Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
      auto a = ParseVersionNumber(req.get_param_value("a"), "a");
      auto b = ParseVersionNumber(req.get_param_value("b"), "b");
      if (!a.ok()) return SendStatus(res, a.status());
      if (!b.ok()) return SendStatus(res, b.status());
      SendResult(res, backend->Diff(req.matches[1], *a, *b, "", ""));
    }));
    svr.Get(std::string("/api/maps/") + kMapRe + "/extent", Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
      const std::string map = req.matches[1];
      auto v = Resolve(map, req.get_param_value("version"));
      if (!v.ok()) return SendStatus(res, v.status());
      auto e = tiles->Extent(map, *v);
      if (!e.ok()) return SendStatus(res, e.status());
      auto view = tiles->ViewBox(map, *v);
      if (!view.ok()) return SendStatus(res, view.status());
      SendJson(res, {{"map", map}, {"version", *v}, {"extent", *e}, {"view", *view}});
    }));
    svr.Get(std::string("/api/maps/") + kMapRe + R"(/tiles/([A-Za-z0-9_.-]+)/(\d+)/(-?\d+)/(-?\d+)\.png)",
            Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller&) {
              TileRequest t;
              t.map = req.matches[1];
              auto v = Resolve(t.map, req.matches[2]);
              if (!v.ok()) return SendStatus(res, v.status());
              t.version = *v;
              auto z = ParseInt(req.matches[3], "tile level");
              auto x = ParseInt(req.matches[4], "tile x");
              auto y = ParseInt(req.matches[5], "tile y");
              if (!z.ok()) return SendStatus(res, z.status());
              if (!x.ok()) return SendStatus(res, x.status());
              if (!y.ok()) return SendStatus(res, y.status());
              t.z = static_cast<int>(*z);
              t.x = *x;
              t.y = *y;
              const std::string color = req.has_param("color") ? req.get_param_value("color") : "change";
              if (!ParseTileColor(color, &t.color))
                return SendError(res, 400, "INVALID_ARGUMENT", "color must be change or height, got '" + color + "'");
              if (req.has_param("diff")) {
                auto a = Resolve(t.map, req.get_param_value("diff"));
                if (!a.ok()) return SendStatus(res, a.status());
                t.diff_from = *a;
              }
              auto png = tiles->Tile(t);
              if (!png.ok()) return SendStatus(res, png.status());
              // A numbered version never changes: the browser may keep its tiles.
              const bool immutable = std::string(req.matches[2]) != "head";
              res.set_header("Cache-Control", immutable ? "private, max-age=86400" : "no-cache");
              res.set_content(reinterpret_cast<const char*>((*png)->data()), (*png)->size(), "image/png");
            }));
    svr.Get("/api/jobs", Wrap(Role::kRobot, [this](const auto& req, auto& res, const Caller& c) {
      JobQuery q;
      if (req.has_param("map")) q.map = req.get_param_value("map");
      if (req.has_param("state")) q.state = req.get_param_value("state");
      if (req.has_param("limit")) {
        auto n = ParseInt(req.get_param_value("limit"), "limit");
        if (!n.ok() || *n < 1) return SendError(res, 400, "INVALID_ARGUMENT", "limit must be a positive integer");
        q.limit = static_cast<size_t>(std::min<int64_t>(*n, 10000));
      }
      if (c.role == Role::kRobot) q.owner = c.name;  // as job_status/list_jobs on the ZeroMQ side
      auto jobs = backend->ListJobs(q);
      if (!jobs.ok()) return SendStatus(res, jobs.status());
      json arr = json::array();
      for (const auto& j : *jobs) arr.push_back(JobToJson(j));
      SendJson(res, {{"jobs", arr}});
    }));
    svr.Post(std::string("/api/maps/") + kMapRe + "/rollback", Wrap(Role::kOperator, [this](const auto& req, auto& res, const Caller& c) {
      auto body = PostBody(req);
      if (!body.ok()) return SendStatus(res, body.status());
      if (!(*body).contains("to") || !(*body)["to"].is_number_unsigned())
        return SendError(res, 400, "INVALID_ARGUMENT", "rollback needs \"to\": a version number");
      const std::string msg = (*body).value("message", std::string("rollback from the web page"));
      auto r = backend->Rollback(req.matches[1], (*body)["to"].template get<uint32_t>(), msg, c.name);
      if (r.ok()) log->info("http: {} rolled map '{}' back to version {}", c.name, std::string(req.matches[1]), (*body)["to"].dump());
      SendResult(res, r);
    }));
    svr.Post(std::string("/api/maps/") + kMapRe + "/tag", Wrap(Role::kOperator, [this](const auto& req, auto& res, const Caller& c) {
      auto body = PostBody(req);
      if (!body.ok()) return SendStatus(res, body.status());
      if (!(*body).contains("version") || !(*body)["version"].is_number_unsigned() || !(*body).contains("label") ||
          !(*body)["label"].is_string())
        return SendError(res, 400, "INVALID_ARGUMENT", "tag needs \"version\" (number) and \"label\" (string)");
      auto r = backend->Tag(req.matches[1], (*body)["version"].template get<uint32_t>(), (*body)["label"].template get<std::string>());
      if (r.ok()) log->info("http: {} tagged map '{}' version {} as '{}'", c.name, std::string(req.matches[1]),
                            (*body)["version"].dump(), (*body)["label"].template get<std::string>());
      SendResult(res, r);
    }));
    svr.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
      if (!res.body.empty()) return;  // a handler's own error document
      SendError(res, res.status, res.status == 404 ? "NOT_FOUND" : "HTTP_ERROR",
                res.status == 404 ? "no route " + req.method + " " + req.path : "HTTP error");
    });
  }
};

Result<std::unique_ptr<HttpServer>> HttpServer::Start(const ServerConfig& config, Backend* backend,
                                                      storage::MapStore* store, std::shared_ptr<spdlog::logger> log) {
  std::string host;
  int port = 0;
  MAPKEEP_RETURN_IF_ERROR(ParseHostPort(config.http.listen, &host, &port));
  if (config.clients.empty() && !IsLoopbackHost(host))
    return Status::InvalidArgument("http.listen " + config.http.listen +
                                   " is not loopback and there is no auth allow-list: the page would be open to the network");
  std::unique_ptr<HttpServer> s(new HttpServer());
  s->impl_ = std::make_unique<Impl>();
  Impl& im = *s->impl_;
  im.config = config;
  im.backend = backend;
  im.store = store;
  im.log = std::move(log);
  if (store) im.tiles = std::make_unique<TileRenderer>(store, config.http.tile_cache_bytes);
  im.svr.new_task_queue = [] { return new httplib::ThreadPool(kHttpThreads); };
  im.Routes();  // without a store the render routes answer Unsupported (Resolve) before using tiles
  int bound = port;
  if (port == 0) {
    bound = im.svr.bind_to_any_port(host);
    if (bound <= 0) return Status::IoError("http: cannot bind " + host + " (any port)");
  } else if (!im.svr.bind_to_port(host, port)) {
    return Status::IoError("http: cannot bind " + config.http.listen + " (in use, or not an address of this machine)");
  }
  const std::string url_host = host.find(':') != std::string::npos ? "[" + host + "]" : host;
  s->url_ = "http://" + url_host + ":" + std::to_string(bound);
  im.thread = std::thread([&im] {
    im.svr.listen_after_bind();
    im.listen_returned = true;
  });
  im.log->info("web page at {}/ ({})", s->url_, config.clients.empty() ? "loopback, no credentials" : "bearer tokens");
  return s;
}

void HttpServer::Stop() {
  if (!impl_ || impl_->stopped.exchange(true)) return;
  // httplib's stop() does nothing until the listen loop runs: a Stop right after Start repeats
  // it until the loop has returned (bounded: 5 s).
  for (int i = 0; i < 500 && !impl_->listen_returned; ++i) {
    impl_->svr.stop();
    if (impl_->listen_returned) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  if (impl_->thread.joinable()) impl_->thread.join();
}

HttpServer::~HttpServer() { Stop(); }

}  // namespace mapkeep::daemon
