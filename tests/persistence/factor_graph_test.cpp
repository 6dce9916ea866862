#include "core/persistence/factor_graph.h"

#include <cmath>
#include <cstdio>
#include <random>

#include <gtest/gtest.h>

namespace mapkeep::persistence {
namespace {

std::vector<double> RandomTable(std::mt19937& rng, size_t n) {
  std::uniform_real_distribution<double> u(0.01, 1.0);
  std::vector<double> t(n);
  for (double& x : t) x = u(rng);
  return t;
}

size_t TableSize(const FactorGraph& g, const std::vector<int>& vars) {
  size_t n = 1;
  for (int v : vars) n *= g.cardinality(v);
  return n;
}

// A random forest: factors over one existing variable and 1-2 new ones, plus unary factors.
FactorGraph RandomForest(std::mt19937& rng, int target_vars) {
  FactorGraph g;
  std::uniform_int_distribution<int> card(2, 3), extra(1, 2), coin(0, 3);
  while (g.num_variables() < target_vars) {
    const int root = g.AddVariable(card(rng));
    int comp_size = 1, comp_start = root;
    const int size = std::min(target_vars - root, 2 + coin(rng) * 2);
    while (comp_size < size) {
      std::uniform_int_distribution<int> pick(comp_start, g.num_variables() - 1);
      std::vector<int> vars{pick(rng)};
      const int add = std::min(extra(rng), size - comp_size);
      for (int k = 0; k < add; ++k) vars.push_back(g.AddVariable(card(rng)));
      comp_size += add;
      std::shuffle(vars.begin(), vars.end(), rng);
      EXPECT_TRUE(g.AddFactor(vars, RandomTable(rng, TableSize(g, vars))).ok());
    }
  }
  for (int v = 0; v < g.num_variables(); ++v)
    if (coin(rng) < 2) {
      EXPECT_TRUE(g.AddFactor({v}, RandomTable(rng, g.cardinality(v))).ok());
    }
  return g;
}

TEST(FactorGraph, ForestScheduleIsExactOnRandomTrees) {
  std::mt19937 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    const FactorGraph g = RandomForest(rng, 3 + trial % 10);
    ASSERT_TRUE(g.IsForest());
    auto r = RunMaxProduct(g);
    ASSERT_TRUE(r.ok());
    EXPECT_TRUE(r->exact);
    auto bf = BruteForceMpe(g);
    ASSERT_TRUE(bf.ok());
    EXPECT_EQ(r->assignment, *bf) << "trial " << trial;
    EXPECT_NEAR(r->log_value, g.LogValue(*bf), 1e-9);
  }
}

TEST(FactorGraph, ForestDecodingIsConsistentUnderTies) {
  // Two variables that must agree, no preference: every max-marginal is tied, yet the decoded
  // assignment must be one of the two optima (00 or 11), never 01.
  FactorGraph g;
  const int a = g.AddVariable(2), b = g.AddVariable(2);
  ASSERT_TRUE(g.AddFactor({a, b}, {1.0, 0.0, 0.0, 1.0}).ok());
  auto r = RunMaxProduct(g);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->assignment[a], r->assignment[b]);
  EXPECT_NEAR(r->beliefs[a][0], 0.5, 1e-12);
}

TEST(FactorGraph, LoopyAgreesWithBruteForceOnSmallLoopyGraphs) {
  std::mt19937 rng(9);
  int agree = 0, total = 0, cyclic = 0;
  for (int trial = 0; trial < 200; ++trial) {
    FactorGraph g;
    const int V = 6 + trial % 7;
    std::uniform_int_distribution<int> card(2, 3), pick(0, V - 1);
    for (int v = 0; v < V; ++v) g.AddVariable(card(rng));
    for (int v = 0; v < V; ++v) ASSERT_TRUE(g.AddFactor({v}, RandomTable(rng, g.cardinality(v))).ok());
    // A ring plus random chords: at least one cycle. Pairwise tables lean to agreement, like
    // the temporal-consistency factors eta.
    auto pairwise = [&](int a, int b) {
      auto t = RandomTable(rng, TableSize(g, {a, b}));
      for (int x = 0; x < std::min(g.cardinality(a), g.cardinality(b)); ++x) t[x * g.cardinality(b) + x] += 1.0;
      ASSERT_TRUE(g.AddFactor({a, b}, t).ok());
    };
    for (int v = 0; v < V; ++v) pairwise(v, (v + 1) % V);
    for (int k = 0; k < V / 3; ++k) {
      const int a = pick(rng), b = pick(rng);
      if (a != b) pairwise(a, b);
    }
    cyclic += !g.IsForest();
    auto r = RunMaxProduct(g);
    ASSERT_TRUE(r.ok());
    EXPECT_FALSE(r->exact);
    auto bf = BruteForceMpe(g);
    ASSERT_TRUE(bf.ok());
    EXPECT_LE(r->log_value, g.LogValue(*bf) + 1e-9);
    agree += std::abs(r->log_value - g.LogValue(*bf)) < 1e-9;
    ++total;
  }
  EXPECT_EQ(cyclic, total);
  const double rate = static_cast<double>(agree) / total;
  std::printf("loopy max-product + ICM: MPE agreement with brute force %d/%d = %.3f\n", agree, total, rate);
  RecordProperty("loopy_agreement", std::to_string(rate));
  EXPECT_GE(rate, 0.9);
}

TEST(FactorGraph, LoopyScheduleAlsoExactOnTrees) {
  // On a tree, max-product converges to exact max-marginals whatever the schedule.
  std::mt19937 rng(21);
  int agree = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const FactorGraph g = RandomForest(rng, 8);
    MaxProductParams p;
    p.force_loopy = true;
    p.refine_with_icm = false;
    auto r = RunMaxProduct(g, p);
    ASSERT_TRUE(r.ok());
    auto bf = BruteForceMpe(g);
    agree += std::abs(r->log_value - g.LogValue(*bf)) < 1e-9;
  }
  EXPECT_GE(agree, 48);
}

TEST(FactorGraph, RejectsMalformedFactors) {
  FactorGraph g;
  const int a = g.AddVariable(2), b = g.AddVariable(3);
  auto r1 = g.AddFactor({a, b}, {1, 2, 3});
  ASSERT_FALSE(r1.ok());
  EXPECT_NE(r1.status().message().find("need 6"), std::string::npos);
  auto r2 = g.AddFactor({a, a}, {1, 1, 1, 1});
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("repeated"), std::string::npos);
  auto r3 = g.AddFactor({a}, {1, -1});
  ASSERT_FALSE(r3.ok());
  EXPECT_NE(r3.status().message().find("negative"), std::string::npos);
  auto r4 = g.AddFactor({7}, {1, 1});
  ASSERT_FALSE(r4.ok());
  EXPECT_NE(r4.status().message().find("unknown variable 7"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::persistence
