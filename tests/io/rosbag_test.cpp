// rosbag2 sqlite3 (schema 1-4) and bag directories (client/bag_db3), and bag -> session
// conversion: poses interpolated at the cloud stamps (ground truth of the test drive), topic
// auto-detection and its errors, /tf frame pairs, /tf_static extrinsics, --every.

#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include "core/io/rosbag.h"

#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "client/bag_db3.h"
#include "core/io/mcap.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"
#include "tests/io/bag_writer.h"

namespace mapkeep::io::bag {
namespace {

namespace tb = mapkeep::testing::bag;
namespace fs = std::filesystem;

double MaxPoseError(const Isometry3d& a, const Isometry3d& b) {
  return (a.matrix() - b.matrix()).cwiseAbs().maxCoeff();
}

// The session written from `bag` matches the drive's truth: scans, points, poses, times.
void ExpectSessionMatchesTruth(const std::string& dir, const tb::Truth& truth, size_t every = 1) {
  auto s = OpenSession(dir);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  const size_t n = (truth.clouds.size() + every - 1) / every;
  ASSERT_EQ(s->num_scans(), n);
  ASSERT_EQ(s->scan_times_s.size(), n);
  for (size_t i = 0; i < n; ++i) {
    const size_t j = i * every;
    EXPECT_LT(MaxPoseError(s->T_session_scan[i], truth.T_odom_base[j]), 1e-6) << "scan " << i;
    EXPECT_NEAR(s->scan_times_s[i],
                static_cast<double>(truth.stamps_ns[j] - truth.stamps_ns[0]) * 1e-9, 1e-9);
    auto scan = LoadScan(*s, i);
    ASSERT_TRUE(scan.ok()) << scan.status().ToString();
    ASSERT_EQ(scan->size(), truth.clouds[j].size());
    for (size_t k = 0; k < scan->size(); ++k) {
      EXPECT_EQ(scan->points[k], truth.clouds[j][k].head<3>()) << i << " " << k;
      EXPECT_EQ(scan->intensity[k], truth.clouds[j][k][3]);
    }
  }
  EXPECT_EQ(s->meta.started_at, IsoUtc(truth.stamps_ns[0]));
}

TEST(Db3, EverySchemaVersionReads) {
  testing::TempDir tmp;
  tb::Truth truth;
  const auto msgs = tb::MakeDrive(3, 50, 1, &truth);
  for (int v = 1; v <= 4; ++v) {
    const std::string path = tmp.File("v" + std::to_string(v) + ".db3");
    tb::WriteDb3(path, msgs, v);
    int version = 0;
    auto b = mapkeep::cli::ReadDb3(path, &version);
    ASSERT_TRUE(b.ok()) << b.status().ToString();
    EXPECT_EQ(version, v);
    EXPECT_EQ(b->storage, "sqlite3");
    ASSERT_EQ(b->messages.size(), msgs.size());
    for (size_t i = 0; i < msgs.size(); ++i) {
      EXPECT_EQ(b->messages[i].data, msgs[i].data);
      EXPECT_EQ(b->topics[b->messages[i].topic].type, msgs[i].type);
    }
    // The same bytes from memory.
    const std::vector<uint8_t> bytes = *ReadFileBytes(path);
    auto m = mapkeep::cli::ParseDb3(bytes.data(), bytes.size(), "mem");
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_EQ(m->messages.size(), msgs.size());
  }
}

TEST(Db3, GarbageAndFlipsAreErrorsNotCrashes) {
  testing::TempDir tmp;
  const std::string path = tmp.File("b.db3");
  tb::WriteDb3(path, tb::MakeDrive(2, 20, 2, nullptr), 3);
  const std::vector<uint8_t> bytes = *ReadFileBytes(path);
  const std::string text = "not a database, just some text that is long enough to look like a file";
  auto g =
      mapkeep::cli::ParseDb3(reinterpret_cast<const uint8_t*>(text.data()), text.size(), "t.db3");
  ASSERT_FALSE(g.ok());
  EXPECT_NE(g.status().message().find("not an SQLite database"), std::string::npos)
      << g.status().message();
  // Truncations at page boundaries and inside the header, and flips across the file.
  for (size_t len : {size_t{0}, size_t{50}, size_t{100}, bytes.size() / 2, bytes.size() - 1}) {
    auto r = mapkeep::cli::ParseDb3(bytes.data(), len, "cut.db3");
    if (!r.ok()) {
      EXPECT_EQ(r.status().message().rfind("cut.db3", 0), 0u) << r.status().message();
    }
  }
  for (size_t at = 0; at < bytes.size(); at += 97) {
    auto bad = bytes;
    bad[at] ^= 0xFF;
    auto r = mapkeep::cli::ParseDb3(bad.data(), bad.size(), "flip.db3");
    if (!r.ok()) {
      EXPECT_FALSE(r.status().message().empty());
    }
  }
  // An SQLite file that is not a bag.
  const std::string other = tmp.File("other.db3");
  { std::ofstream(other) << ""; }
  auto e = mapkeep::cli::ReadDb3(other);
  ASSERT_FALSE(e.ok());
}

TEST(BagImport, McapAndDb3DirectoriesGiveTheTruth) {
  testing::TempDir tmp;
  tb::Truth truth;
  const auto msgs = tb::MakeDrive(6, 200, 3, &truth, /*point_extras=*/true);
  // A db3 bag directory with metadata.yaml, and one MCAP per compression.
  fs::create_directories(tmp.File("db3bag"));
  tb::WriteDb3(tmp.File("db3bag/db3bag_0.db3"), msgs, 4);
  tb::WriteMetadataYaml(tmp.File("db3bag"), "sqlite3", "db3bag_0.db3");
  std::vector<std::string> bags = {tmp.File("db3bag")};
  for (const char* comp : {"zstd", "lz4", ""}) {
    const std::string dir = tmp.File(std::string("mcap_") + (*comp ? comp : "none"));
    fs::create_directories(dir);
    tb::McapOptions o;
    o.compression = comp;
    const auto file = tb::WriteMcap(msgs, o);
    std::ofstream(dir + "/rec_0.mcap", std::ios::binary)
        .write(reinterpret_cast<const char*>(file.data()),
               static_cast<std::streamsize>(file.size()));
    tb::WriteMetadataYaml(dir, "mcap", "rec_0.mcap");
    bags.push_back(dir);
  }
  for (const auto& b : bags) {
    ASSERT_TRUE(mapkeep::cli::LooksLikeBag(b)) << b;
    auto bag = mapkeep::cli::OpenBag(b);
    ASSERT_TRUE(bag.ok()) << bag.status().ToString();
    const std::string out = b + "_session";
    ImportReport rep;
    ASSERT_TRUE(ImportToSession(*bag, {}, out, &rep).ok()) << b;
    EXPECT_EQ(rep.points_topic, "/points");
    EXPECT_EQ(rep.pose_topic, "/odom");
    EXPECT_TRUE(rep.has_ring);
    EXPECT_TRUE(rep.has_point_time);
    EXPECT_EQ(rep.scans_written, 6u);
    ExpectSessionMatchesTruth(out, truth);
    // Streamed from the files (what import-bag does): the same session.
    auto src = mapkeep::cli::OpenBagSource(b);
    ASSERT_TRUE(src.ok()) << src.status().ToString();
    const int pts = (*src)->FindTopic("/points");
    ASSERT_GE(pts, 0);
    EXPECT_EQ((*src)->topics()[static_cast<size_t>(pts)].message_count, 6u);
    ASSERT_TRUE(ImportToSession(**src, {}, out + "_streamed", nullptr).ok()) << b;
    ExpectSessionMatchesTruth(out + "_streamed", truth);
    // The per-point time and ring are kept in the scan files.
    const auto pcd = *ReadFileBytes(out + "/scans/000000.pcd");
    const std::string header(pcd.begin(), pcd.end());
    EXPECT_NE(header.find("FIELDS x y z intensity t ring"), std::string::npos);
  }
}

TEST(BagImport, EveryNthAndInterpolationWindow) {
  testing::TempDir tmp;
  tb::Truth truth;
  auto msgs = tb::MakeDrive(7, 30, 4, &truth);
  Bag bag;
  {
    const auto file = tb::WriteMcap(msgs);
    auto b = mcap::ParseMcap(file.data(), file.size(), "drive.mcap");
    ASSERT_TRUE(b.ok());
    bag = std::move(*b);
  }
  ImportParams p;
  p.every = 3;
  ASSERT_TRUE(ImportToSession(bag, p, tmp.File("every"), nullptr).ok());
  ExpectSessionMatchesTruth(tmp.File("every"), truth, 3);
  // Drop the odometry between 0.3 and 0.5 s: the cloud at 0.305 s has no pose within the window.
  std::vector<tb::Msg> gap;
  for (const auto& m : msgs) {
    const int64_t dt = m.log_time_ns - tb::kT0;
    if (m.topic == "/odom" && dt > 200000000 && dt < 500000000) continue;
    gap.push_back(m);
  }
  const auto file = tb::WriteMcap(gap);
  auto b = mcap::ParseMcap(file.data(), file.size(), "gap.mcap");
  ASSERT_TRUE(b.ok());
  auto st = ImportToSession(*b, {}, tmp.File("gap"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("no pose within the interpolation window"), std::string::npos)
      << st.message();
  EXPECT_NE(st.message().find("message 2"), std::string::npos) << st.message();
}

TEST(BagImport, TopicChoicesAndErrors) {
  testing::TempDir tmp;
  auto msgs = tb::MakeDrive(2, 10, 5, nullptr);
  auto parse = [](const std::vector<tb::Msg>& m) {
    const auto file = tb::WriteMcap(m);
    auto b = mcap::ParseMcap(file.data(), file.size(), "b.mcap");
    EXPECT_TRUE(b.ok());
    return std::move(*b);
  };
  // No PointCloud2 topic.
  std::vector<tb::Msg> odom_only;
  for (const auto& m : msgs)
    if (m.topic == "/odom") odom_only.push_back(m);
  auto st = ImportToSession(parse(odom_only), {}, tmp.File("a"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("no sensor_msgs/msg/PointCloud2 topic"), std::string::npos)
      << st.message();
  EXPECT_NE(st.message().find("/odom"), std::string::npos);
  // Two cloud topics: the error lists both; --points-topic picks one.
  auto two = msgs;
  for (const auto& m : msgs)
    if (m.topic == "/points") two.push_back({"/points_raw", m.type, m.log_time_ns, m.data});
  const Bag both = parse(two);
  st = ImportToSession(both, {}, tmp.File("b"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("--points-topic"), std::string::npos) << st.message();
  EXPECT_NE(st.message().find("/points_raw"), std::string::npos) << st.message();
  ImportParams p;
  p.points_topic = "/points_raw";
  EXPECT_TRUE(ImportToSession(both, p, tmp.File("c"), nullptr).ok());
  // No pose topic at all.
  std::vector<tb::Msg> clouds_only;
  for (const auto& m : msgs)
    if (m.topic == "/points") clouds_only.push_back(m);
  st = ImportToSession(parse(clouds_only), {}, tmp.File("d"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("no nav_msgs/msg/Odometry"), std::string::npos) << st.message();
  // An undecodable cloud: named by topic and index.
  auto broken = msgs;
  for (auto& m : broken)
    if (m.topic == "/points") {
      m.data.resize(m.data.size() / 2);
      break;
    }
  st = ImportToSession(parse(broken), {}, tmp.File("e"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("/points message 0"), std::string::npos) << st.message();
}

TEST(BagImport, TfFramePairAndStaticExtrinsic) {
  testing::TempDir tmp;
  tb::Truth truth;
  auto drive = tb::MakeDrive(4, 20, 6, &truth);
  // Replace /odom by /tf (odom -> base_link), add /tf_static base_link -> lidar, clouds in lidar.
  Eigen::Isometry3d T_base_lidar = Eigen::Isometry3d::Identity();
  T_base_lidar.translation() = Eigen::Vector3d(0.3, 0.0, 1.8);
  T_base_lidar.linear() = Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitY()).toRotationMatrix();
  std::vector<tb::Msg> msgs;
  msgs.push_back({"/tf_static", "tf2_msgs/msg/TFMessage", tb::kT0,
                  tb::TfMessage({{tb::kT0, "base_link", "lidar", T_base_lidar}})});
  size_t cloud = 0;
  for (const auto& m : drive) {
    if (m.topic == "/odom") {
      const Eigen::Isometry3d T =
          tb::DrivePose(static_cast<double>(m.log_time_ns - tb::kT0) * 1e-9);
      msgs.push_back({"/tf", "tf2_msgs/msg/TFMessage", m.log_time_ns,
                      tb::TfMessage({{m.log_time_ns, "odom", "base_link", T}})});
    } else {
      msgs.push_back(
          {"/points", m.type, m.log_time_ns,
           tb::SimpleCloud(truth.stamps_ns[cloud], "lidar", truth.clouds[cloud], false)});
      ++cloud;
    }
  }
  const auto file = tb::WriteMcap(msgs);
  auto b = mcap::ParseMcap(file.data(), file.size(), "tf.mcap");
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  // Without a frame pair the error offers /tf.
  auto st = ImportToSession(*b, {}, tmp.File("x"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("--frame-pair"), std::string::npos) << st.message();
  ImportParams p;
  p.frame_pair = "odom:base_link";
  ImportReport rep;
  ASSERT_TRUE(ImportToSession(*b, p, tmp.File("s"), &rep).ok());
  EXPECT_TRUE(rep.extrinsic_from_tf);
  EXPECT_EQ(rep.sensor_frame, "lidar");
  auto s = OpenSession(tmp.File("s"));
  ASSERT_TRUE(s.ok());
  ASSERT_EQ(s->num_scans(), 4u);
  for (size_t i = 0; i < 4; ++i)
    EXPECT_LT(MaxPoseError(s->T_session_scan[i], truth.T_odom_base[i] * T_base_lidar), 1e-6) << i;
  // The chain odom -> lidar directly (through the static edge) gives the same poses.
  p.frame_pair = "odom:lidar";
  ASSERT_TRUE(ImportToSession(*b, p, tmp.File("s2"), nullptr).ok());
  auto s2 = OpenSession(tmp.File("s2"));
  ASSERT_TRUE(s2.ok());
  for (size_t i = 0; i < 4; ++i)
    EXPECT_LT(MaxPoseError(s2->T_session_scan[i], s->T_session_scan[i]), 1e-9);
  p.frame_pair = "odom:nosuchframe";
  st = ImportToSession(*b, p, tmp.File("s3"), nullptr);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("nosuchframe"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::io::bag
