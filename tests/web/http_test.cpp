// The web page's server in-process (daemon/http_server.h, http_tiles.h): config checks, tiles
// drawn where the points are (decoded PNG pixels), diff tiles showing what was added and
// removed, the /api documents, roles and tokens, rollback/tag only for operators.
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <gtest/gtest.h>
#include <spdlog/sinks/null_sink.h>
#include <spdlog/spdlog.h>

#include <opencv2/imgcodecs.hpp>

#include "daemon/backend_factory.h"
#include "daemon/config.h"
#include "daemon/http_server.h"
#include "daemon/http_tiles.h"
#include "storage/map_store.h"
#include "tests/common/test_support.h"

// Last: httplib.h pulls in <resolv.h>, whose `_res` macro breaks Eigen headers after it.
#include <httplib.h>

namespace mapkeep::daemon {
namespace {

using nlohmann::json;

// A 20 m x 20 m floor at z = 0 (10 cm grid, co_existing) and, when `with_box`, a 2 m x 2 m
// box at x, y in [10, 12) rising to 3 m (emerging).
PointCloud Site(bool with_box) {
  PointCloud c;
  for (int i = 0; i < 200; ++i)
    for (int j = 0; j < 200; ++j) {
      c.points.emplace_back(0.05f + 0.1f * i, 0.05f + 0.1f * j, 0.0f);
      c.change.push_back(static_cast<uint8_t>(ChangeClass::kCoExisting));
    }
  if (with_box)
    for (int i = 0; i < 20; ++i)
      for (int j = 0; j < 20; ++j) {
        c.points.emplace_back(10.05f + 0.1f * i, 10.05f + 0.1f * j, 3.0f);
        c.change.push_back(static_cast<uint8_t>(ChangeClass::kEmerging));
      }
  return c;
}

cv::Mat Decode(const std::vector<uint8_t>& png) { return cv::imdecode(png, cv::IMREAD_COLOR); }
cv::Vec3b Rgb(const cv::Mat& m, int u, int v) {
  const cv::Vec3b bgr = m.at<cv::Vec3b>(v, u);
  return {bgr[2], bgr[1], bgr[0]};
}

struct StoreFixture {
  testing::TempDir tmp;
  std::unique_ptr<Backend> backend;
  storage::MapStore* store = nullptr;

  StoreFixture() {
    auto b = OpenStoreBackend(tmp.path() + "/store", json::object());
    EXPECT_TRUE(b.ok()) << b.status().ToString();
    backend = std::move(*b);
    store = StoreOf(backend.get());
    storage::VersionMeta m1;
    m1.author = "robot-01";
    m1.message = "first";
    EXPECT_TRUE(store->ImportMap("site", Site(false), 10.0, m1).ok());
    storage::VersionMeta m2;
    m2.author = "robot-02";
    m2.message = "box appeared";
    PointCloud added;
    const PointCloud v2 = Site(true);
    for (size_t i = 40000; i < v2.size(); ++i) {
      added.points.push_back(v2.points[i]);
      added.change.push_back(v2.change[i]);
    }
    EXPECT_TRUE(store->CommitCloud("site", 1, v2, m2, {}, added).ok());
  }
};

TEST(HttpConfig, ListenAndTokensAreChecked) {
  json base = {{"store", "/tmp/x"}, {"http", {{"listen", "127.0.0.1:7480"}}}};
  auto ok = ParseConfig(base);
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_EQ(ok->http.listen, "127.0.0.1:7480");
  EXPECT_EQ(ok->http.tile_cache_bytes, uint64_t{64} << 20);

  json bad_port = base;
  bad_port["http"]["listen"] = "127.0.0.1:http";
  auto r = ParseConfig(bad_port);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("port"), std::string::npos) << r.status().message();

  json open = base;
  open["http"]["listen"] = "0.0.0.0:7480";  // no auth, no tokens: would be open to the network
  r = ParseConfig(open);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("http_token"), std::string::npos) << r.status().message();

  json unknown = base;
  unknown["http"]["listne"] = "127.0.0.1:1";
  r = ParseConfig(unknown);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("http.listne"), std::string::npos) << r.status().message();

  const std::string key = "rq:rM>}U?@Lns47E1%kR.o@n%FcmmsL/@{H8]yf7";  // any valid Z85 key
  json tokens = open;
  tokens["auth"] = {{"server_key_file", "/tmp/server.key"},
                    {"clients", {{{"name", "ops"}, {"role", "operator"}, {"public_key", key}, {"http_token", "short"}}}}};
  r = ParseConfig(tokens);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("at least 16"), std::string::npos) << r.status().message();
  tokens["auth"]["clients"][0]["http_token"] = "0123456789abcdef0123";
  r = ParseConfig(tokens);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->http.tokens.size(), 1u);
  EXPECT_EQ(r->http.tokens[0].name, "ops");
  EXPECT_EQ(r->http.tokens[0].role, Role::kOperator);
}

TEST(HttpTiles, PointsLandOnTheirPixelsAndTheDiffShowsWhatWasAdded) {
  StoreFixture f;
  TileRenderer tiles(f.store, 1 << 20);
  // Level 8: 16 m tiles, 6.25 cm per pixel. Tile (0, 0) covers x, y in [0, 16).
  ASSERT_DOUBLE_EQ(TileSideM(8), 16.0);
  TileRequest r{"site", 2, 8, 0, 0, TileColor::kChange, 0};
  auto png = tiles.Tile(r);
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  cv::Mat img = Decode(**png);
  ASSERT_EQ(img.cols, kTilePx);
  ASSERT_EQ(img.rows, kTilePx);
  const double res = 16.0 / kTilePx;
  auto pixel = [&](double x, double y) {
    return Rgb(img, static_cast<int>(x / res), kTilePx - 1 - static_cast<int>(y / res));
  };
  // The floor (co_existing, dark grey), the box (emerging, green; north is up), and nothing
  // beyond the 20 m site... which this tile does not reach: check the floor's colour instead.
  EXPECT_EQ(pixel(5.05, 5.05), cv::Vec3b(90, 90, 90));
  EXPECT_EQ(pixel(11.05, 11.05), cv::Vec3b(30, 190, 60));
  // Tile (1, 1) covers [16, 32): the floor ends at 20 m, the rest is background.
  auto far = tiles.Tile({"site", 2, 8, 1, 1, TileColor::kChange, 0});
  ASSERT_TRUE(far.ok());
  cv::Mat img2 = Decode(**far);
  EXPECT_EQ(Rgb(img2, static_cast<int>(2.0 / res), kTilePx - 1 - static_cast<int>(2.0 / res)), cv::Vec3b(90, 90, 90));
  EXPECT_EQ(Rgb(img2, static_cast<int>(8.0 / res), kTilePx - 1 - static_cast<int>(8.0 / res)), cv::Vec3b(250, 250, 250));

  // Height: the 3 m box is the top of the ramp (red end), the floor the bottom (blue end).
  auto h = tiles.Tile({"site", 2, 8, 0, 0, TileColor::kHeight, 0});
  ASSERT_TRUE(h.ok());
  cv::Mat hi = Decode(**h);
  const cv::Vec3b box = Rgb(hi, static_cast<int>(11.05 / res), kTilePx - 1 - static_cast<int>(11.05 / res));
  const cv::Vec3b floor = Rgb(hi, static_cast<int>(5.05 / res), kTilePx - 1 - static_cast<int>(5.05 / res));
  EXPECT_GT(box[0], box[2]);      // red > blue
  EXPECT_GT(floor[2], floor[0]);  // blue > red

  // The diff 1 -> 2: the box drawn in green over version 1 in light grey.
  auto d = tiles.Tile({"site", 2, 8, 0, 0, TileColor::kChange, 1});
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  cv::Mat di = Decode(**d);
  EXPECT_EQ(Rgb(di, static_cast<int>(11.05 / res), kTilePx - 1 - static_cast<int>(11.05 / res)), cv::Vec3b(30, 170, 60));
  EXPECT_EQ(Rgb(di, static_cast<int>(5.05 / res), kTilePx - 1 - static_cast<int>(5.05 / res)), cv::Vec3b(200, 200, 200));
  // And 2 -> 1 (a rollback's view): the box is what was removed, in red.
  auto back = tiles.Tile({"site", 1, 8, 0, 0, TileColor::kChange, 2});
  ASSERT_TRUE(back.ok());
  cv::Mat bi = Decode(**back);
  EXPECT_EQ(Rgb(bi, static_cast<int>(11.05 / res), kTilePx - 1 - static_cast<int>(11.05 / res)), cv::Vec3b(215, 30, 30));

  // Coarse levels come from the overview: level 4 (256 m tiles, 1 m per pixel) still shows the box.
  auto coarse = tiles.Tile({"site", 2, 4, 0, 0, TileColor::kChange, 0});
  ASSERT_TRUE(coarse.ok());
  cv::Mat ci = Decode(**coarse);
  EXPECT_EQ(Rgb(ci, 11, kTilePx - 1 - 11), cv::Vec3b(30, 190, 60));
  EXPECT_EQ(Rgb(ci, 5, kTilePx - 1 - 5), cv::Vec3b(90, 90, 90));

  // The same tile again is served from the cache, byte-identical.
  const uint64_t rendered = tiles.stats().rendered;
  auto again = tiles.Tile(r);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(**again, **png);
  EXPECT_EQ(tiles.stats().rendered, rendered);
  EXPECT_GE(tiles.stats().cache_hits, 1u);

  auto ext = tiles.Extent("site", 2);
  ASSERT_TRUE(ext.ok());
  EXPECT_NEAR((*ext)[0], 0.05, 1e-4);
  EXPECT_NEAR((*ext)[2], 19.95, 1e-4);
  // The view box leaves out the outermost percent of the overview's cells.
  auto view = tiles.ViewBox("site", 2);
  ASSERT_TRUE(view.ok());
  EXPECT_GT((*view)[0], 0.05);
  EXPECT_LT((*view)[0], 1.0);
  EXPECT_LT((*view)[2], 19.95);
  EXPECT_GT((*view)[2], 19.0);
  EXPECT_FALSE(tiles.Tile({"site", 2, 17, 0, 0, TileColor::kChange, 0}).ok());
  EXPECT_EQ(tiles.Tile({"site", 9, 8, 0, 0, TileColor::kChange, 0}).status().code(), StatusCode::kNotFound);
}

struct Http {
  std::unique_ptr<HttpServer> server;
  std::unique_ptr<httplib::Client> client;
  Http(const ServerConfig& config, Backend* backend, storage::MapStore* store) {
    auto log = std::make_shared<spdlog::logger>("t", std::make_shared<spdlog::sinks::null_sink_mt>());
    auto s = HttpServer::Start(config, backend, store, log);
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    server = std::move(*s);
    client = std::make_unique<httplib::Client>(server->url());
  }
};

json Body(const httplib::Result& r) {
  if (!r) return json();
  auto j = json::parse(r->body, nullptr, false);
  return j.is_discarded() ? json() : j;
}

TEST(HttpApi, DocumentsTilesAndThePageWithoutAuth) {
  StoreFixture f;
  ServerConfig config;
  config.store = f.tmp.path() + "/store";
  config.http.listen = "127.0.0.1:0";
  Http h(config, f.backend.get(), f.store);
  auto page = h.client->Get("/");
  ASSERT_TRUE(page);
  EXPECT_EQ(page->status, 200);
  EXPECT_NE(page->body.find("/static/app.js"), std::string::npos);
  // The page loads nothing from outside the machine.
  EXPECT_EQ(page->body.find("http://"), std::string::npos);
  EXPECT_EQ(page->body.find("https://"), std::string::npos);
  auto js = h.client->Get("/static/app.js");
  ASSERT_TRUE(js);
  EXPECT_EQ(js->status, 200);
  EXPECT_EQ(js->get_header_value("Content-Type").rfind("text/javascript", 0), 0u);
  EXPECT_EQ(js->body.find("https://"), std::string::npos);

  auto who = Body(h.client->Get("/api/whoami"));
  EXPECT_EQ(who["role"], "admin");
  auto versions = Body(h.client->Get("/api/maps/site/versions"));
  ASSERT_EQ(versions["versions"].size(), 2u) << versions.dump();
  EXPECT_EQ(versions["versions"][1]["author"], "robot-02");
  EXPECT_EQ(versions["versions"][1]["changes"]["emerging"], 400);
  EXPECT_EQ(Body(h.client->Get("/api/maps/site/versions/head"))["version"], 2);
  auto diff = Body(h.client->Get("/api/maps/site/diff?a=1&b=2"));
  EXPECT_EQ(diff["points"]["added"], 400) << diff.dump();
  // Region history: a box over the new structure lists version 2 (and the import), one far
  // away only the import.
  auto hist = Body(h.client->Get("/api/maps/site/history?bbox=10.5,10.5,11.5,11.5"));
  ASSERT_TRUE(hist["versions"].is_array()) << hist.dump();
  bool has_v2 = false;
  for (const auto& v : hist["versions"]) has_v2 = has_v2 || v["version"] == 2;
  EXPECT_TRUE(has_v2) << hist.dump();
  auto bad_box = h.client->Get("/api/maps/site/history?bbox=1,2,x,4");
  ASSERT_TRUE(bad_box);
  EXPECT_EQ(bad_box->status, 400);
  EXPECT_NE(bad_box->body.find("'x' is not a number"), std::string::npos) << bad_box->body;

  auto tile = h.client->Get("/api/maps/site/tiles/2/8/0/0.png?color=height");
  ASSERT_TRUE(tile);
  EXPECT_EQ(tile->status, 200);
  EXPECT_EQ(tile->get_header_value("Content-Type"), "image/png");
  cv::Mat img = cv::imdecode(std::vector<uint8_t>(tile->body.begin(), tile->body.end()), cv::IMREAD_COLOR);
  EXPECT_EQ(img.cols, kTilePx);
  auto bad_color = h.client->Get("/api/maps/site/tiles/2/8/0/0.png?color=rainbow");
  ASSERT_TRUE(bad_color);
  EXPECT_EQ(bad_color->status, 400);
  auto missing = h.client->Get("/api/maps/nosuch/versions");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
  EXPECT_EQ(Body(missing)["error"]["code"], "NOT_FOUND");
  auto ext = Body(h.client->Get("/api/maps/site/extent?version=head"));
  EXPECT_EQ(ext["version"], 2);

  // Rollback needs a JSON body (a cross-site form cannot roll the map back).
  auto form = h.client->Post("/api/maps/site/rollback", "to=1", "application/x-www-form-urlencoded");
  ASSERT_TRUE(form);
  EXPECT_EQ(form->status, 400);
  auto rb = h.client->Post("/api/maps/site/rollback", R"({"to": 1, "message": "undo the box"})", "application/json");
  ASSERT_TRUE(rb);
  ASSERT_EQ(rb->status, 200) << rb->body;
  EXPECT_EQ(Body(rb)["version"], 3);
  EXPECT_EQ(Body(rb)["author"], "local");
  auto tag = h.client->Post("/api/maps/site/tag", R"({"version": 1, "label": "before-box"})", "application/json");
  ASSERT_TRUE(tag);
  EXPECT_EQ(tag->status, 200) << tag->body;
  EXPECT_EQ(Body(h.client->Get("/api/maps/site/versions/before-box"))["version"], 1);
  EXPECT_EQ(Body(h.client->Get("/api/jobs"))["jobs"].size(), 0u);
}

TEST(HttpApi, TokensGiveTheClientsRoles) {
  StoreFixture f;
  ServerConfig config;
  config.store = f.tmp.path() + "/store";
  config.http.listen = "127.0.0.1:0";
  config.clients.push_back({"robot-07", "rq:rM>}U?@Lns47E1%kR.o@n%FcmmsL/@{H8]yf7", Role::kRobot});
  config.clients.push_back({"ops-alice", "rq:rM>}U?@Lns47E1%kR.o@n%FcmmsL/@{H8]yf8", Role::kOperator});
  config.http.tokens = {{"robot-token-0123456789", "robot-07", Role::kRobot},
                        {"ops-token-0123456789", "ops-alice", Role::kOperator}};
  Http h(config, f.backend.get(), f.store);
  auto anon = h.client->Get("/api/maps");
  ASSERT_TRUE(anon);
  EXPECT_EQ(anon->status, 401);
  EXPECT_NE(anon->body.find("token"), std::string::npos);
  auto wrong = h.client->Get("/api/maps", {{"Authorization", "Bearer nope"}});
  ASSERT_TRUE(wrong);
  EXPECT_EQ(wrong->status, 401);

  const httplib::Headers robot = {{"Authorization", "Bearer robot-token-0123456789"}};
  const httplib::Headers ops = {{"Authorization", "Bearer ops-token-0123456789"}};
  EXPECT_EQ(Body(h.client->Get("/api/whoami", robot))["name"], "robot-07");
  EXPECT_EQ(Body(h.client->Get("/api/maps", robot))["maps"].size(), 1u);
  // The token as a query parameter (how <img> tiles carry it).
  auto q = h.client->Get("/api/maps/site/tiles/2/8/0/0.png?token=robot-token-0123456789");
  ASSERT_TRUE(q);
  EXPECT_EQ(q->status, 200);
  auto denied = h.client->Post("/api/maps/site/rollback", robot, R"({"to": 1})", "application/json");
  ASSERT_TRUE(denied);
  EXPECT_EQ(denied->status, 403);
  EXPECT_NE(denied->body.find("robot"), std::string::npos) << denied->body;
  auto allowed = h.client->Post("/api/maps/site/rollback", ops, R"({"to": 1})", "application/json");
  ASSERT_TRUE(allowed);
  EXPECT_EQ(allowed->status, 200) << allowed->body;
  EXPECT_EQ(Body(allowed)["author"], "ops-alice");
  auto versions = Body(h.client->Get("/api/maps/site/versions", ops));
  EXPECT_EQ(versions["versions"].size(), 3u);
}

TEST(HttpApi, RefusesToOpenThePageToTheNetworkWithoutAuth) {
  StoreFixture f;
  ServerConfig config;
  config.store = f.tmp.path() + "/store";
  config.http.listen = "0.0.0.0:0";
  auto log = std::make_shared<spdlog::logger>("t", std::make_shared<spdlog::sinks::null_sink_mt>());
  auto s = HttpServer::Start(config, f.backend.get(), f.store, log);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("not loopback"), std::string::npos) << s.status().message();
}

TEST(HttpApi, StopRightAfterStartReturns) {
  StoreFixture f;
  ServerConfig config;
  config.store = f.tmp.path() + "/store";
  config.http.listen = "127.0.0.1:0";
  auto log = std::make_shared<spdlog::logger>("t", std::make_shared<spdlog::sinks::null_sink_mt>());
  for (int i = 0; i < 5; ++i) {
    auto s = HttpServer::Start(config, f.backend.get(), f.store, log);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    (*s)->Stop();  // must not hang even when the listen loop has not started yet
  }
}

}  // namespace
}  // namespace mapkeep::daemon
