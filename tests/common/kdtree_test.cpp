#include "core/common/kdtree.h"

#include <algorithm>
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
