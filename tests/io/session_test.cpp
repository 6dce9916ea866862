// Session directories: write/open/load/accumulate round trips, single-map sessions, and the
// structural errors (counts of poses/times/labels, missing files, non-rigid poses).

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"

namespace mapkeep::io {
namespace {

using mapkeep::testing::DataPath;
using mapkeep::testing::TempDir;

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::binary);
  f << text;
}

void ExpectError(const Status& s, std::initializer_list<std::string> pieces) {
  ASSERT_FALSE(s.ok());
  for (const auto& p : pieces)
    EXPECT_NE(s.message().find(p), std::string::npos)
        << "message '" << s.message() << "' lacks '" << p << "'";
}

PointCloud Scan(size_t n, uint32_t seed, bool labels) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-20.f, 20.f);
  PointCloud c(n);
  for (auto& p : c.points) p = Eigen::Vector3f(u(rng), u(rng), u(rng) * 0.1f);
  c.intensity.assign(n, 0.5f);
  if (labels) {
    c.label.resize(n);
    c.instance.resize(n);
    c.confidence.resize(n);
    for (size_t i = 0; i < n; ++i) {
      c.label[i] = i % 2 ? 10 : 50;
      c.instance[i] = i % 2 ? 3 : 0;
      c.confidence[i] = 0.25f * static_cast<float>(i % 5);
    }
  }
  return c;
}

struct Fixture {
  TempDir dir;
  std::string path = dir.File("session");
  std::vector<PointCloud> scans;
  std::vector<Isometry3d> poses;
  std::vector<double> times = {0.0, 0.1, 0.2};
  SessionMeta meta;
  Fixture() {
    for (uint32_t i = 0; i < 3; ++i) {
      scans.push_back(Scan(200 + i, i, true));
      poses.push_back(MakeTransform(2.0 * i, 0.5 * i, 0.0, 0.1 * i));
    }
    meta.robot = "rover-7";
    meta.started_at = "2026-03-01T10:00:00Z";
    meta.initial_guess = MakeTransform(100, -50, 2, 0.7);
    meta.sensor_json = "{\"model\": \"OS1-128\", \"beams\": 128}";
    meta.extra_json = "{\"site\": \"campus\", \"tags\": [1, 2]}";
    EXPECT_TRUE(WriteSession(path, meta, scans, poses, times).ok());
  }
};

TEST(Session, WriteOpenLoadRoundTrip) {
  Fixture f;
  auto s = OpenSession(f.path);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_FALSE(s->single_map);
  EXPECT_EQ(s->num_scans(), 3u);
  EXPECT_EQ(s->meta.robot, "rover-7");
  EXPECT_EQ(s->meta.started_at, "2026-03-01T10:00:00Z");
  ASSERT_TRUE(s->meta.initial_guess.has_value());
  EXPECT_TRUE(s->meta.initial_guess->isApprox(*f.meta.initial_guess, 1e-12));
  // Compact JSON through nlohmann-json, key order kept.
  EXPECT_EQ(s->meta.sensor_json, "{\"model\":\"OS1-128\",\"beams\":128}");
  EXPECT_EQ(s->meta.extra_json, "{\"site\":\"campus\",\"tags\":[1,2]}");
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_TRUE(s->T_session_scan[i].isApprox(f.poses[i], 1e-12));
    auto c = LoadScan(*s, i);
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    ASSERT_EQ(c->size(), f.scans[i].size());
    EXPECT_EQ(c->points, f.scans[i].points);
    EXPECT_EQ(c->label, f.scans[i].label);
    EXPECT_EQ(c->instance, f.scans[i].instance);
    EXPECT_EQ(c->confidence, f.scans[i].confidence);
    ASSERT_TRUE(c->has_timestamp());
    EXPECT_DOUBLE_EQ(c->timestamp[0], f.times[i]);
    EXPECT_EQ(c->scan_index, std::vector<uint32_t>(c->size(), static_cast<uint32_t>(i)));
  }
}

TEST(Session, AccumulateTransformsAndFilters) {
  Fixture f;
  auto s = OpenSession(f.path);
  ASSERT_TRUE(s.ok());
  auto acc = AccumulateSession(*s);
  ASSERT_TRUE(acc.ok()) << acc.status().ToString();
  ASSERT_EQ(acc->size(), 200u + 201u + 202u);
  // Point 0 of scan 2 is at index 401, mapped by pose 2.
  const Eigen::Vector3f expect = (f.poses[2] * f.scans[2].points[0].cast<double>()).cast<float>();
  EXPECT_LT((acc->points[401] - expect).norm(), 1e-5f);
  EXPECT_EQ(acc->scan_index[401], 2u);
  AccumulateOptions o;
  o.min_range_m = 5.0f;
  o.max_range_m = 15.0f;
  auto filtered = AccumulateSession(*s, o);
  ASSERT_TRUE(filtered.ok());
  size_t expected = 0;
  for (const auto& sc : f.scans)
    for (const auto& p : sc.points) expected += p.norm() >= 5.0f && p.norm() <= 15.0f;
  EXPECT_EQ(filtered->size(), expected);
  o = {};
  o.voxel_size_m = 10.0f;
  auto vox = AccumulateSession(*s, o);
  ASSERT_TRUE(vox.ok());
  EXPECT_LT(vox->size(), acc->size());
  EXPECT_GT(vox->size(), 0u);
  auto sum = SummarizeSession(*s);
  ASSERT_TRUE(sum.ok());
  EXPECT_EQ(sum->total_points, acc->size());
  EXPECT_NEAR(sum->duration_s, 0.2, 1e-12);
  EXPECT_TRUE(sum->has_labels);
  EXPECT_EQ(sum->class_counts.at(10) + sum->class_counts.at(50), acc->size());
  EXPECT_TRUE(sum->bounds_session.contains(acc->Bounds().cast<double>()));
}

TEST(Session, CountMismatchesAndMissingFiles) {
  {
    Fixture f;
    WriteText(f.path + "/poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n");
    ExpectError(OpenSession(f.path).status(), {"poses.txt has 2 poses, scans/ has 3 scans"});
  }
  {
    Fixture f;
    std::filesystem::remove(f.path + "/poses.txt");
    ExpectError(OpenSession(f.path).status(), {"missing poses.txt"});
  }
  {
    Fixture f;
    WriteText(f.path + "/poses.txt",
              "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 3 0\n");
    ExpectError(OpenSession(f.path).status(), {"poses.txt:3"});
  }
  {
    Fixture f;
    WriteText(f.path + "/times.txt", "0\n0.1\n");
    ExpectError(OpenSession(f.path).status(), {"times.txt has 2 times, scans/ has 3"});
  }
  {
    Fixture f;
    std::vector<uint32_t> labels(1000, 10);
    ASSERT_TRUE(WriteLabelFile(f.path + "/labels/000001.label", labels).ok());
    auto s = OpenSession(f.path);
    ASSERT_TRUE(s.ok());
    ExpectError(LoadScan(*s, 1).status(),
                {"labels/000001.label has 1000 labels, scans/000001.bin has 201 points"});
    ExpectError(AccumulateSession(*s).status(), {"labels/000001.label"});
  }
  {
    Fixture f;
    WriteText(f.path + "/labels/000009.label", "");
    ExpectError(OpenSession(f.path).status(), {"labels/000009.label has no matching scan"});
  }
  {
    Fixture f;
    WriteText(f.path + "/session.json", "{\"robot\": \"x\", \"initial_guess\": {\"T_map_session\": [1,2]}}");
    ExpectError(OpenSession(f.path).status(), {"session.json", "initial_guess"});
    WriteText(f.path + "/session.json", "{\"robot\": \"x\",");
    ExpectError(OpenSession(f.path).status(), {"session.json", "byte"});
    std::filesystem::remove(f.path + "/session.json");
    ExpectError(OpenSession(f.path).status(), {"missing session.json"});
  }
  ExpectError(OpenSession("/nonexistent/session").status(), {"/nonexistent/session"});
}

TEST(Session, NonFiniteDroppedAfterLabelsAttached) {
  Fixture f;
  PointCloud bad = f.scans[0];
  bad.points[5].x() = std::numeric_limits<float>::quiet_NaN();
  ASSERT_TRUE(WriteKittiBin(f.path + "/scans/000000.bin", bad).ok());
  auto s = OpenSession(f.path);
  ASSERT_TRUE(s.ok());
  ReadReport rep;
  auto c = LoadScan(*s, 0, &rep);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_EQ(rep.dropped_non_finite, 1u);
  ASSERT_EQ(c->size(), 199u);
  EXPECT_EQ(c->label[5], f.scans[0].label[6]);  // labels stay aligned with their points
}

TEST(Session, SingleMapFileAndDirectoryWithMap) {
  TempDir dir;
  auto s = OpenSession(DataPath("real/ouster_os1_128/map.ply"));
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_TRUE(s->single_map);
  auto acc = AccumulateSession(*s);
  ASSERT_TRUE(acc.ok());
  EXPECT_EQ(acc->size(), 155000u);
  // A directory with session.json and map.pcd (labels in the map).
  PointCloud map = Scan(100, 9, true);
  std::filesystem::create_directories(dir.File("m"));
  ASSERT_TRUE(WritePcd(dir.File("m/map.pcd"), map).ok());
  SessionMeta meta;
  meta.robot = "survey";
  ASSERT_TRUE(WriteSessionJson(dir.File("m/session.json"), meta).ok());
  auto s2 = OpenSession(dir.File("m"));
  ASSERT_TRUE(s2.ok()) << s2.status().ToString();
  EXPECT_TRUE(s2->single_map);
  EXPECT_EQ(s2->meta.robot, "survey");
  auto m = AccumulateSession(*s2);
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m->label, map.label);
  WriteText(dir.File("x.txt"), "hello");
  ExpectError(OpenSession(dir.File("x.txt")).status(), {"x.txt", "not a session"});
}

}  // namespace
}  // namespace mapkeep::io
