// CDR decoding of PointCloud2 / Odometry / PoseStamped / TFMessage on hand-built bytes:
// alignment padding, empty sequences, unaligned point fields, organised clouds, every
// truncation and byte flips giving errors (never crashes).

#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include "core/io/cdr.h"

#include <gtest/gtest.h>

#include <cstring>

#include "tests/io/bag_writer.h"

namespace mapkeep::io::ros {
namespace {

namespace tb = mapkeep::testing::bag;

Eigen::Isometry3d Pose(double x, double y, double z, double yaw) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(x, y, z);
  return T;
}

TEST(Cdr, PoseStampedHandBuiltBytesWithPadding) {
  // Header: sec 7, nsec 5, frame "map" (len 4 incl. NUL) -> 4 + 4 + 4 + 4 = 16 bytes after the
  // encapsulation, so the first double is already 8-aligned; a 2-char frame ("ab", len 3) ends
  // at 15 and needs one pad byte. Built by hand here, not with the test writer.
  std::vector<uint8_t> b = {0x00, 0x01, 0x00, 0x00};
  auto put = [&](const void* p, size_t n) {
    const auto* c = static_cast<const uint8_t*>(p);
    b.insert(b.end(), c, c + n);
  };
  const int32_t sec = 7;
  const uint32_t nsec = 5, len = 3;
  put(&sec, 4);
  put(&nsec, 4);
  put(&len, 4);
  put("ab", 3);
  b.push_back(0xAA);  // alignment padding to 16 (value must be ignored)
  const double v[7] = {1.5, -2.0, 3.25, 0.0, 0.0, std::sin(0.25), std::cos(0.25)};
  put(v, sizeof(v));
  ASSERT_EQ(b.size(), 4u + 16u + 56u);
  auto r = DecodePoseStamped(b.data(), b.size(), "pose");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->stamp_ns, 7000000005);
  EXPECT_EQ(r->parent_frame, "ab");
  EXPECT_NEAR(r->T_parent_child.translation().x(), 1.5, 1e-12);
  EXPECT_NEAR(r->T_parent_child.translation().z(), 3.25, 1e-12);
  EXPECT_NEAR(Eigen::AngleAxisd(r->T_parent_child.linear()).angle(), 0.5, 1e-12);
  // The writer produces the same bytes (apart from the pad value).
  auto w = tb::PoseStamped(7000000005, "ab", Pose(1.5, -2.0, 3.25, 0.5));
  ASSERT_EQ(w.size(), b.size());
  b[19] = 0;
  for (size_t i = 0; i < 20; ++i) {
    EXPECT_EQ(w[i], b[i]) << i;
  }
}

TEST(Cdr, OdometryRoundTrip) {
  const auto T = Pose(10, 20, 1, 1.0);
  auto bytes = tb::Odometry(123456789012, "odom", "base_link", T);
  auto r = DecodeOdometry(bytes.data(), bytes.size(), "odom");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->stamp_ns, 123456789012);
  EXPECT_EQ(r->parent_frame, "odom");
  EXPECT_EQ(r->child_frame, "base_link");
  EXPECT_LT((r->T_parent_child.matrix() - T.matrix()).norm(), 1e-12);
}

TEST(Cdr, TfMessageEmptyAndSeveral) {
  auto empty = tb::TfMessage({});
  auto r0 = DecodeTfMessage(empty.data(), empty.size(), "tf");
  ASSERT_TRUE(r0.ok());
  EXPECT_TRUE(r0->empty());
  auto two = tb::TfMessage({{1, "odom", "base_link", Pose(1, 2, 3, 0.1)},
                            {2, "base_link", "lidar", Pose(0, 0, 1.8, 0)}});
  auto r = DecodeTfMessage(two.data(), two.size(), "tf");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 2u);
  EXPECT_EQ((*r)[1].child_frame, "lidar");
  EXPECT_NEAR((*r)[1].T_parent_child.translation().z(), 1.8, 1e-12);
  // A count larger than the bytes can hold is refused before allocating.
  auto bad = two;
  const uint32_t huge = 0x7FFFFFFF;
  std::memcpy(bad.data() + 4, &huge, 4);
  auto rb = DecodeTfMessage(bad.data(), bad.size(), "tf");
  ASSERT_FALSE(rb.ok());
  EXPECT_NE(rb.status().message().find("does not fit"), std::string::npos) << rb.status().message();
}

TEST(Cdr, PointCloudUnalignedFieldsAndDoubles) {
  // point_step 28: x float64 at 1, y float32 at 9, z float32 at 13, intensity uint16 at 17,
  // time float64 at 19 (seconds), ring uint8 at 27 -- nothing aligned.
  const std::vector<tb::PointField> fields = {{"x", 1, 8},     {"y", 9, 7},
                                              {"z", 13, 7},    {"intensity", 17, 4},
                                              {"time", 19, 8}, {"ring", 27, 2}};
  const uint32_t step = 28;
  std::vector<uint8_t> rec(3 * step, 0);
  for (int i = 0; i < 3; ++i) {
    uint8_t* p = rec.data() + i * step;
    const double x = 1.0 + i;
    const float y = -2.0f * static_cast<float>(i), z = 0.5f;
    const uint16_t in = static_cast<uint16_t>(100 + i);
    const double t = 0.001 * i;
    const uint8_t ring = static_cast<uint8_t>(7 + i);
    std::memcpy(p + 1, &x, 8);
    std::memcpy(p + 9, &y, 4);
    std::memcpy(p + 13, &z, 4);
    std::memcpy(p + 17, &in, 2);
    std::memcpy(p + 19, &t, 8);
    p[27] = ring;
  }
  auto bytes = tb::PointCloud2(5, "lidar", 1, 3, fields, step, rec);
  auto r = DecodePointCloud2(bytes.data(), bytes.size(), "cloud");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->cloud.size(), 3u);
  EXPECT_EQ(r->frame_id, "lidar");
  EXPECT_FLOAT_EQ(r->cloud.points[2].x(), 3.0f);
  EXPECT_FLOAT_EQ(r->cloud.points[2].y(), -4.0f);
  EXPECT_FLOAT_EQ(r->cloud.intensity[1], 101.0f);
  ASSERT_TRUE(r->cloud.has_timestamp());
  EXPECT_DOUBLE_EQ(r->cloud.timestamp[2], 0.002);
  ASSERT_EQ(r->ring.size(), 3u);
  EXPECT_EQ(r->ring[2], 9);
}

TEST(Cdr, OrganisedCloudWithRowPaddingAndHoles) {
  // 2 rows x 3 columns, 8 padding bytes per row, the middle of row 0 a NaN hole.
  const std::vector<tb::PointField> fields = {
      {"x", 0, 7}, {"y", 4, 7}, {"z", 8, 7}, {"t", 12, 6}, {"ring", 16, 4}};
  const uint32_t step = 18;
  std::vector<uint8_t> rec(6 * step, 0);
  for (int i = 0; i < 6; ++i) {
    float xyz[3] = {static_cast<float>(i), static_cast<float>(10 * i), 1.0f};
    if (i == 1) xyz[0] = std::nanf("");
    const uint32_t t_ns = 500u * static_cast<uint32_t>(i);
    const uint16_t ring = static_cast<uint16_t>(i / 3);
    std::memcpy(rec.data() + i * step, xyz, 12);
    std::memcpy(rec.data() + i * step + 12, &t_ns, 4);
    std::memcpy(rec.data() + i * step + 16, &ring, 2);
  }
  auto bytes = tb::PointCloud2(5, "os_lidar", 2, 3, fields, step, rec, /*row_padding=*/8);
  auto r = DecodePointCloud2(bytes.data(), bytes.size(), "cloud");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->height, 2u);
  EXPECT_EQ(r->dropped_non_finite, 1u);
  ASSERT_EQ(r->cloud.size(), 5u);
  EXPECT_FLOAT_EQ(r->cloud.points[1].x(), 2.0f);       // the hole is gone
  EXPECT_FLOAT_EQ(r->cloud.points[4].y(), 50.0f);      // row 1 read with row_step
  EXPECT_NEAR(r->cloud.timestamp[4], 2500e-9, 1e-15);  // uint32 ns -> s
  EXPECT_EQ(r->ring[1], 0);
  EXPECT_EQ(r->ring[2], 1);
  EXPECT_FALSE(r->cloud.has_intensity());
}

TEST(Cdr, EmptyCloudAndMissingXyz) {
  auto empty = tb::PointCloud2(1, "l", 1, 0, {{"x", 0, 7}, {"y", 4, 7}, {"z", 8, 7}}, 12, {});
  auto r = DecodePointCloud2(empty.data(), empty.size(), "c");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->cloud.size(), 0u);
  // Width 0 with a huge height and row_step 0 (found by fuzz_cdr: it looped over the rows).
  auto tall =
      tb::PointCloud2(1, "l", 4000000000u, 0, {{"x", 0, 7}, {"y", 4, 7}, {"z", 8, 7}}, 12, {});
  auto rt = DecodePointCloud2(tall.data(), tall.size(), "c");
  ASSERT_TRUE(rt.ok()) << rt.status().ToString();
  EXPECT_EQ(rt->cloud.size(), 0u);
  auto noz =
      tb::PointCloud2(1, "l", 1, 1, {{"x", 0, 7}, {"y", 4, 7}}, 8, std::vector<uint8_t>(8, 0));
  auto rz = DecodePointCloud2(noz.data(), noz.size(), "c");
  ASSERT_FALSE(rz.ok());
  EXPECT_NE(rz.status().message().find("no x, y and z"), std::string::npos)
      << rz.status().message();
  // A field past point_step.
  auto past = tb::PointCloud2(1, "l", 1, 1, {{"x", 0, 7}, {"y", 4, 7}, {"z", 10, 7}}, 12,
                              std::vector<uint8_t>(12, 0));
  auto rp = DecodePointCloud2(past.data(), past.size(), "c");
  ASSERT_FALSE(rp.ok());
  EXPECT_NE(rp.status().message().find("does not fit in point_step"), std::string::npos);
}

TEST(Cdr, Xcdr2AndBigEndianRefused) {
  auto b = tb::PoseStamped(1, "map", Eigen::Isometry3d::Identity());
  b[1] = 0x07;  // PLAIN_CDR2 LE
  auto r = DecodePoseStamped(b.data(), b.size(), "m");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kUnsupported);
  EXPECT_NE(r.status().message().find("XCDR2"), std::string::npos) << r.status().message();
  b[1] = 0x00;
  auto rb = DecodePoseStamped(b.data(), b.size(), "m");
  ASSERT_FALSE(rb.ok());
  EXPECT_NE(rb.status().message().find("big-endian"), std::string::npos);
}

TEST(Cdr, EveryTruncationIsAnErrorAndFlipsNeverCrash) {
  std::vector<Eigen::Vector4f> pts;
  for (int i = 0; i < 5; ++i) pts.emplace_back(static_cast<float>(i), 1.0f, 2.0f, 3.0f);
  const auto cloud = tb::SimpleCloud(1000, "lidar", pts, true);
  const auto odom = tb::Odometry(1000, "odom", "base", Pose(1, 2, 3, 0.3));
  const auto tf = tb::TfMessage({{1, "odom", "base", Pose(1, 2, 3, 0.3)}});
  for (size_t len = 0; len < cloud.size(); ++len) {
    auto r = DecodePointCloud2(cloud.data(), len, "cloud");
    // Every field up to the trailing is_dense byte is read, so every cut fails.
    EXPECT_FALSE(r.ok()) << "cloud cut at " << len;
    if (!r.ok()) {
      EXPECT_EQ(r.status().message().rfind("cloud", 0), 0u);
    }
  }
  for (size_t len = 0; len < odom.size(); ++len)
    EXPECT_FALSE(DecodeOdometry(odom.data(), len, "odom").ok()) << len;
  for (size_t len = 0; len < tf.size(); ++len)
    EXPECT_FALSE(DecodeTfMessage(tf.data(), len, "tf").ok()) << len;
  // Byte flips: decoding either fails with a message or yields a consistent cloud.
  for (size_t i = 0; i < cloud.size(); ++i) {
    auto bad = cloud;
    bad[i] ^= 0xFF;
    auto r = DecodePointCloud2(bad.data(), bad.size(), "cloud");
    if (r.ok()) {
      EXPECT_EQ(r->cloud.Validate(), "");
      EXPECT_TRUE(r->ring.empty() || r->ring.size() == r->cloud.size());
    } else {
      EXPECT_FALSE(r.status().message().empty());
    }
  }
  // A flip in the quaternion makes it non-unit: named.
  auto bad = odom;
  bad[bad.size() - 78 * 8 - 1] ^=
      0x01;  // top byte of qw (before 78 covariance/twist doubles): halves it
  auto r = DecodeOdometry(bad.data(), bad.size(), "odom");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("quaternion"), std::string::npos) << r.status().message();
}

}  // namespace
}  // namespace mapkeep::io::ros
