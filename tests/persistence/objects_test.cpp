// Label-free objects (core/persistence/objects.h): what looks movable by size and shape is found
// whole and alone; structure is not.
#include "core/persistence/objects.h"
#include "tests/common/test_support.h"

#include <cmath>
#include <random>
#include <set>

#include <gtest/gtest.h>

namespace mapkeep::persistence {
namespace {

using testing::AddBox;

struct Scene {
  std::vector<Eigen::Vector3f> pts;
  std::vector<int> tag;  // 0 ground/structure, 1.. objects
  void Add(int t, Eigen::Vector3f lo, Eigen::Vector3f hi, float step = 0.1f) {
    AddBox(pts, lo, hi, step);
    tag.resize(pts.size(), t);
  }
};

TEST(GeometricObjects, CarsFoundWholeAndApartStructureNot) {
  Scene s;
  // Ground: 60 m x 30 m with a gentle slope (5 cm per metre along x) and 2 cm noise.
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.0f, 0.02f);
  auto ground = [](float x) { return 0.05f * x; };
  for (float x = 0; x < 60; x += 0.2f)
    for (float y = 0; y < 30; y += 0.2f) {
      s.pts.emplace_back(x, y, ground(x) + noise(rng));
      s.tag.push_back(0);
    }
  auto on_ground = [&](float x0, float y0, float x1, float y1, float h0, float h1) {
    const float g = ground(0.5f * (x0 + x1));
    return std::make_pair(Eigen::Vector3f(x0, y0, g + h0), Eigen::Vector3f(x1, y1, g + h1));
  };
  // 1: a car alone. 2, 3: two cars parked side by side, 0.6 m apart. 4: a car under a tree.
  auto [a0, a1] = on_ground(5, 5, 9.5f, 6.8f, 0.3f, 1.5f);
  s.Add(1, a0, a1);
  auto [b0, b1] = on_ground(20, 5, 24.5f, 6.8f, 0.3f, 1.5f);
  s.Add(2, b0, b1);
  auto [c0, c1] = on_ground(20, 7.4f, 24.5f, 9.2f, 0.3f, 1.5f);
  s.Add(3, c0, c1);
  auto [d0, d1] = on_ground(35, 5, 39.5f, 6.8f, 0.3f, 1.5f);
  s.Add(4, d0, d1);
  // The tree: a 0.3 m trunk beside the car up to 3 m, a 5 m crown from 2.6 to 6 m over the car.
  auto [t0, t1] = on_ground(40.2f, 5.7f, 40.5f, 6.0f, 0.0f, 3.0f);
  s.Add(0, t0, t1);
  auto [k0, k1] = on_ground(35.0f, 3.5f, 40.5f, 8.5f, 2.6f, 6.0f);
  s.Add(0, k0, k1, 0.25f);
  // Structure: a 12 m building (8 m tall), a 20 m garden wall 1.2 m tall and 0.2 m thick.
  auto [h0, h1] = on_ground(45, 15, 57, 25, 0.0f, 8.0f);
  s.Add(0, h0, h1, 0.2f);
  auto [w0, w1] = on_ground(5, 20, 25, 20.2f, 0.0f, 1.2f);
  s.Add(0, w0, w1);

  const GeometricObjects g = FindGeometricObjects(s.pts, {});
  // Every object found by exactly one detected object, holding nearly all of its slice points.
  for (int t = 1; t <= 4; ++t) {
    std::set<size_t> holders;
    size_t n = 0, found = 0;
    for (size_t o = 0; o < g.objects.size(); ++o)
      for (uint32_t i : g.objects[o])
        if (s.tag[i] == t) holders.insert(o);
    for (size_t i = 0; i < s.pts.size(); ++i)
      if (s.tag[i] == t) {
        ++n;
        found += g.is_object[i];
      }
    EXPECT_EQ(holders.size(), 1u) << "car " << t << " is in " << holders.size() << " objects";
    EXPECT_GT(static_cast<double>(found) / n, 0.9) << "car " << t << ": " << found << " of " << n;
  }
  // No object holds structure (ground, trunk, crown, building, wall) beyond a few points.
  for (const auto& object : g.objects) {
    size_t structure = 0;
    for (uint32_t i : object) structure += s.tag[i] == 0;
    EXPECT_LT(static_cast<double>(structure) / object.size(), 0.05);
  }
  size_t structure_found = 0;
  for (size_t i = 0; i < s.pts.size(); ++i) structure_found += s.tag[i] == 0 && g.is_object[i];
  EXPECT_LT(structure_found, 200u);
  // The mask: with car 1's points masked out it is not found.
  std::vector<uint8_t> use(s.pts.size(), 1);
  for (size_t i = 0; i < s.pts.size(); ++i) use[i] = s.tag[i] != 1;
  const GeometricObjects h = FindGeometricObjects(s.pts, use);
  for (size_t i = 0; i < s.pts.size(); ++i) {
    if (s.tag[i] == 1) {
      ASSERT_FALSE(h.is_object[i]);
    }
  }
}

TEST(GeometricObjects, OversizedRowIsSplitAtItsGapsAndLongObjectsInPieces) {
  // Three cars nose to tail, 0.5 m apart, as one point set: three pieces at the gaps.
  std::vector<Eigen::Vector3f> pts;
  std::vector<int> car;
  for (int c = 0; c < 3; ++c) {
    const float x0 = c * 5.0f;
    AddBox(pts, {x0, 0, 0.3f}, {x0 + 4.5f, 1.8f, 1.5f}, 0.1f);
    car.resize(pts.size(), c);
  }
  std::vector<uint32_t> all(pts.size());
  for (size_t i = 0; i < all.size(); ++i) all[i] = static_cast<uint32_t>(i);
  const auto pieces = SplitOversized(pts, all, MaxObjectLength(10));
  ASSERT_EQ(pieces.size(), 3u);
  for (const auto& piece : pieces) {
    std::set<int> cars;
    for (uint32_t i : piece) cars.insert(car[i]);
    EXPECT_EQ(cars.size(), 1u);
  }
  // With gap cuts: the same, even when the set is short enough for one object of its class.
  const auto by_gaps = SplitOversized(pts, all, 100.0f, 0.4f);
  EXPECT_EQ(by_gaps.size(), 3u);
  // A 20 m object with no gap (a bus-sized smear) is cut into pieces no longer than 13 m.
  std::vector<Eigen::Vector3f> smear;
  AddBox(smear, {0, 0, 0.3f}, {20, 1.8f, 1.5f}, 0.1f);
  std::vector<uint32_t> idx(smear.size());
  for (size_t i = 0; i < idx.size(); ++i) idx[i] = static_cast<uint32_t>(i);
  const auto cut = SplitOversized(smear, idx, 13.0f);
  ASSERT_GE(cut.size(), 2u);
  size_t total = 0;
  for (const auto& piece : cut) {
    std::vector<Eigen::Vector3f> q;
    for (uint32_t i : piece) q.push_back(smear[i]);
    EXPECT_LE(ComputePrincipalFootprint(q).length(), 13.0f);
    total += piece.size();
  }
  EXPECT_EQ(total, smear.size());
  EXPECT_FLOAT_EQ(MaxObjectLength(10), 6.5f);
  EXPECT_FLOAT_EQ(MaxObjectLength(30), 1.5f);
  EXPECT_FLOAT_EQ(MaxObjectLength(18), 13.0f);
}

}  // namespace
}  // namespace mapkeep::persistence
