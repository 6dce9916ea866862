// EvaluateMapQuality's fast path (issue 22: sharded downsampling, both KD-trees built once and
// concurrently over spatially ordered copies, MME on E's tree, AWD on the shared groupings)
// against a straightforward reference written as the metrics were first computed (core/common's
// VoxelDownsample, a KD-tree per map over the points as given, NearestDistances, MME point by
// point, the public AverageWassersteinDistance). Every figure must be identical, bit for bit,
// for any thread count: the fast path sums neighbours and per-point terms in point order.

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>

#include <gtest/gtest.h>

#include "core/common/kdtree.h"
#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/eval/metrics.h"

namespace mapkeep::eval {
namespace {

using Points = std::vector<Eigen::Vector3f>;

// A surface scene with voxels holding several points (so downsampling merges) and enough points
// (> 65536) that the downsampling runs sharded on 2+ threads.
Points Scene(size_t n, uint32_t seed, float noise_m) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::normal_distribution<float> g(0.f, noise_m);
  Points p(n);
  for (size_t i = 0; i < n; ++i) {
    const float a = u(rng) * 30.f, b = u(rng) * 30.f;
    if (i % 3 == 0) p[i] = {a, 10.f + g(rng), b * 0.3f};           // a wall
    else p[i] = {a, b, 0.2f * std::sin(0.3f * a) + g(rng)};         // ground
    if (i % 7 == 0 && i > 0) p[i] = p[i - 1] + Eigen::Vector3f(0.001f, 0.f, 0.f);  // same 1 cm voxel
  }
  return p;
}

// The reference: the straightforward computation of docs/metrics.md §1-2.
MapQualityResult Reference(const Points& map_in, const Points& gt_in, const MapQualityParams& p) {
  MapQualityResult r;
  PointCloud ce, cg;
  ce.points = map_in;
  cg.points = gt_in;
  Points E = p.downsample_voxel_m > 0 ? VoxelDownsample(ce, p.downsample_voxel_m).points : map_in;
  const Points G = p.downsample_voxel_m > 0 ? VoxelDownsample(cg, p.downsample_voxel_m).points : gt_in;
  r.map_points = E.size();
  r.gt_points = G.size();
  const Eigen::Isometry3f T = p.T_gt_map_guess.cast<float>();
  if (!p.T_gt_map_guess.isApprox(Eigen::Isometry3d::Identity()))
    for (auto& q : E) q = T * q;
  const KdTree3f tg(G), te(E);
  const std::vector<float> d_eg = NearestDistances(E, tg, 0.0f, 1);
  const std::vector<float> d_ge = NearestDistances(G, te, 0.0f, 1);
  double s_eg = 0, s_ge = 0;
  for (float d : d_eg) s_eg += d;
  for (float d : d_ge) s_ge += d;
  for (float d : d_eg) r.correspondences += d <= p.correspondence_max_m;
  r.mean_map_to_gt_m = s_eg / E.size();
  r.mean_gt_to_map_m = s_ge / G.size();
  r.chamfer_m = r.mean_map_to_gt_m + r.mean_gt_to_map_m;
  for (float tau : p.taus_m) {
    TauMetrics m;
    m.tau_m = tau;
    double sq_c = 0, sq = 0;
    size_t in_c = 0, in = 0, cov = 0;
    for (float d : d_eg) {
      if (d <= tau && d <= p.correspondence_max_m) sq_c += double(d) * d, ++in_c;
      if (d <= tau) sq += double(d) * d, ++in;
    }
    for (float d : d_ge) cov += d <= tau;
    m.ac_m = r.correspondences ? std::sqrt(sq_c / r.correspondences) : 0.0;
    m.com = double(in_c) / E.size();
    m.coverage = double(cov) / G.size();
    m.inliers = in;
    m.ghost_ratio = 1.0 - double(in) / E.size();
    m.rmse_m = in ? std::sqrt(sq / in) : 0.0;
    r.per_tau.push_back(m);
  }
  // MME: every stride-th point of E, in point order, its neighbours summed in point order.
  const size_t stride = (p.mme_max_points > 0 && E.size() > p.mme_max_points)
                            ? (E.size() + p.mme_max_points - 1) / p.mme_max_points
                            : 1;
  double mme_sum = 0;
  std::vector<std::pair<uint32_t, float>> nb;
  std::vector<uint32_t> idx;
  for (size_t i = 0; i < E.size(); i += stride) {
    nb.clear();
    te.Radius(E[i], p.mme_radius_m, nb);
    idx.clear();
    for (const auto& [j, d2] : nb)
      if (j != i) idx.push_back(j);
    std::sort(idx.begin(), idx.end());
    const size_t n = idx.size();
    if (n < size_t(std::max(p.mme_min_neighbors, 2))) continue;
    Eigen::Vector3d s = Eigen::Vector3d::Zero();
    for (uint32_t j : idx) s += E[j].cast<double>();
    const Eigen::Vector3d mu = s / double(n);
    Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
    for (uint32_t j : idx) {
      const Eigen::Vector3d d = E[j].cast<double>() - mu;
      c.noalias() += d * d.transpose();
    }
    c /= double(n - 1);
    const double det = c.determinant();
    if (!(det > 0.0)) continue;
    mme_sum += 0.5 * std::log(2.0 * std::numbers::pi * std::numbers::e * det);
    ++r.mme_points;
  }
  r.mme = r.mme_points ? mme_sum / r.mme_points : 0.0;
  r.awd = AverageWassersteinDistance(E, G, p.awd_voxel_m, p.awd_min_points, p.scs_window_voxels, 1);
  r.map_points_evaluated = E;
  r.map_to_gt_m = d_eg;
  return r;
}

void ExpectIdentical(const MapQualityResult& a, const MapQualityResult& b, const std::string& what) {
  SCOPED_TRACE(what);
  EXPECT_EQ(a.map_points, b.map_points);
  EXPECT_EQ(a.gt_points, b.gt_points);
  EXPECT_EQ(a.correspondences, b.correspondences);
  EXPECT_EQ(a.chamfer_m, b.chamfer_m);
  EXPECT_EQ(a.mean_map_to_gt_m, b.mean_map_to_gt_m);
  EXPECT_EQ(a.mean_gt_to_map_m, b.mean_gt_to_map_m);
  ASSERT_EQ(a.per_tau.size(), b.per_tau.size());
  for (size_t t = 0; t < a.per_tau.size(); ++t) {
    EXPECT_EQ(a.per_tau[t].ac_m, b.per_tau[t].ac_m) << "tau " << a.per_tau[t].tau_m;
    EXPECT_EQ(a.per_tau[t].com, b.per_tau[t].com);
    EXPECT_EQ(a.per_tau[t].coverage, b.per_tau[t].coverage);
    EXPECT_EQ(a.per_tau[t].ghost_ratio, b.per_tau[t].ghost_ratio);
    EXPECT_EQ(a.per_tau[t].rmse_m, b.per_tau[t].rmse_m);
    EXPECT_EQ(a.per_tau[t].inliers, b.per_tau[t].inliers);
  }
  EXPECT_EQ(a.mme, b.mme);
  EXPECT_EQ(a.mme_points, b.mme_points);
  EXPECT_EQ(a.awd.voxels, b.awd.voxels);
  EXPECT_EQ(a.awd.awd_m, b.awd.awd_m);
  EXPECT_EQ(a.awd.scs, b.awd.scs);
  EXPECT_EQ(a.awd.voxel_w_m, b.awd.voxel_w_m);
  EXPECT_EQ(a.map_points_evaluated, b.map_points_evaluated);
  EXPECT_EQ(a.map_to_gt_m, b.map_to_gt_m);
}

TEST(MapQualityFastPath, IdenticalToTheReferenceForAnyThreadCount) {
  const Points g = Scene(90000, 1, 0.0f);
  Points e = Scene(90000, 2, 0.02f);
  e.push_back({40.f, 40.f, 40.f});  // far from G: in E, not in C
  MapQualityParams p;
  p.register_to_gt = false;
  p.downsample_voxel_m = 0.01f;
  p.taus_m = {0.2f, 0.1f, 0.05f, 1.5f};  // 1.5 > correspondence_max: AC over C only
  p.T_gt_map_guess = MakeTransform(0.03, -0.02, 0.01, 0.002);
  p.mme_radius_m = 0.3f;  // this scene is sparser than a map: enough neighbours for MME
  p.mme_max_points = 20000;
  p.awd_voxel_m = 3.0f;
  p.awd_min_points = 50;
  p.keep_distances = true;
  const MapQualityResult ref = Reference(e, g, p);
  ASSERT_GT(ref.mme_points, 1000u);
  ASSERT_GT(ref.awd.voxels, 20u);
  ASSERT_LT(ref.map_points, e.size());  // downsampling merged points
  for (int threads : {1, 2, 3}) {
    p.num_threads = threads;
    auto r = EvaluateMapQuality(e, g, p);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ExpectIdentical(*r, ref, std::to_string(threads) + " threads");
  }
}

TEST(MapQualityFastPath, NoDownsamplingAndIdentityUseTheInputsAsGiven) {
  const Points g = Scene(5000, 3, 0.0f);
  const Points e = Scene(5000, 4, 0.01f);
  MapQualityParams p;
  p.register_to_gt = false;
  p.downsample_voxel_m = 0.0f;
  p.mme_radius_m = 0.5f;
  p.awd_min_points = 20;
  p.keep_distances = true;
  const MapQualityResult ref = Reference(e, g, p);
  for (int threads : {1, 2}) {
    p.num_threads = threads;
    auto r = EvaluateMapQuality(e, g, p);
    ASSERT_TRUE(r.ok());
    ExpectIdentical(*r, ref, std::to_string(threads) + " threads");
  }
}

TEST(MapQualityFastPath, DownsampleMatchesVoxelDownsampleOnManyDuplicates) {
  // Many points per voxel, voxels revisited out of order: the sharded downsampling keeps
  // VoxelDownsample's voxel order (first point) and its centroid sums (point order).
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> cell(0, 400);
  std::uniform_real_distribution<float> off(0.f, 0.0499f);
  Points pts(200000);
  for (auto& q : pts) q = {cell(rng) * 0.05f + off(rng), cell(rng) * 0.05f + off(rng), off(rng)};
  PointCloud c;
  c.points = pts;
  MapQualityParams p;
  p.register_to_gt = false;
  p.downsample_voxel_m = 0.05f;
  p.compute_mme = false;
  p.compute_awd = false;
  p.keep_distances = true;
  p.num_threads = 2;
  auto r = EvaluateMapQuality(pts, pts, p);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->map_points_evaluated, VoxelDownsample(c, 0.05f).points);
}

}  // namespace
}  // namespace mapkeep::eval
