#include "core/common/kdtree.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include <gtest/gtest.h>

namespace mapkeep {
namespace {

std::vector<Eigen::Vector3f> RandomPoints(size_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-10.f, 10.f);
  std::vector<Eigen::Vector3f> p(n);
  for (auto& x : p) x = Eigen::Vector3f(u(rng), u(rng), u(rng));
  return p;
}

TEST(KdTree3f, NearestMatchesBruteForce) {
  const auto ref = RandomPoints(3000, 1);
  const auto qs = RandomPoints(500, 2);
  KdTree3f tree(ref);
  for (const auto& q : qs) {
    float best = 1e30f;
    uint32_t bi = 0;
    for (uint32_t i = 0; i < ref.size(); ++i) {
      const float d = (ref[i] - q).squaredNorm();
      if (d < best) best = d, bi = i;
    }
    uint32_t idx;
    float dsq;
    ASSERT_TRUE(tree.Nearest(q, &idx, &dsq));
    EXPECT_EQ(idx, bi);
    EXPECT_NEAR(dsq, best, 1e-4f);
  }
  const auto d = NearestDistances(qs, tree, 0.5f, 2);
  for (size_t i = 0; i < qs.size(); ++i) {
    uint32_t idx;
    float dsq;
    tree.Nearest(qs[i], &idx, &dsq);
    if (std::sqrt(dsq) <= 0.5f) EXPECT_NEAR(d[i], std::sqrt(dsq), 1e-5f);
    else EXPECT_TRUE(std::isinf(d[i]));
  }
}

TEST(KdTree3f, RadiusAndKnnMatchBruteForce) {
  const auto ref = RandomPoints(2000, 3);
  KdTree3f tree(ref);
  const Eigen::Vector3f q(0.5f, -1.f, 2.f);
  std::vector<std::pair<uint32_t, float>> found;
  tree.Radius(q, 2.0f, found);
  size_t expect = 0;
  for (const auto& p : ref) expect += (p - q).norm() < 2.0f;
  EXPECT_EQ(found.size(), expect);
  EXPECT_EQ(tree.AnyWithin(q, 2.0f), expect > 0);
  EXPECT_FALSE(tree.AnyWithin(Eigen::Vector3f(100, 100, 100), 1.0f));
  uint32_t idx[5];
  float dsq[5];
  ASSERT_EQ(tree.Knn(q, 5, idx, dsq), 5u);
  std::vector<float> all;
  for (const auto& p : ref) all.push_back((p - q).squaredNorm());
  std::sort(all.begin(), all.end());
  for (int k = 0; k < 5; ++k) EXPECT_NEAR(dsq[k], all[k], 1e-4f);
}

// Exact nearest distances (squared, bit for bit: the same float expression as nanoflann's L2)
// against brute force, on clouds that stress the tree: duplicates (shuffled), all points equal,
// grid-aligned values (ties at the cuts), a plane, a line, sizes around the leaf size; queries
// on (duplicated) points and outside the root box.
TEST(KdTree3f, NearestDistanceIsBruteForceBitForBit) {
  std::mt19937 rng(23);
  std::uniform_real_distribution<float> u(-10.f, 10.f);
  std::uniform_int_distribution<int> grid(-4, 4);
  std::vector<std::vector<Eigen::Vector3f>> clouds;
  {
    auto ref = RandomPoints(4000, 21);
    const auto first = ref;
    ref.insert(ref.end(), first.begin(), first.begin() + 1000);  // 1000 duplicates
    ref.insert(ref.end(), first.begin(), first.begin() + 300);   // 300 triplicates
    std::shuffle(ref.begin(), ref.end(), rng);
    clouds.push_back(ref);
  }
  clouds.push_back({Eigen::Vector3f(1, 2, 3)});
  clouds.push_back(std::vector<Eigen::Vector3f>(500, Eigen::Vector3f(0.5f, -0.5f, 2.f)));
  for (size_t n : {15u, 16u, 17u, 33u}) clouds.push_back(RandomPoints(n, static_cast<uint32_t>(n)));
  {
    std::vector<Eigen::Vector3f> g, plane, line;
    for (int i = 0; i < 2000; ++i) {
      g.emplace_back(grid(rng) * 0.25f, grid(rng) * 0.25f, grid(rng) * 0.25f);
      plane.emplace_back(u(rng), u(rng), 1.0f);
      line.emplace_back(u(rng), 0.0f, 0.0f);
    }
    clouds.push_back(g);
    clouds.push_back(plane);
    clouds.push_back(line);
  }
  auto qs = RandomPoints(1500, 22);
  for (size_t i = 0; i < 500; ++i) qs[i] *= 1.5f;  // some outside the root box
  for (size_t i = 0; i < 200; ++i) qs.emplace_back(grid(rng) * 0.25f, grid(rng) * 0.125f, 1.0f);  // on ties
  for (size_t c = 0; c < clouds.size(); ++c) {
    const auto& ref = clouds[c];
    auto cq = qs;
    for (size_t i = 0; i < std::min<size_t>(ref.size(), 200); ++i) cq.push_back(ref[i]);  // on points
    for (int leaf : {1, 16, 32}) {
      KdTree3f tree(ref, leaf);
      for (const auto& q : cq) {
        auto l2 = [&](const Eigen::Vector3f& p) {
          float d = 0.0f;
          for (int k = 0; k < 3; ++k) {
            const float diff = q[k] - p[k];
            d += diff * diff;
          }
          return d;
        };
        float best = std::numeric_limits<float>::max();
        for (const auto& p : ref) best = std::min(best, l2(p));
        uint32_t idx;
        float dsq;
        ASSERT_TRUE(tree.Nearest(q, &idx, &dsq));
        ASSERT_LT(idx, ref.size());
        ASSERT_EQ(dsq, best) << "cloud " << c << " leaf " << leaf;
        ASSERT_EQ(l2(ref[idx]), best) << "cloud " << c << " leaf " << leaf;
      }
    }
  }
}

// InBox returns exactly the points inside the box (bounds inclusive), duplicates and points on
// the box faces included; LeafRanges tile LeafOrder.
// NearestWithin answers as `Nearest(...) && d2 <= bound`: the same index (also among duplicate
// points and equal distances on a grid), the same distance, nothing beyond the bound, and a
// point at exactly the bound found.
TEST(KdTree3f, NearestWithinIsNearestUnderTheBound) {
  std::vector<Eigen::Vector3f> pts = RandomPoints(20000, 9);
  for (int i = 0; i < 2000; ++i) pts.push_back(pts[i * 7]);  // duplicates
  for (int x = 0; x < 20; ++x)
    for (int y = 0; y < 20; ++y) pts.emplace_back(20.0f + 0.5f * x, 0.5f * y, 0.0f);  // a grid: ties
  const KdTree3f tree(pts);
  std::vector<Eigen::Vector3f> queries = RandomPoints(5000, 10);
  for (int x = 0; x < 40; ++x) queries.emplace_back(20.25f + 0.25f * x, 0.25f * x, 0.0f);  // between grid points
  for (int i = 0; i < 500; ++i) queries.push_back(pts[i * 3] + Eigen::Vector3f(0.01f, 0.0f, 0.0f));
  for (float bound : {0.0f, 0.01f, 0.05f, 0.3f, 2.0f}) {
    const float bound_sq = bound * bound;
    size_t found = 0;
    for (const Eigen::Vector3f& q : queries) {
      uint32_t j = 0, k = 0;
      float d2 = 0, e2 = 0;
      ASSERT_TRUE(tree.Nearest(q, &j, &d2));
      const bool within = tree.NearestWithin(q, bound_sq, &k, &e2);
      ASSERT_EQ(within, d2 <= bound_sq) << "bound " << bound;
      if (!within) continue;
      ++found;
      EXPECT_EQ(k, j);
      EXPECT_EQ(e2, d2);
    }
    if (bound >= 0.05f) {
      EXPECT_GT(found, 500u) << "bound " << bound;  // the test saw hits
    }
  }
  // A point at exactly the bound is within it.
  uint32_t j = 0;
  float d2 = 0;
  ASSERT_TRUE(tree.Nearest(queries[0], &j, &d2));
  uint32_t k = 0;
  float e2 = 0;
  EXPECT_TRUE(tree.NearestWithin(queries[0], d2, &k, &e2));
  EXPECT_EQ(k, j);
  EXPECT_FALSE(tree.NearestWithin(queries[0], std::nextafter(d2, 0.0f), &k, &e2) && e2 == d2);
}

TEST(KdTree3f, InBoxAndLeafRangesMatchBruteForce) {
  std::mt19937 rng(51);
  std::uniform_int_distribution<int> grid(-20, 20);
  std::vector<Eigen::Vector3f> ref = RandomPoints(5000, 52);
  for (int i = 0; i < 5000; ++i) ref.emplace_back(grid(rng) * 0.5f, grid(rng) * 0.5f, grid(rng) * 0.5f);
  ref.insert(ref.end(), ref.begin(), ref.begin() + 1000);
  for (int leaf : {1, 16, 32}) {
    KdTree3f tree(ref, leaf);
    const auto ranges = tree.LeafRanges();
    ASSERT_FALSE(ranges.empty());
    EXPECT_EQ(ranges.front().first, 0u);
    EXPECT_EQ(ranges.back().second, ref.size());
    for (size_t l = 1; l < ranges.size(); ++l) EXPECT_EQ(ranges[l].first, ranges[l - 1].second);
    for (int t = 0; t < 200; ++t) {
      const Eigen::Vector3f a(grid(rng) * 0.5f, grid(rng) * 0.5f, grid(rng) * 0.5f);
      const Eigen::Vector3f b = a + Eigen::Vector3f(grid(rng) + 20, grid(rng) + 20, grid(rng) + 20) * 0.1f;
      std::vector<uint32_t> got;
      tree.InBox(a, b, got);
      std::sort(got.begin(), got.end());
      std::vector<uint32_t> want;
      for (uint32_t i = 0; i < ref.size(); ++i)
        if ((ref[i].array() >= a.array()).all() && (ref[i].array() <= b.array()).all()) want.push_back(i);
      ASSERT_EQ(got, want) << "leaf " << leaf << " box " << t;
    }
  }
  std::vector<Eigen::Vector3f> none;
  std::vector<uint32_t> out;
  EXPECT_EQ(KdTree3f(none).InBox(Eigen::Vector3f::Constant(-1), Eigen::Vector3f::Constant(1), out), 0u);
  EXPECT_TRUE(KdTree3f(none).LeafRanges().empty());
}

TEST(KdTree3f, EmptyTreeFindsNothing) {
  std::vector<Eigen::Vector3f> none;
  KdTree3f tree(none);
  uint32_t idx;
  float d;
  EXPECT_FALSE(tree.Nearest(Eigen::Vector3f::Zero(), &idx, &d));
  EXPECT_FALSE(tree.AnyWithin(Eigen::Vector3f::Zero(), 1.f));
}

}  // namespace
}  // namespace mapkeep
