#include "core/persistence/dbscan.h"

#include <map>
#include <random>
#include <set>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

namespace mapkeep::persistence {
namespace {

// Textbook O(n^2) DBSCAN: core points, BFS over core points, border points listed with every
// cluster they could join.
struct BruteForce {
  std::vector<uint8_t> core;
  std::vector<int> core_label;                 // -1 for non-core
  std::vector<std::set<int>> border_choices;   // clusters of core points within eps
};

BruteForce BruteForceDbscan(const std::vector<Eigen::Vector3f>& pts, float eps, int min_points) {
  const size_t n = pts.size();
  BruteForce bf;
  bf.core.assign(n, 0);
  bf.core_label.assign(n, -1);
  bf.border_choices.resize(n);
  auto near = [&](size_t i, size_t j) { return (pts[i] - pts[j]).squaredNorm() <= eps * eps; };
  for (size_t i = 0; i < n; ++i) {
    int c = 0;
    for (size_t j = 0; j < n; ++j) c += near(i, j);
    bf.core[i] = c >= min_points;
  }
  int next = 0;
  for (size_t i = 0; i < n; ++i) {
    if (!bf.core[i] || bf.core_label[i] >= 0) continue;
    std::vector<size_t> stack{i};
    bf.core_label[i] = next;
    while (!stack.empty()) {
      const size_t a = stack.back();
      stack.pop_back();
      for (size_t j = 0; j < n; ++j)
        if (bf.core[j] && bf.core_label[j] < 0 && near(a, j)) {
          bf.core_label[j] = next;
          stack.push_back(j);
        }
    }
    ++next;
  }
  for (size_t i = 0; i < n; ++i)
    if (!bf.core[i])
      for (size_t j = 0; j < n; ++j)
        if (bf.core[j] && near(i, j)) bf.border_choices[i].insert(bf.core_label[j]);
  return bf;
}

std::vector<Eigen::Vector3f> RandomBlobs(std::mt19937& rng, int blobs, int per_blob, int noise,
                                         float extent, float sigma) {
  std::uniform_real_distribution<float> u(0.0f, extent);
  std::normal_distribution<float> g(0.0f, sigma);
  std::vector<Eigen::Vector3f> pts;
  for (int b = 0; b < blobs; ++b) {
    const Eigen::Vector3f c(u(rng), u(rng), u(rng) * 0.2f);
    for (int k = 0; k < per_blob; ++k) pts.emplace_back(c + Eigen::Vector3f(g(rng), g(rng), g(rng)));
  }
  for (int k = 0; k < noise; ++k) pts.emplace_back(u(rng), u(rng), u(rng) * 0.2f);
  std::shuffle(pts.begin(), pts.end(), rng);
  return pts;
}

TEST(Dbscan, MatchesBruteForceUpToPermutation) {
  std::mt19937 rng(11);
  for (int trial = 0; trial < 12; ++trial) {
    const float eps = 0.3f + 0.1f * (trial % 4);
    const int min_points = 3 + trial % 5;
    const auto pts = RandomBlobs(rng, 6 + trial % 4, 40 + 10 * (trial % 3), 150, 12.0f, 0.35f);
    auto r = Dbscan(pts, {eps, min_points});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const BruteForce bf = BruteForceDbscan(pts, eps, min_points);
    // Core points identical; core partitions identical up to a bijection of labels.
    std::map<int, int> ours_to_bf, bf_to_ours;
    int bf_clusters = 0;
    for (size_t i = 0; i < pts.size(); ++i) {
      ASSERT_EQ(r->is_core[i], bf.core[i]) << "trial " << trial << " point " << i;
      if (!bf.core[i]) continue;
      bf_clusters = std::max(bf_clusters, bf.core_label[i] + 1);
      auto [a, ia] = ours_to_bf.emplace(r->labels[i], bf.core_label[i]);
      auto [b, ib] = bf_to_ours.emplace(bf.core_label[i], r->labels[i]);
      ASSERT_EQ(a->second, bf.core_label[i]) << "trial " << trial;
      ASSERT_EQ(b->second, r->labels[i]) << "trial " << trial;
    }
    EXPECT_EQ(r->num_clusters, bf_clusters);
    EXPECT_GT(r->num_clusters, 1) << "trial " << trial << " is degenerate";
    // Border points join one of the clusters they touch; noise exactly where brute force says.
    size_t noise = 0;
    for (size_t i = 0; i < pts.size(); ++i) {
      if (bf.core[i]) continue;
      if (bf.border_choices[i].empty()) {
        EXPECT_EQ(r->labels[i], -1);
        ++noise;
      } else {
        ASSERT_GE(r->labels[i], 0);
        EXPECT_TRUE(bf.border_choices[i].count(ours_to_bf.at(r->labels[i])));
      }
    }
    EXPECT_EQ(r->num_noise, noise);
  }
}

// Components are joined on sub-cells of eps / sqrt(3) and sub-cell pairs (dbscan.cpp step 2): chains
// in random directions whose steps lie just under and just over eps, dense clumps, far from the
// origin, must give the components of linking every pair.
TEST(Dbscan, ChainsAtTheEpsDistanceMatchBruteForceFarFromTheOrigin) {
  std::mt19937 rng(23);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  for (int trial = 0; trial < 6; ++trial) {
    const float eps = 0.25f + 0.15f * trial;
    const Eigen::Vector3f origin(850.0f + 37.0f * trial, -420.0f, 12.0f);
    std::vector<Eigen::Vector3f> pts;
    for (int chain = 0; chain < 8; ++chain) {
      const Eigen::Vector3f dir = Eigen::Vector3f(u(rng), u(rng), u(rng)).normalized();
      const Eigen::Vector3f start = origin + 6.0f * Eigen::Vector3f(u(rng), u(rng), 0.3f * u(rng));
      // Even chains step 0.995 eps (one component at min_points 2), odd ones 1.01 eps (noise
      // at min_points 2 unless another chain passes by); each has a twin 1.02-1.3 eps beside it
      // stepping 0.4 eps (core points apart from the chain's: two components).
      const float step = (chain % 2 == 0 ? 0.995f : 1.01f) * eps;
      const Eigen::Vector3f side = dir.unitOrthogonal() * (eps * (1.02f + 0.14f * (u(rng) + 1.0f)));
      for (int k = 0; k < 25; ++k) pts.push_back(start + dir * (step * k));
      for (int k = 0; k < 60; ++k) pts.push_back(start + side + dir * (0.4f * eps * k));
    }
    std::normal_distribution<float> g(0.0f, 0.2f * eps);
    for (int clump = 0; clump < 4; ++clump) {
      const Eigen::Vector3f c = origin + 6.0f * Eigen::Vector3f(u(rng), u(rng), 0.3f * u(rng));
      for (int k = 0; k < 200; ++k) pts.push_back(c + Eigen::Vector3f(g(rng), g(rng), g(rng)));
    }
    std::shuffle(pts.begin(), pts.end(), rng);
    for (int min_points : {2, 3, 12}) {
      auto r = Dbscan(pts, {eps, min_points});
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      const BruteForce bf = BruteForceDbscan(pts, eps, min_points);
      std::map<int, int> ours_to_bf, bf_to_ours;
      for (size_t i = 0; i < pts.size(); ++i) {
        ASSERT_EQ(r->is_core[i], bf.core[i]) << "trial " << trial << " point " << i;
        if (!bf.core[i]) continue;
        auto [a, ia] = ours_to_bf.emplace(r->labels[i], bf.core_label[i]);
        auto [b, ib] = bf_to_ours.emplace(bf.core_label[i], r->labels[i]);
        ASSERT_EQ(a->second, bf.core_label[i]) << "trial " << trial << " min_points " << min_points;
        ASSERT_EQ(b->second, r->labels[i]) << "trial " << trial << " min_points " << min_points;
      }
      EXPECT_EQ(static_cast<size_t>(r->num_clusters), bf_to_ours.size());
      if (min_points == 2) {
        EXPECT_GE(r->num_clusters, 4) << "the even chains are clusters of their own";
      }
    }
  }
}

TEST(Dbscan, NegativeCoordinatesAndCellBoundaries) {
  // Points straddling cell boundaries at negative coordinates: a chain spaced just under eps.
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < 20; ++i) pts.emplace_back(-5.0f + 0.49f * i, -0.001f, 0.0f);
  pts.emplace_back(100.0f, 100.0f, 100.0f);  // isolated
  auto r = Dbscan(pts, {0.5f, 2});
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->num_clusters, 1);
  for (int i = 0; i < 20; ++i) EXPECT_EQ(r->labels[i], 0);
  EXPECT_EQ(r->labels[20], -1);
  EXPECT_EQ(r->num_noise, 1u);
}

TEST(Dbscan, RejectsBadInput) {
  std::vector<Eigen::Vector3f> pts{{0, 0, 0}, {NAN, 0, 0}};
  auto r = Dbscan(pts, {0.5f, 2});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("point 1"), std::string::npos);
  auto r2 = Dbscan({}, {0.0f, 2});
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("eps_m"), std::string::npos);
  auto r3 = Dbscan({}, {0.5f, 0});
  ASSERT_FALSE(r3.ok());
  EXPECT_NE(r3.status().message().find("min_points"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::persistence
