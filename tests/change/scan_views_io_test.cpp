// ScanViews kept between sessions (core/change/scan_views_io.cpp): the binary form answers every
// Look as the views it came from, damage is refused, thinning keeps one view per spacing with
// the newer look replacing the older, and Within keeps the views that can see a region.
#include <random>

#include <gtest/gtest.h>

#include "core/change/observation.h"
#include "tests/change/synthetic_world.h"

namespace mapkeep::change {
namespace {

using testworld::Box;
using testworld::World;

struct Scene {
  PointCloud scan;
  std::vector<Eigen::Vector3f> origins;
  ScanViews views;
};

// A street with a wall and a shed, scanned from `origins` (map frame).
Scene Street(const std::vector<Eigen::Vector3f>& origins) {
  World w;
  w.ground_half_extent_m = 40;
  w.boxes = {{{10, -20, 0}, {11, 20, 6}, semantic::kBuilding, 0}, {{-8, 4, 0}, {-5, 7, 2.5f}, semantic::kBuilding, 1}};
  Scene s;
  s.origins = origins;
  s.scan = testworld::ScanAll(w, origins, testworld::Lidar{});
  s.views = BuildScanViews(s.scan.points, s.scan.scan_index, origins).value();
  return s;
}

// Probe points: on returns, in front of them, behind them, and at random in the scene.
std::vector<Eigen::Vector3f> Probes(const Scene& s) {
  std::vector<Eigen::Vector3f> q;
  for (size_t i = 0; i < s.scan.size(); i += 7) {
    const Eigen::Vector3f& p = s.scan.points[i];
    const Eigen::Vector3f o = s.origins[s.scan.scan_index[i]];
    q.push_back(p);
    q.push_back(o + 0.7f * (p - o));
    q.push_back(o + 1.2f * (p - o));
  }
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> xy(-40.0f, 40.0f), z(0.0f, 8.0f);
  for (int i = 0; i < 5000; ++i) q.emplace_back(xy(rng), xy(rng), z(rng));
  return q;
}

TEST(ScanViewsIoTest, SerializedViewsAnswerEveryLookAsTheOriginal) {
  const Scene s = Street({{0, 0, 1.8f}, {-6, 1, 1.8f}, {5, -2, 1.8f}});
  const std::vector<uint8_t> bytes = s.views.Serialize();
  auto back = ScanViews::Deserialize(bytes.data(), bytes.size());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ(back->num_scans(), 3u);
  EXPECT_EQ(back->Origins(), s.origins);
  // Ranges are kept to 1 cm: only a probe within 5 mm of a margin's edge may be answered
  // otherwise (a handful among tens of thousands).
  size_t through = 0, hit = 0, occluded = 0, differ = 0, looks = 0;
  const Eigen::Vector3f normals[2] = {Eigen::Vector3f::Zero(), Eigen::Vector3f(1, 0, 0)};
  for (const Eigen::Vector3f& p : Probes(s))
    for (const Eigen::Vector3f& n : normals) {
      const SightTally a = s.views.Look(p, n), b = back->Look(p, n);
      differ += a.through != b.through || a.hit != b.hit || a.occluded != b.occluded;
      ++looks;
      through += a.through, hit += a.hit, occluded += a.occluded;
    }
  EXPECT_LE(differ, looks / 2000) << differ << " of " << looks << " looks differ";
  // The probes exercise all three answers (and no-return sky: the wall is 6 m tall).
  EXPECT_GT(through, 1000u);
  EXPECT_GT(hit, 1000u);
  EXPECT_GT(occluded, 1000u);
  // Stored sparsely: well under the dense range images.
  EXPECT_LT(bytes.size(), s.views.memory_bytes() / 2);
  // An empty set round-trips too.
  const std::vector<uint8_t> none = ScanViews().Serialize();
  auto empty = ScanViews::Deserialize(none.data(), none.size());
  ASSERT_TRUE(empty.ok()) << empty.status().ToString();
  EXPECT_TRUE(empty->empty());
}

TEST(ScanViewsIoTest, DamagedBytesAreRefusedWithTheReason) {
  const Scene s = Street({{0, 0, 1.8f}});
  const std::vector<uint8_t> bytes = s.views.Serialize();
  auto fails_with = [](std::vector<uint8_t> b, const std::string& text) {
    auto r = ScanViews::Deserialize(b.data(), b.size());
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.status().message().find(text), std::string::npos) << r.status().ToString();
  };
  for (size_t at : {size_t{5}, bytes.size() / 2, bytes.size() - 9}) {
    std::vector<uint8_t> flipped = bytes;
    flipped[at] ^= 0x10;
    fails_with(flipped, "checksum");
  }
  fails_with(std::vector<uint8_t>(bytes.begin(), bytes.begin() + bytes.size() / 3), "checksum");
  fails_with(std::vector<uint8_t>(bytes.begin(), bytes.begin() + 10), "truncated");
  std::vector<uint8_t> magic = bytes;
  magic[0] = 'X';
  fails_with(magic, "magic");
}

TEST(ScanViewsIoTest, ThinningKeepsOneViewPerSpacingAndTheNewerLookReplacesTheOlder) {
  std::vector<Eigen::Vector3f> drive;
  for (int i = 0; i < 10; ++i) drive.emplace_back(-20.0f + i, 0.0f, 1.8f);  // one scan per metre
  ScanViews kept;
  ASSERT_TRUE(kept.AppendThinned(Street(drive).views, 4.0f).ok());
  // x = -20, -16, -12: each more than 4 m from the one before.
  ASSERT_EQ(kept.num_scans(), 3u);
  EXPECT_FLOAT_EQ(kept.Origins()[1].x(), -16.0f);
  EXPECT_FLOAT_EQ(kept.Origins()[2].x(), -12.0f);
  // A later session passes (-16, 3) and (10, -30): it replaces the view at -16 only (5 m from
  // the other two), and adds both of its own.
  const Scene later = Street({{-16.0f, 3.0f, 1.8f}, {10.0f, -30.0f, 1.8f}});
  ASSERT_TRUE(kept.AppendThinned(later.views, 4.0f).ok());
  std::vector<float> xs;
  for (const Eigen::Vector3f& o : kept.Origins()) xs.push_back(o.x());
  EXPECT_EQ(xs, (std::vector<float>{-20.0f, -12.0f, -16.0f, 10.0f}));
  EXPECT_FLOAT_EQ(kept.Origins()[2].y(), 3.0f);
  // Spacing 0 keeps every view.
  ScanViews all;
  ASSERT_TRUE(all.AppendThinned(Street(drive).views, 0.0f).ok());
  EXPECT_EQ(all.num_scans(), 10u);
  // Views of another pixel size cannot be joined.
  ScanViewParams coarse;
  coarse.pixel_deg = 1.0f;
  const Scene s = Street({{0, 0, 1.8f}});
  auto other = BuildScanViews(s.scan.points, s.scan.scan_index, s.origins, coarse);
  ASSERT_TRUE(other.ok());
  const Status st = kept.AppendThinned(std::move(*other), 4.0f);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("pixels"), std::string::npos) << st.ToString();
}

// A store joins a session's views to its attachment without decoding the stored ones: the same
// bytes as decoding, AppendThinned and serialising again.
TEST(ScanViewsIoTest, AppendSerializedEqualsDecodingJoiningAndSerialising) {
  std::vector<Eigen::Vector3f> first, second;
  for (int i = 0; i < 6; ++i) first.emplace_back(-20.0f + 4.5f * i, 0.0f, 1.8f);
  for (int i = 0; i < 5; ++i) second.emplace_back(-18.0f + 4.5f * i, 2.0f, 1.8f);
  const std::vector<uint8_t> base = Street(first).views.Serialize();
  auto joined = ScanViews::AppendSerialized(base.data(), base.size(), Street(second).views, 4.0f);
  ASSERT_TRUE(joined.ok()) << joined.status().ToString();
  auto decoded = ScanViews::Deserialize(base.data(), base.size());
  ASSERT_TRUE(decoded.ok());
  ASSERT_TRUE(decoded->AppendThinned(Street(second).views, 4.0f).ok());
  EXPECT_EQ(*joined, decoded->Serialize());
  auto back = ScanViews::Deserialize(joined->data(), joined->size());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_LT(back->num_scans(), first.size() + second.size()) << "some stored views were replaced";
  EXPECT_GE(back->num_scans(), second.size());
  // Nothing stored yet: the thinned session alone. Damaged base: refused, nothing joined.
  auto alone = ScanViews::AppendSerialized(nullptr, 0, Street(second).views, 4.0f);
  ASSERT_TRUE(alone.ok());
  EXPECT_EQ(ScanViews::Deserialize(alone->data(), alone->size())->num_scans(), second.size());
  std::vector<uint8_t> bad = base;
  bad[bad.size() / 2] ^= 1;
  EXPECT_FALSE(ScanViews::AppendSerialized(bad.data(), bad.size(), Street(second).views, 4.0f).ok());
}

TEST(ScanViewsIoTest, WithinKeepsTheViewsThatCanSeeTheRegion) {
  const Scene s = Street({{0, 0, 1.8f}, {300, 0, 1.8f}});
  // The longest return of the first scan is tens of metres: a box 30 m from it is within its
  // reach, one 200 m away is not; the second scan (300 m out) reaches neither.
  const Eigen::AlignedBox2d near_box(Eigen::Vector2d(25, -5), Eigen::Vector2d(35, 5));
  const Eigen::AlignedBox2d far_box(Eigen::Vector2d(150, -5), Eigen::Vector2d(160, 5));
  const ScanViews a = s.views.Within(near_box), b = s.views.Within(far_box);
  ASSERT_EQ(a.num_scans(), 1u);
  EXPECT_EQ(a.Origins()[0], s.origins[0]);
  EXPECT_EQ(b.num_scans(), 0u);
  // The selection answers as the whole set in its region.
  const Eigen::Vector3f p(10.0f, 1.0f, 2.0f);  // on the wall
  EXPECT_EQ(a.Look(p, Eigen::Vector3f(1, 0, 0)).hit, s.views.Look(p, Eigen::Vector3f(1, 0, 0)).hit);
  EXPECT_GT(a.Look(p, Eigen::Vector3f(1, 0, 0)).hit, 0);
  // Decoding only the region's views gives the same selection.
  const std::vector<uint8_t> bytes = s.views.Serialize();
  auto part = ScanViews::Deserialize(bytes.data(), bytes.size(), {}, &near_box);
  ASSERT_TRUE(part.ok()) << part.status().ToString();
  EXPECT_EQ(part->Origins(), a.Origins());
  EXPECT_EQ(ScanViews::Deserialize(bytes.data(), bytes.size(), {}, &far_box)->num_scans(), 0u);
}

}  // namespace
}  // namespace mapkeep::change
