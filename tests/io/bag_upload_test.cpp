// End to end (issue 23): a drive recorded by the test bag writer (PointCloud2 + Odometry) as a
// sqlite3 bag and as MCAP with each compression -> `mapkeep import-bag` -> the session matches
// the truth (points, poses within 1e-6); `mapkeep upload BAG` to a real mapkeepd (as_is runner)
// -> a committed version whose map equals the same session uploaded as a directory. And
// `mapkeep export --format autoware|las` from a local store.
#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "core/io/autoware.h"
#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"
#include "tests/io/bag_writer.h"

namespace mapkeep::io {
namespace {

namespace fs = std::filesystem;
namespace tb = mapkeep::testing::bag;
using nlohmann::json;

struct Run {
  int code = -1;
  std::string out;
};

Run Sh(const std::string& cmd) {
  Run r;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) return r;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

json J(const Run& r) {
  // The last line that parses as a document (stderr is merged for messages).
  const size_t at = r.out.find('{');
  if (at == std::string::npos) return json();
  auto j = json::parse(r.out.substr(at), nullptr, false);
  return j.is_discarded() ? json() : j;
}

// Points of a cloud sorted, for order-independent comparison.
std::vector<std::array<float, 3>> Sorted(const PointCloud& c) {
  std::vector<std::array<float, 3>> v;
  for (const auto& p : c.points) v.push_back({p.x(), p.y(), p.z()});
  std::sort(v.begin(), v.end());
  return v;
}

class Daemon {
 public:
  explicit Daemon(const std::string& dir) {
    const std::string bin = testing::BinaryDir() + "/daemon/mapkeepd";
    const std::string cfg = dir + "/mapkeepd.json";
    std::ofstream(cfg) << json{
        {"store", dir + "/store"},
        {"endpoints", {{"frontend", "tcp://127.0.0.1:0"}, {"events", "tcp://127.0.0.1:0"}}},
        {"workers", 1},
        {"limits", {{"min_free_disk_bytes", 0}}},
        {"pipeline", {{"runner", "as_is"}}},
        {"log",
         {{"level", "warn"}}}}.dump();
    const testing::Spawned sp = testing::SpawnWithConfig(bin, cfg);
    pid_ = sp.pid;
    f_ = sp.out;
    if (!f_) return;
    char line[512] = {0};
    if (!fgets(line, sizeof line, f_)) return;
    const std::string s(line);
    const size_t a = s.find("frontend=");
    if (a == std::string::npos) return;
    endpoint = s.substr(a + 9, s.find(" events=") - a - 9);
  }
  ~Daemon() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      int st = 0;
      waitpid(pid_, &st, 0);
    }
    if (f_) fclose(f_);
  }
  std::string endpoint;

 private:
  pid_t pid_ = -1;
  FILE* f_ = nullptr;
};

TEST(BagUpload, ImportAndUploadMatchTheDirectorySession) {
  const std::string cli = testing::BinaryDir() + "/client/mapkeep";
  if (!fs::exists(cli) || !fs::exists(testing::BinaryDir() + "/daemon/mapkeepd"))
    GTEST_SKIP() << "binaries not built";
  testing::TempDir tmp;
  tb::Truth truth;
  const auto msgs = tb::MakeDrive(5, 400, 21, &truth);
  // The same drive as a session directory (the reference).
  std::vector<PointCloud> scans;
  for (const auto& c : truth.clouds) {
    PointCloud pc;
    for (const auto& p : c) {
      pc.points.push_back(p.head<3>());
      pc.intensity.push_back(p[3]);
    }
    scans.push_back(pc);
  }
  std::vector<double> times;
  for (int64_t t : truth.stamps_ns)
    times.push_back(static_cast<double>(t - truth.stamps_ns[0]) * 1e-9);
  SessionMeta meta;
  meta.robot = "drive";
  meta.started_at = "2023-11-14T22:13:20.005Z";
  ASSERT_TRUE(WriteSession(tmp.File("dir_session"), meta, scans, truth.T_odom_base, times).ok());
  // The bags.
  std::vector<std::pair<std::string, std::string>> bags;  // name, path
  fs::create_directories(tmp.File("bag_db3"));
  tb::WriteDb3(tmp.File("bag_db3/bag_db3_0.db3"), msgs, 3);
  tb::WriteMetadataYaml(tmp.File("bag_db3"), "sqlite3", "bag_db3_0.db3");
  bags.push_back({"db3", tmp.File("bag_db3")});
  for (const char* comp : {"zstd", "lz4", ""}) {
    tb::McapOptions o;
    o.compression = comp;
    const auto file = tb::WriteMcap(msgs, o);
    const std::string name = *comp ? comp : "none";
    const std::string path = tmp.File("drive_" + name + ".mcap");
    std::ofstream(path, std::ios::binary)
        .write(reinterpret_cast<const char*>(file.data()),
               static_cast<std::streamsize>(file.size()));
    bags.push_back({name, path});
  }

  // import-bag -> session equal to the directory one.
  auto ref = OpenSession(tmp.File("dir_session"));
  ASSERT_TRUE(ref.ok()) << ref.status().ToString();
  auto ref_points = AccumulateSession(*ref);
  ASSERT_TRUE(ref_points.ok());
  for (const auto& [name, path] : bags) {
    const std::string out = tmp.File("imported_" + name);
    auto r = Sh(cli + " import-bag " + path + " --out " + out + " --json");
    ASSERT_EQ(r.code, 0) << name << ": " << r.out;
    EXPECT_EQ(J(r)["scans"], 5) << r.out;
    auto s = OpenSession(out);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    ASSERT_EQ(s->num_scans(), ref->num_scans());
    for (size_t i = 0; i < s->num_scans(); ++i) {
      EXPECT_LT(
          (s->T_session_scan[i].matrix() - ref->T_session_scan[i].matrix()).cwiseAbs().maxCoeff(),
          1e-6)
          << name << " scan " << i;
      EXPECT_NEAR(s->scan_times_s[i], ref->scan_times_s[i], 1e-9);
    }
    auto pts = AccumulateSession(*s);
    ASSERT_TRUE(pts.ok());
    EXPECT_EQ(pts->size(), ref_points->size()) << name;
    EXPECT_EQ(Sorted(*pts), Sorted(*ref_points)) << name;
  }
  // A second import into the same directory is refused.
  EXPECT_NE(Sh(cli + " import-bag " + bags[0].second + " --out " + tmp.File("imported_db3")).code,
            0);

  // upload BAG -> committed version equal to the directory upload.
  Daemon d(tmp.path());
  ASSERT_FALSE(d.endpoint.empty()) << "mapkeepd did not start";
  const std::string base = cli + " --server " + d.endpoint + " ";
  auto upload_and_export = [&](const std::string& map, const std::string& what) -> PointCloud {
    EXPECT_EQ(Sh(base + "create-map " + map + " --json").code, 0);
    auto up = Sh(base + "upload --map " + map + " " + what + " --json");
    EXPECT_EQ(up.code, 0) << up.out;
    const int64_t job = J(up).value("job_id", int64_t{0});
    auto follow = Sh(base + "job " + std::to_string(job) + " --follow --json");
    EXPECT_EQ(J(follow)["state"], "succeeded") << follow.out;
    const std::string out = tmp.File(map + ".pcd");
    auto ex = Sh(base + "export " + map + " --out " + out + " --json");
    EXPECT_EQ(ex.code, 0) << ex.out;
    auto c = ReadPcd(out);
    EXPECT_TRUE(c.ok()) << c.status().ToString();
    return c.ok() ? *c : PointCloud();
  };
  const PointCloud from_dir = upload_and_export("site_dir", tmp.File("dir_session"));
  ASSERT_EQ(from_dir.size(), 5u * 400u);
  const auto want = Sorted(from_dir);
  for (const auto& [name, path] : bags) {
    const PointCloud from_bag = upload_and_export("site_" + name, path);
    EXPECT_EQ(from_bag.size(), from_dir.size()) << name;
    const auto got = Sorted(from_bag);
    ASSERT_EQ(got.size(), want.size());
    double worst = 0;
    for (size_t i = 0; i < got.size(); ++i)
      for (int k = 0; k < 3; ++k)
        worst = std::max(worst, static_cast<double>(std::fabs(got[i][k] - want[i][k])));
    EXPECT_LT(worst, 1e-4) << name;  // float32 map coordinates of poses equal within 1e-6
  }
  // The same drive in the SC-LIO-SAM saver layout (Scans/, optimized_poses.txt, absolute
  // times.txt) uploads to the same map too.
  fs::create_directories(tmp.File("sc_lio_sam/Scans"));
  std::ofstream sc_times(tmp.File("sc_lio_sam/times.txt"));
  for (size_t i = 0; i < scans.size(); ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "%06zu.pcd", i);
    ASSERT_TRUE(WritePcd(tmp.File(std::string("sc_lio_sam/Scans/") + name), scans[i]).ok());
    sc_times << std::to_string(static_cast<double>(truth.stamps_ns[i]) * 1e-9) << "\n";
  }
  sc_times.close();
  ASSERT_TRUE(WriteKittiPoses(tmp.File("sc_lio_sam/optimized_poses.txt"), truth.T_odom_base).ok());
  const PointCloud from_sc = upload_and_export("site_sc", tmp.File("sc_lio_sam"));
  EXPECT_EQ(Sorted(from_sc), want);
  // A file that is not a recording is a clear error and no upload.
  std::ofstream(tmp.File("junk.mcap")) << "junk";
  auto bad = Sh(base + "upload --map site_dir " + tmp.File("junk.mcap") + " --json");
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("not an MCAP file"), std::string::npos) << bad.out;
}

TEST(CliExport, AutowareAndLasFromALocalStoreWithTheMapsCrs) {
  const std::string cli = testing::BinaryDir() + "/client/mapkeep";
  if (!fs::exists(cli)) GTEST_SKIP() << "mapkeep not built";
  testing::TempDir tmp;
  PointCloud map;
  for (int i = 0; i < 3000; ++i) {
    map.points.emplace_back(static_cast<float>(i % 60) - 30.5f, static_cast<float>(i / 60) - 10.25f,
                            1.0f);
    map.intensity.push_back(static_cast<float>(i % 7));
    map.label.push_back(i % 2 ? 50 : 72);  // building, terrain
  }
  ASSERT_TRUE(WritePcd(tmp.File("map.pcd"), map).ok());
  const std::string wkt = "GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\"]]";
  const std::string base = cli + " --store " + tmp.File("store") + " ";
  auto imp = Sh(base + "import site " + tmp.File("map.pcd") + " --metadata '" +
                json{{"crs_wkt", wkt}}.dump() + "' --json");
  ASSERT_EQ(imp.code, 0) << imp.out;
  auto aw =
      Sh(base + "export site --format autoware --grid 10 --out " + tmp.File("aw") + " --json");
  ASSERT_EQ(aw.code, 0) << aw.out;
  auto meta = ReadAutowareMetadata(tmp.File("aw/pointcloud_map_metadata.yaml"));
  ASSERT_TRUE(meta.ok()) << meta.status().ToString();
  EXPECT_EQ(meta->x_resolution, 10.0);
  size_t total = 0;
  for (const auto& t : meta->tiles) {
    auto c = ReadPcd(tmp.File("aw/" + t.file));
    ASSERT_TRUE(c.ok());
    for (const auto& p : c->points) {
      EXPECT_TRUE(p.x() >= t.x_min && p.x() < t.x_min + 10 && p.y() >= t.y_min &&
                  p.y() < t.y_min + 10)
          << t.file;
    }
    total += c->size();
  }
  EXPECT_EQ(total, map.size());
  EXPECT_EQ(J(aw)["tiles"].size(), meta->tiles.size());
  auto las = Sh(base + "export site --out " + tmp.File("site.las") + " --json");
  ASSERT_EQ(las.code, 0) << las.out;
  ReadReport rep;
  auto back = ReadLas(tmp.File("site.las"), &rep);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(rep.crs_wkt, wkt);
  ASSERT_EQ(back->size(), map.size());
  std::map<uint16_t, size_t> classes;
  for (uint16_t l : back->label) ++classes[l];
  EXPECT_EQ(classes[50], 1500u);
  EXPECT_EQ(classes[72], 1500u);
  // Bad requests are clear errors.
  auto bad = Sh(base + "export site --format autoware --grid 0 --out " + tmp.File("aw0"));
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("--grid"), std::string::npos) << bad.out;
  bad = Sh(base + "export site --format shp --out " + tmp.File("x.shp"));
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("--format must be"), std::string::npos) << bad.out;
}

}  // namespace
}  // namespace mapkeep::io
