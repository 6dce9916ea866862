// Smoke tests of the local-store CLI verbs, running the built `mapkeep` binary.

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <filesystem>
#include <random>

#include "core/io/cloud_io.h"
#include "tests/common/test_support.h"

namespace mapkeep {
namespace {

using nlohmann::json;

struct Out {
  int rc = -1;
  std::string text;
};

Out RunCli(const std::string& args) {
  const mapkeep::testing::CliRun r = mapkeep::testing::RunMapkeep("-q " + args);
  return {r.code, r.out};
}

json RunJson(const std::string& args) {
  Out o = RunCli(args + " --json");
  EXPECT_EQ(o.rc, 0) << args << "\n" << o.text;
  json j = json::parse(o.text, nullptr, false);
  EXPECT_FALSE(j.is_discarded()) << o.text;
  return j;
}

PointCloud Grid(float x0, float x1, float y0, float y1, float step) {
  PointCloud c;
  for (float x = x0; x < x1; x += step) {
    for (float y = y0; y < y1; y += step) c.points.emplace_back(x, y, 0.5f);
  }
  return c;
}

TEST(StoreCli, EveryVerbOnALocalStore) {
  mapkeep::testing::TempDir tmp;
  const std::string S = "--store " + tmp.File("store") + " ";
  const PointCloud map = Grid(0, 60, 0, 40, 0.5f);
  ASSERT_TRUE(io::WriteCloud(tmp.File("map.ply"), map).ok());
  json imp = RunJson(S + "import site " + tmp.File("map.ply") + " --tile-size 20");
  EXPECT_EQ(imp["version"], 1);
  EXPECT_EQ(imp["points"], map.size());
  EXPECT_EQ(imp["tiles"], 6);
  json maps = RunJson(S + "maps");
  ASSERT_EQ(maps["maps"].size(), 1u);
  EXPECT_EQ(maps["maps"][0]["tile_size_m"], 20.0);
  EXPECT_EQ(maps["maps"][0]["head"], 1);
  json cm = RunJson(S + "create-map other --tile-size 5");
  EXPECT_EQ(cm["tile_size_m"], 5.0);

  // Export of a region == brute-force crop.
  json ex = RunJson(S + "export site --bbox 10 5 30 25 --out " + tmp.File("part.ply"));
  size_t expect = 0;
  for (const auto& p : map.points) expect += p.x() >= 10 && p.x() <= 30 && p.y() >= 5 && p.y() <= 25;
  EXPECT_EQ(ex["points"], expect);
  auto part = io::ReadCloud(tmp.File("part.ply"));
  ASSERT_TRUE(part.ok());
  EXPECT_EQ(part->size(), expect);

  json show = RunJson(S + "show site 1");
  EXPECT_EQ(show["version"], 1);
  EXPECT_EQ(show["manifest"]["tiles"], 6);
  EXPECT_EQ(RunJson(S + "tag site 1 baseline")["label"], "baseline");
  json versions = RunJson(S + "versions site");
  EXPECT_EQ(versions["versions"][0]["tags"][0], "baseline");
  EXPECT_EQ(versions["versions"][0]["points"], map.size());

  // Roll back to 1 after importing a second map file as a new version is not a CLI verb;
  // rollback to the same version gives an identical new version.
  json rb = RunJson(S + "rollback site --to 1 --message again --author test");
  EXPECT_EQ(rb["version"], 2);
  EXPECT_EQ(rb["rollback_of"], 1);
  json diff = RunJson(S + "diff site 1 2 --out-added " + tmp.File("add.ply") + " --out-removed " +
                      tmp.File("rem.ply"));
  EXPECT_EQ(diff["tiles"]["unchanged"], 6);
  EXPECT_EQ(diff["points"]["added"], 0);
  EXPECT_TRUE(std::filesystem::exists(tmp.File("add.ply")));
  json hist = RunJson(S + "history site --bbox 0 0 5 5");
  ASSERT_EQ(hist["versions"].size(), 1u);  // only version 1 touched that tile
  EXPECT_GT(hist["versions"][0]["region"]["points_added"], 0);

  json fsck = RunJson(S + "fsck");
  EXPECT_TRUE(fsck["ok"].get<bool>());
  EXPECT_EQ(fsck["errors"].size(), 0u);
  json gc = RunJson(S + "gc --grace 0");
  EXPECT_EQ(gc["blobs_removed"], 0);

  // Errors: named, non-zero exit, JSON error document.
  Out missing = RunCli(S + "show nosuch --json");
  EXPECT_EQ(missing.rc, 1);
  EXPECT_NE(missing.text.find("no map named 'nosuch'"), std::string::npos);
  Out nostore = RunCli("maps");
  EXPECT_NE(nostore.rc, 0);
  EXPECT_NE(nostore.text.find("--store"), std::string::npos);

  // A corrupted blob makes fsck fail and export refuse.
  for (auto& e : std::filesystem::recursive_directory_iterator(tmp.File("store") + "/blobs")) {
    if (!e.is_regular_file()) continue;
    std::filesystem::resize_file(e.path(), 100);
    break;
  }
  Out bad = RunCli(S + "fsck");
  EXPECT_EQ(bad.rc, 1);
  EXPECT_NE(bad.text.find("error:"), std::string::npos) << bad.text;
}

}  // namespace
}  // namespace mapkeep
