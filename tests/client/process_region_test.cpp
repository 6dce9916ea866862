// Region-scoped `mapkeep process` and `mapkeep update` (issue 22), run as a user runs them: a
// map of three copies of one simulated site laid far apart along x (a map file and a store
// version), the session placed by its initial guess on copy 0. Only the region the session can
// observe is read and written, and what is computed there equals the run on the one-copy map.


#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/io/cloud_io.h"
#include "core/pipeline/process.h"
#include "core/pipeline/region.h"
#include "core/sim/simulator.h"
#include "tests/common/block_site.h"
#include "tests/common/test_support.h"

namespace mapkeep {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using RunResult = testing::CliRun;
RunResult RunCli(const std::string& args) { return testing::RunMapkeep(args); }

json ReadJson(const std::string& path) { return json::parse(std::ifstream(path)); }

std::vector<uint8_t> FileBytes(const std::string& path) {
  auto b = io::ReadFileBytes(path);
  EXPECT_TRUE(b.ok()) << b.status().ToString();
  return b.ok() ? *b : std::vector<uint8_t>();
}

struct Site {
  testing::TempDir tmp;
  std::string one, three;  // map files: one copy, three copies along x
  std::string session;     // epoch 1 on copy 0 (world frame = copy 0's frame)
  size_t one_points = 0;
  double pitch_m = 0;
};

const Site& Get() {
  static Site* s = [] {
    auto* x = new Site;
    testing::BlockSite bs = testing::MakeBlockSite(x->tmp.path());
    const PointCloud& site = bs.prior;  // world frame
    x->session = bs.session_dir;
    const float range_m = bs.range_m;
    const Eigen::AlignedBox3f b = site.Bounds();
    x->pitch_m = std::max(b.sizes().x(), b.sizes().y()) + 3.0 * range_m + 100.0;
    PointCloud all = site;
    for (int i = 1; i < 3; ++i) {
      PointCloud c = site;
      for (auto& p : c.points) p.x() += float(i * x->pitch_m);
      all.Append(c);
    }
    x->one_points = site.size();
    x->one = x->tmp.File("one.ply");
    x->three = x->tmp.File("three.ply");
    EXPECT_TRUE(io::WritePly(x->one, site).ok());
    EXPECT_TRUE(io::WritePly(x->three, all).ok());
    return x;
  }();
  return *s;
}

TEST(ProcessRegion, MapFilePriorIsCroppedToTheRegionAndGivesTheOneCopyResult) {
  const Site& s = Get();
  const std::string o1 = s.tmp.File("out-one-whole"), o3 = s.tmp.File("out-three");
  auto whole = RunCli("process --prior " + s.one + " --session " + s.session + " --out " + o1 + " --whole-prior --json");
  ASSERT_EQ(whole.code, 0) << whole.out;
  auto region = RunCli("process --prior " + s.three + " --session " + s.session + " --out " + o3 + " --json");
  ASSERT_EQ(region.code, 0) << region.out;
  const json r1 = ReadJson(o1 + "/report.json"), r3 = ReadJson(o3 + "/report.json");
  EXPECT_TRUE(r1["region"]["box"].is_null());
  EXPECT_EQ(r1["region"]["why"], "--whole-prior");
  ASSERT_TRUE(r3["region"]["box"].is_array()) << r3["region"].dump();
  EXPECT_EQ(r3["region"]["prior_points_loaded"].get<size_t>(), 3 * s.one_points);
  const size_t in_region = r3["region"]["prior_points_in_region"].get<size_t>();
  EXPECT_GT(in_region, 0u);
  EXPECT_LE(in_region, s.one_points);
  // Nothing of the other copies reaches the pipeline or the output.
  EXPECT_LT(r3["region"]["box"][2].get<double>(), s.pitch_m / 2);
  auto life = io::ReadCloud(o3 + "/lifelong_map.pcd");
  ASSERT_TRUE(life.ok());
  for (const auto& p : life->points) ASSERT_LT(p.x(), s.pitch_m / 2);
  // The region holds every point of copy 0 this session can observe: the change figures equal
  // the run on the one-copy map.
  EXPECT_EQ(r3["change"]["session_voxels"], r1["change"]["session_voxels"]);
  EXPECT_EQ(r3["change"]["delta_points"], r1["change"]["delta_points"]);
  EXPECT_EQ(r3["T_map_session"], r1["T_map_session"]);
  std::printf("region: %zu of the copy's %zu points\n", in_region, s.one_points);
  if (in_region == s.one_points) {
    // The whole copy lies in the region (and in file order): byte-identical outputs.
    EXPECT_EQ(FileBytes(o3 + "/lifelong_map.pcd"), FileBytes(o1 + "/lifelong_map.pcd"));
    EXPECT_EQ(FileBytes(o3 + "/delta_map.pcd"), FileBytes(o1 + "/delta_map.pcd"));
  }
}

TEST(ProcessRegion, MapFilesAreStreamedWhereTheFormatAllowsAndGiveTheSameRegion) {
  const Site& s = Get();
  auto three = io::ReadCloud(s.three);
  ASSERT_TRUE(three.ok());
  const std::string pcd = s.tmp.File("three.pcd"), packed = s.tmp.File("three_compressed.pcd");
  ASSERT_TRUE(io::WritePcd(pcd, *three, io::PcdEncoding::kBinary).ok());
  ASSERT_TRUE(io::WritePcd(packed, *three, io::PcdEncoding::kBinaryCompressed).ok());
  std::map<std::string, json> reports;
  std::map<std::string, std::vector<uint8_t>> lifelong;
  for (const std::string& f : {s.three, pcd, packed}) {
    const std::string o = s.tmp.File("out-format-" + fs::path(f).filename().string());
    auto r = RunCli("process --prior " + f + " --session " + s.session + " --out " + o + " --json");
    ASSERT_EQ(r.code, 0) << f << ": " << r.out;
    reports[f] = ReadJson(o + "/report.json");
    lifelong[f] = FileBytes(o + "/lifelong_map.pcd");
    EXPECT_EQ(reports[f]["region"]["prior_points_loaded"].get<size_t>(), 3 * s.one_points) << f;
  }
  // Binary PLY and PCD are read in chunks (the 3-copy file is several chunks long); a
  // compressed PCD is read whole. All three give the same region and the same result.
  EXPECT_EQ(reports[s.three]["region"]["source"], "map file streamed, only the region's points kept");
  EXPECT_EQ(reports[pcd]["region"]["source"], "map file streamed, only the region's points kept");
  EXPECT_NE(reports[packed]["region"]["source"].get<std::string>().find("read whole (not DATA binary)"), std::string::npos)
      << reports[packed]["region"].dump();
  EXPECT_GT(3 * s.one_points, size_t{1} << 18);
  for (const std::string& f : {pcd, packed}) {
    EXPECT_EQ(reports[f]["region"]["prior_points_in_region"], reports[s.three]["region"]["prior_points_in_region"]) << f;
    EXPECT_EQ(reports[f]["change"], reports[s.three]["change"]) << f;
    EXPECT_TRUE(lifelong[f] == lifelong[s.three]) << f;
  }
  // A truncated file is a clear error, not a short map.
  const std::string cut = s.tmp.File("cut.ply");
  fs::copy_file(s.three, cut);
  fs::resize_file(cut, fs::file_size(cut) / 2);
  auto bad = RunCli("process --prior " + cut + " --session " + s.session + " --out " + s.tmp.File("out-cut"));
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("truncated"), std::string::npos) << bad.out;
}

TEST(ProcessRegion, StoreVersionPriorReadsOnlyTheRegionsTiles) {
  const Site& s = Get();
  const std::string store = " --store " + s.tmp.File("store-process") + " ";
  ASSERT_EQ(RunCli(store + "import site " + s.three).code, 0);
  ASSERT_EQ(RunCli(store + "import one " + s.one).code, 0);
  const std::string o = s.tmp.File("out-store"), o1 = s.tmp.File("out-store-one-whole");
  auto r = RunCli(store + "process --prior store:site@1 --session " + s.session + " --out " + o + " --json");
  ASSERT_EQ(r.code, 0) << r.out;
  auto one = RunCli(store + "process --prior store:one --whole-prior --session " + s.session + " --out " + o1 + " --json");
  ASSERT_EQ(one.code, 0) << one.out;
  const json rs = ReadJson(o + "/report.json"), r1 = ReadJson(o1 + "/report.json");
  ASSERT_TRUE(rs["region"]["box"].is_array()) << rs["region"].dump();
  EXPECT_EQ(rs["region"]["source"], "store tiles overlapping the box");
  // Exported from the store: only the box's points (the store crops its tiles to the box).
  const size_t loaded = rs["region"]["prior_points_loaded"].get<size_t>();
  EXPECT_GT(loaded, 0u);
  EXPECT_LE(loaded, s.one_points);
  EXPECT_EQ(rs["points"]["prior"].get<size_t>(), loaded);
  EXPECT_EQ(r1["points"]["prior"].get<size_t>(), s.one_points);
  auto life = io::ReadCloud(o + "/lifelong_map.pcd");
  ASSERT_TRUE(life.ok());
  for (const auto& p : life->points) ASSERT_LT(p.x(), s.pitch_m / 2);
  // Against the whole one-copy version (same tiles, same order): the same figures, and the
  // same files when the whole copy lies in the region.
  EXPECT_EQ(rs["T_map_session"], r1["T_map_session"]);
  EXPECT_EQ(rs["change"]["session_voxels"], r1["change"]["session_voxels"]);
  EXPECT_EQ(rs["change"]["delta_points"], r1["change"]["delta_points"]);
  std::printf("region: %zu of the copy's %zu points\n", loaded, s.one_points);
  if (loaded == s.one_points) {
    EXPECT_EQ(rs["points"]["lifelong"], r1["points"]["lifelong"]);
    EXPECT_EQ(FileBytes(o + "/lifelong_map.pcd"), FileBytes(o1 + "/lifelong_map.pcd"));
  }
  // Bad input: a version the map does not have is a clear error naming it.
  auto bad = RunCli(store + "process --prior store:site@7 --session " + s.session + " --out " + s.tmp.File("bad"));
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("store:site@7"), std::string::npos) << bad.out;
}

TEST(ProcessRegion, UpdateReadsAndRewritesOnlyTheRegionsTiles) {
  const Site& s = Get();
  const std::string store = " --store " + s.tmp.File("store-update") + " ";
  ASSERT_EQ(RunCli(store + "import site " + s.three).code, 0);
  auto u = RunCli(store + "update site " + s.session + " --json");
  ASSERT_EQ(u.code, 0) << u.out;
  const json j = json::parse(u.out.substr(u.out.find('{')));
  const json& reg = j["result"]["region"];
  ASSERT_TRUE(reg["box"].is_array()) << j.dump();
  const uint64_t read = reg["tiles_read"].get<uint64_t>(), total = reg["map_tiles"].get<uint64_t>();
  EXPECT_GT(read, 0u);
  EXPECT_LE(read * 3, total + 3) << reg.dump();
  EXPECT_LT(reg["bytes_read"].get<uint64_t>() * 2, FileBytes(s.three).size());
  // Tiles changed (rewritten, deleted or new) all lie in the box's tile range.
  const auto& box = reg["box"];
  const double tile = 25.0;  // the store's default
  const uint64_t range_tiles =
      uint64_t(std::floor(box[2].get<double>() / tile) - std::floor(box[0].get<double>() / tile) + 1) *
      uint64_t(std::floor(box[3].get<double>() / tile) - std::floor(box[1].get<double>() / tile) + 1);
  EXPECT_GT(j["result"]["tiles_changed"].get<uint64_t>(), 0u);
  EXPECT_LE(j["result"]["tiles_changed"].get<uint64_t>(), range_tiles);
  // The new version kept the other copies' tiles as they were: their points are all still there.
  const std::string v2 = s.tmp.File("v2.ply");
  ASSERT_EQ(RunCli(store + "export site --out " + v2).code, 0);
  auto cloud = io::ReadCloud(v2);
  ASSERT_TRUE(cloud.ok());
  size_t others = 0;
  for (const auto& p : cloud->points) others += p.x() > s.pitch_m / 2;
  EXPECT_EQ(others, 2 * s.one_points);
}

}  // namespace
}  // namespace mapkeep
