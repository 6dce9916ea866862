#include "core/common/voxel_hash.h"

#include <map>
#include <cmath>
#include <random>
#include <tuple>

#include <gtest/gtest.h>

namespace mapkeep {
namespace {

TEST(VoxelMap, MatchesStdMapOnRandomKeys) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> d(-50, 50);
  VoxelMap vm;
  std::map<std::tuple<int, int, int>, uint32_t> ref;
  for (uint32_t i = 0; i < 20000; ++i) {
    VoxelKey k{d(rng), d(rng), d(rng)};
    const uint32_t stored = vm.Insert(k, i);
    auto [it, inserted] = ref.emplace(std::make_tuple(k.x, k.y, k.z), i);
    EXPECT_EQ(stored, it->second);
    (void)inserted;
  }
  EXPECT_EQ(vm.size(), ref.size());
  for (const auto& [t, v] : ref) EXPECT_EQ(vm.Find({std::get<0>(t), std::get<1>(t), std::get<2>(t)}), v);
  EXPECT_EQ(vm.Find({1000, 1000, 1000}), VoxelMap::kEmpty);
}

// The threaded fill finds every key at its index and nothing else, for any thread count (with
// 300 k keys in 128 ranges, some runs of occupied slots reach a range's end and are set aside).
TEST(VoxelMap, AssignIndicesFindsEveryKey) {
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> d(-2000, 2000);
  std::map<std::tuple<int, int, int>, uint32_t> ref;
  std::vector<VoxelKey> keys;
  while (keys.size() < 300000) {
    const VoxelKey k{d(rng), d(rng), d(rng) / 100};
    if (ref.emplace(std::make_tuple(k.x, k.y, k.z), static_cast<uint32_t>(keys.size())).second) keys.push_back(k);
  }
  for (int threads : {1, 2, 3, 8}) {
    VoxelMap vm;
    vm.Insert({1, 2, 3}, 99);  // dropped by the fill
    vm.AssignIndices(keys, threads);
    ASSERT_EQ(vm.size(), keys.size());
    for (uint32_t v = 0; v < keys.size(); ++v) ASSERT_EQ(vm.Find(keys[v]), v) << threads << " threads";
    size_t entries = 0;
    vm.ForEach([&](const VoxelKey&, uint32_t) { ++entries; });
    EXPECT_EQ(entries, keys.size());
    for (int i = 0; i < 1000; ++i) {
      const VoxelKey k{d(rng) + 5000, d(rng), d(rng)};
      EXPECT_EQ(vm.Find(k), VoxelMap::kEmpty);
    }
  }
}

TEST(VoxelGrouping, EveryPointInItsVoxelOnce) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-5.f, 5.f);
  std::vector<Eigen::Vector3f> pts(5000);
  for (auto& p : pts) p = Eigen::Vector3f(u(rng), u(rng), u(rng));
  const float vs = 0.7f;
  VoxelGrouping g = GroupByVoxel(pts, vs);
  ASSERT_EQ(g.offsets.back(), pts.size());
  std::vector<int> seen(pts.size(), 0);
  for (size_t v = 0; v < g.num_voxels(); ++v)
    for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) {
      const uint32_t i = g.order[k];
      ++seen[i];
      EXPECT_EQ(ToVoxelKey(pts[i], 1.0f / vs), g.keys[v]);
    }
  for (int s : seen) EXPECT_EQ(s, 1);
}

// Above 2^17 points the grouping runs on all cores: its result must be the one-thread
// definition exactly (voxels numbered by first point, each voxel's points in point order, the
// index finding every key), for fine and coarse voxels and for points in scan order (runs of
// points in one voxel) as well as scattered ones.
TEST(VoxelGrouping, LargeInputsGroupedInFirstPointOrder) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-40.f, 40.f), z(-2.f, 6.f);
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < 150000; ++i) pts.emplace_back(u(rng), u(rng), z(rng));
  for (int i = 0; i < 150000; ++i) pts.emplace_back(0.001f * i, 0.0005f * i, 1.0f);  // a line
  for (float vs : {0.05f, 0.3f, 3.0f}) {
    const float inv = 1.0f / vs;
    std::map<std::tuple<int, int, int>, uint32_t> id;
    std::vector<VoxelKey> keys;
    std::vector<std::vector<uint32_t>> members;
    for (uint32_t i = 0; i < pts.size(); ++i) {
      const VoxelKey k = ToVoxelKey(pts[i], inv);
      auto [it, fresh] = id.emplace(std::make_tuple(k.x, k.y, k.z), static_cast<uint32_t>(keys.size()));
      if (fresh) {
        keys.push_back(k);
        members.emplace_back();
      }
      members[it->second].push_back(i);
    }
    const VoxelGrouping g = GroupByVoxel(pts, vs);
    ASSERT_EQ(g.num_voxels(), keys.size()) << vs;
    ASSERT_EQ(g.offsets.size(), keys.size() + 1);
    ASSERT_EQ(g.order.size(), pts.size());
    for (size_t v = 0; v < keys.size(); ++v) {
      ASSERT_EQ(g.keys[v], keys[v]) << "voxel " << v << " at " << vs << " m";
      ASSERT_EQ(g.offsets[v + 1] - g.offsets[v], members[v].size());
      for (size_t k = 0; k < members[v].size(); ++k) ASSERT_EQ(g.order[g.offsets[v] + k], members[v][k]);
      ASSERT_EQ(g.index.Find(keys[v]), v);
    }
    EXPECT_EQ(g.index.size(), keys.size());
  }
}

TEST(VoxelDownsample, CentroidPerVoxel) {
  PointCloud c(4);
  c.points = {{0.1f, 0.1f, 0.1f}, {0.3f, 0.3f, 0.3f}, {1.5f, 0.1f, 0.1f}, {-0.5f, 0.2f, 0.2f}};
  PointCloud d = VoxelDownsample(c, 1.0f);
  ASSERT_EQ(d.size(), 3u);
  bool found = false;
  for (const auto& p : d.points)
    if ((p - Eigen::Vector3f(0.2f, 0.2f, 0.2f)).norm() < 1e-6f) found = true;
  EXPECT_TRUE(found);
}

// The threaded filter is the one-thread VoxelDownsample bit for bit (voxel order and centroid
// sums), for any thread count: GICP's stages and the evaluation's prepare step rely on it.
TEST(VoxelDownsamplePoints, BitIdenticalToVoxelDownsampleForAnyThreadCount) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-20.0f, 20.0f);
  std::normal_distribution<float> noise(0.0f, 0.02f);
  PointCloud c(0);
  // 300 k points (enough for 4 shards of >= 64 Ki): surface-like with many points per voxel.
  for (int i = 0; i < 300000; ++i) {
    const float x = u(rng), y = u(rng);
    c.points.emplace_back(x, y, 0.05f * x + noise(rng));
  }
  for (float voxel : {0.05f, 0.5f, 3.0f}) {
    const std::vector<Eigen::Vector3f> ref = VoxelDownsample(c, voxel).points;
    for (int threads : {1, 2, 3, 4}) {
      const std::vector<Eigen::Vector3f> got = VoxelDownsamplePoints(c.points, voxel, threads);
      ASSERT_EQ(got.size(), ref.size()) << "voxel " << voxel << " threads " << threads;
      EXPECT_TRUE(got == ref) << "voxel " << voxel << " threads " << threads;
    }
  }
  EXPECT_EQ(VoxelDownsamplePoints(c.points, 0.0f, 2), c.points);  // 0 = as given
}

// Partition edge cases (issue 22): empty, tiny (one partition), many points in few voxels
// (every partition's table reused), duplicates, negative coordinates near voxel borders.
TEST(VoxelDownsamplePoints, BitIdenticalOnEdgeCases) {
  std::mt19937 rng(12);
  std::uniform_real_distribution<float> u(-3.0f, 3.0f);
  EXPECT_TRUE(VoxelDownsamplePoints({}, 0.1f, 2).empty());
  std::vector<PointCloud> clouds(4, PointCloud(0));
  clouds[0].points = {Eigen::Vector3f(-0.0f, 0.0f, -1e-9f)};
  for (int i = 0; i < 50000; ++i) clouds[1].points.emplace_back(u(rng), u(rng), u(rng));
  for (int i = 0; i < 100000; ++i) clouds[2].points.push_back(clouds[1].points[i % 7]);  // 7 voxels
  for (int i = 0; i < 100000; ++i)  // on and around voxel borders of 0.1 m
    clouds[3].points.emplace_back(std::round(u(rng) * 10.0f) * 0.1f, -0.1f * (i % 3), u(rng));
  for (size_t c = 0; c < clouds.size(); ++c)
    for (float voxel : {0.01f, 0.1f, 1.0f}) {
      const std::vector<Eigen::Vector3f> ref = VoxelDownsample(clouds[c], voxel).points;
      for (int threads : {1, 2, 3}) {
        const std::vector<Eigen::Vector3f> got = VoxelDownsamplePoints(clouds[c].points, voxel, threads);
        ASSERT_EQ(got.size(), ref.size()) << "cloud " << c << " voxel " << voxel;
        EXPECT_TRUE(got == ref)
            << "cloud " << c << " voxel " << voxel << " threads " << threads;
      }
    }
}

}  // namespace
}  // namespace mapkeep
