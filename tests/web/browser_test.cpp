// End to end, as an operator sees it: a real mapkeepd (pipeline runner, map store, web page)
// holding a small simulated site uploaded by "robot-01"; headless Chromium loads the page and
// the test checks the DOM (versions listed with their author, tiles loaded in the version view
// and the diff view, the diff's counts) and the screenshot's pixels (the change colours of the
// render and the diff). The same sessions run through `mapkeep --store DIR update` on a
// local store give the same versions, point for point.
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <regex>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/io/cloud_io.h"
#include "tests/common/test_support.h"
#include "tests/web/web_test_util.h"

namespace mapkeep::webtest {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

json J(const Run& r) {
  auto j = json::parse(r.out, nullptr, false);
  return j.is_discarded() ? json() : j;
}

int Count(const std::string& s, const std::regex& re) {
  return static_cast<int>(std::distance(std::sregex_iterator(s.begin(), s.end(), re), std::sregex_iterator()));
}

// Points of a cloud as sorted (x, y, z, change) tuples: equal content in any order.
std::vector<std::array<float, 4>> Sorted(const PointCloud& c) {
  std::vector<std::array<float, 4>> v;
  for (size_t i = 0; i < c.size(); ++i)
    v.push_back({c.points[i].x(), c.points[i].y(), c.points[i].z(), c.has_change() ? static_cast<float>(c.change[i]) : -1.0f});
  std::sort(v.begin(), v.end());
  return v;
}

// Pixels within 12 of `rgb` in every channel.
int PixelsNear(const cv::Mat& bgr, int r, int g, int b) {
  int n = 0;
  for (int y = 0; y < bgr.rows; ++y)
    for (int x = 0; x < bgr.cols; ++x) {
      const auto p = bgr.at<cv::Vec3b>(y, x);
      if (std::abs(p[2] - r) <= 12 && std::abs(p[1] - g) <= 12 && std::abs(p[0] - b) <= 12) ++n;
    }
  return n;
}

TEST(WebPage, ChromiumShowsTimelineRenderAndDiffAndUpdateMatchesMapkeepd) {
  if (!fs::exists(Cli()) || !fs::exists(DaemonBinary())) GTEST_SKIP() << "mapkeep / mapkeepd not built";
  const std::string chromium = FindChromium();
  if (chromium.empty()) GTEST_SKIP() << "chromium is not installed (scripts/setup installs the Debian package 'chromium')";
  testing::TempDir tmp;
  const std::string site = tmp.File("site");
  auto sim = SimulateSmallSite(site);
  ASSERT_EQ(sim.code, 0) << sim.out;

  const std::string cfg = tmp.File("mapkeepd.json");
  std::ofstream(cfg) << json{{"store", tmp.File("store")},
                             {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
                             {"http", {{"listen", "127.0.0.1:0"}}},
                             {"workers", 1},
                             {"limits", {{"min_free_disk_bytes", 0}}},
                             {"pipeline", {{"runner", "auto"}}},
                             {"log", {{"level", "warn"}}}}.dump();
  Daemon d(DaemonBinary(), cfg);
  ASSERT_TRUE(d.ok()) << "mapkeepd did not start";
  ASSERT_FALSE(d.http.empty()) << "mapkeepd printed no http= (built without cpp-httplib?)";
  const std::string remote = Cli() + " --server " + d.frontend + " ";
  ASSERT_EQ(Sh(remote + "create-map site").code, 0);
  for (const char* epoch : {"epoch_00", "epoch_01"}) {
    auto up = Sh("MAPKEEP_CLIENT_NAME=robot-01 " + remote + "upload --map store:site " + site + "/" + epoch + " --follow --json", true);
    ASSERT_EQ(up.code, 0) << up.out;
  }
  auto versions = J(Sh(remote + "versions site --json"));
  ASSERT_EQ(versions["versions"].size(), 2u) << versions.dump();
  for (const auto& v : versions["versions"]) EXPECT_EQ(v["author"], "robot-01") << "the author is the robot, not a host/pid";
  EXPECT_GT(versions["versions"][1]["changes"]["emerging"].get<int>(), 0) << versions.dump();
  ASSERT_EQ(Sh(remote + "tag site 1 baseline").code, 0);

  // ---- the same sessions through `update` on a local store: the same versions ----
  const std::string local = Cli() + " --store " + tmp.File("local") + " ";
  ASSERT_EQ(Sh(local + "create-map site").code, 0);
  for (const char* epoch : {"epoch_00", "epoch_01"}) {
    auto u = Sh(local + "update site " + site + "/" + epoch + " --author robot-01 --json", true);
    ASSERT_EQ(u.code, 0) << u.out;
  }
  auto local_versions = J(Sh(local + "versions site --json"));
  ASSERT_EQ(local_versions["versions"].size(), 2u) << local_versions.dump();
  for (int v = 1; v <= 2; ++v) {
    const std::string a = tmp.File("remote_v" + std::to_string(v) + ".pcd"), b = tmp.File("local_v" + std::to_string(v) + ".pcd");
    ASSERT_EQ(Sh(remote + "export site --version " + std::to_string(v) + " --out " + a).code, 0);
    ASSERT_EQ(Sh(local + "export site --version " + std::to_string(v) + " --out " + b).code, 0);
    auto ca = io::ReadCloud(a), cb = io::ReadCloud(b);
    ASSERT_TRUE(ca.ok() && cb.ok());
    ASSERT_GT(ca->size(), 1000u);
    EXPECT_EQ(ca->size(), cb->size()) << "version " << v;
    EXPECT_TRUE(Sorted(*ca) == Sorted(*cb)) << "version " << v << ": update and mapkeepd differ";
    const auto& lv = local_versions["versions"][v - 1];
    const auto& rv = versions["versions"][v - 1];
    EXPECT_EQ(lv["changes"], rv["changes"]) << "version " << v;
    EXPECT_EQ(lv["author"], "robot-01");
  }
  // store:NAME@VERSION as a --map: render a local version (and a tag of the remote one).
  auto r = Sh(local + "render store:site@1 --out " + tmp.File("v1.png") + " --color change", true);
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_TRUE(fs::exists(tmp.File("v1.png")));
  auto info = Sh(remote + "render store:site@baseline --out " + tmp.File("b.png"), true);
  EXPECT_EQ(info.code, 0) << info.out;
  auto missing = Sh(local + "render store:site@7 --out " + tmp.File("x.png"), true);
  EXPECT_NE(missing.code, 0);
  EXPECT_NE(missing.out.find("store:site@7"), std::string::npos) << missing.out;

  // ---- the page in headless Chromium ----
  const std::string url = d.http + "/?map=site&box=-1000,-1000,1000,1000";
  const std::string flags = " --headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run --mute-audio"
                            " --user-data-dir=" + tmp.File("chromium") + " --window-size=1500,950 --virtual-time-budget=25000 ";
  auto dom = Sh(chromium + flags + "--dump-dom '" + url + "'");
  ASSERT_EQ(dom.code, 0) << "chromium failed";
  const std::string& html = dom.out;
  EXPECT_NE(html.find("data-state=\"ready\""), std::string::npos) << html.substr(0, 3000);
  EXPECT_NE(html.find("data-versions=\"2\""), std::string::npos);
  EXPECT_EQ(Count(html, std::regex("<tr class=\"clickable[^\"]*\" data-version=\"[0-9]+\"")), 2) << html.substr(0, 3000);
  EXPECT_NE(html.find("robot-01"), std::string::npos) << "the author in the timeline";
  EXPECT_NE(html.find(">baseline<"), std::string::npos) << "the tag in the timeline";
  EXPECT_NE(html.find("emerging "), std::string::npos) << "change counts per class";
  // Tiles loaded (data-loaded is set by the image's onload): the version view and the diff view.
  const int loaded = Count(html, std::regex("<img class=\"tile\"[^>]*data-loaded=\"1\""));
  EXPECT_GE(loaded, 2) << html.substr(0, 3000);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(html, m, std::regex("data-view-tiles=\"([0-9]+)\""))) << html.substr(0, 2000);
  EXPECT_GE(std::stoi(m[1]), 1);
  ASSERT_TRUE(std::regex_search(html, m, std::regex("data-diff-tiles=\"([0-9]+)\"")));
  EXPECT_GE(std::stoi(m[1]), 1);
  ASSERT_TRUE(std::regex_search(html, m, std::regex("id=\"diff-summary\" data-added=\"([0-9]+)\" data-removed=\"([0-9]+)\"")))
      << html.substr(0, 3000);
  EXPECT_GT(std::stoi(m[1]), 0);
  // Region history of a box around the whole site: both versions changed it.
  EXPECT_NE(html.find("data-bbox=\"-1000.0,-1000.0,1000.0,1000.0\""), std::string::npos) << html.substr(0, 3000);
  EXPECT_EQ(Count(html, std::regex("data-region-version=\"[0-9]+\"")), 2) << html.substr(0, 3000);

  // The screenshot, kept under the build directory.
  const std::string shot = testing::BinaryDir() + "/tests/web/web_page.png";
  fs::remove(shot);
  auto sc = Sh(chromium + flags + "--screenshot=" + shot + " '" + url + "'");
  ASSERT_EQ(sc.code, 0);
  ASSERT_TRUE(fs::exists(shot));
  cv::Mat img = cv::imread(shot, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 1500);
  // The rendered version (change colours: co_existing dark grey, emerging green) and the diff
  // (added green over the older version in light grey).
  EXPECT_GT(PixelsNear(img, 90, 90, 90), 500) << "no co_existing pixels: the version render is missing";
  EXPECT_GT(PixelsNear(img, 200, 200, 200), 500) << "no older-version pixels in the diff view";
  EXPECT_GT(PixelsNear(img, 30, 190, 60) + PixelsNear(img, 30, 170, 60), 20) << "no emerging / added pixels";
  EXPECT_EQ(d.Stop(), 0);
}

}  // namespace
}  // namespace mapkeep::webtest
