#include "core/eval/metrics.h"

#include <cmath>
#include <numbers>
#include <random>

#include <gtest/gtest.h>

#include "core/common/transform.h"

namespace mapkeep::eval {
namespace {

using Points = std::vector<Eigen::Vector3f>;

Points RandomPoints(size_t n, uint32_t seed, float lo = 0.f, float hi = 5.f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  Points p(n);
  for (auto& x : p) x = Eigen::Vector3f(u(rng), u(rng), u(rng));
  return p;
}

Points Grid(int nx, int ny, float spacing, float z = 0.f) {
  Points p;
  for (int i = 0; i < nx; ++i)
    for (int j = 0; j < ny; ++j) p.emplace_back(i * spacing, j * spacing, z);
  return p;
}

MapQualityParams PlainParams(std::vector<float> taus = {0.2f, 0.1f, 0.05f}) {
  MapQualityParams p;
  p.downsample_voxel_m = 0.0f;
  p.register_to_gt = false;
  p.compute_mme = false;
  p.compute_awd = false;
  p.taus_m = std::move(taus);
  return p;
}

float BruteNearest(const Eigen::Vector3f& q, const Points& ref) {
  float best = std::numeric_limits<float>::infinity();
  for (const auto& r : ref) best = std::min(best, (r - q).norm());
  return best;
}

// ------------------------------------------------------------------------ map quality --

TEST(MapQuality, IdenticalCloudsArePerfect) {
  const Points g = RandomPoints(2000, 1);
  auto r = EvaluateMapQuality(g, g, PlainParams());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_DOUBLE_EQ(r->chamfer_m, 0.0);
  for (const auto& t : r->per_tau) {
    EXPECT_DOUBLE_EQ(t.com, 1.0);
    EXPECT_DOUBLE_EQ(t.coverage, 1.0);
    EXPECT_DOUBLE_EQ(t.ac_m, 0.0);
    EXPECT_DOUBLE_EQ(t.ghost_ratio, 0.0);
    EXPECT_DOUBLE_EQ(t.rmse_m, 0.0);
  }
  EXPECT_EQ(r->correspondences, g.size());
}

TEST(MapQuality, ShiftedGridByFifteenCentimetres) {
  // Grid spacing 1 m: every point's nearest neighbour is its own shifted copy at 0.15 m.
  const Points g = Grid(20, 20, 1.0f);
  Points e = g;
  for (auto& p : e) p.x() += 0.15f;
  auto r = EvaluateMapQuality(e, g, PlainParams({0.2f, 0.1f}));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const auto& t2 = r->per_tau[0];
  const auto& t1 = r->per_tau[1];
  EXPECT_NEAR(t2.ac_m, 0.15, 1e-5);
  EXPECT_NEAR(t2.com, 1.0, 1e-12);
  EXPECT_NEAR(t2.coverage, 1.0, 1e-12);
  EXPECT_NEAR(t2.rmse_m, 0.15, 1e-5);
  EXPECT_NEAR(t1.com, 0.0, 1e-12);
  EXPECT_NEAR(t1.ac_m, 0.0, 1e-12);
  EXPECT_NEAR(t1.coverage, 0.0, 1e-12);
  EXPECT_NEAR(t1.ghost_ratio, 1.0, 1e-12);
  EXPECT_NEAR(r->chamfer_m, 0.30, 1e-5);
}

TEST(MapQuality, ThreePointCloudsComputedByHand) {
  // E = (0,0,0) (1,0,0) (5,0,0); G = (0,0,0.1) (1.3,0,0) (2,0,0).
  // nn(E->G) = 0.1, 0.3, 3.0 (3.0 > 1 m: not a correspondence); nn(G->E) = 0.1, 0.3, 1.0.
  const Points e = {{0, 0, 0}, {1, 0, 0}, {5, 0, 0}};
  const Points g = {{0, 0, 0.1f}, {1.3f, 0, 0}, {2, 0, 0}};
  auto r = EvaluateMapQuality(e, g, PlainParams({0.2f, 0.5f}));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->correspondences, 2u);
  EXPECT_NEAR(r->per_tau[0].ac_m, std::sqrt(0.01 / 2), 1e-6);  // 0.0707
  EXPECT_NEAR(r->per_tau[0].com, 1.0 / 3, 1e-9);
  EXPECT_NEAR(r->per_tau[1].ac_m, std::sqrt(0.10 / 2), 1e-6);  // 0.2236
  EXPECT_NEAR(r->per_tau[1].com, 2.0 / 3, 1e-9);
  EXPECT_NEAR(r->mean_map_to_gt_m, 3.4 / 3, 1e-6);
  EXPECT_NEAR(r->mean_gt_to_map_m, 1.4 / 3, 1e-6);
  EXPECT_NEAR(r->chamfer_m, 1.6, 1e-6);
  EXPECT_NEAR(r->per_tau[0].coverage, 1.0 / 3, 1e-9);
  EXPECT_NEAR(r->per_tau[1].coverage, 2.0 / 3, 1e-9);
  EXPECT_NEAR(r->per_tau[0].ghost_ratio, 2.0 / 3, 1e-9);
  EXPECT_NEAR(r->per_tau[0].rmse_m, 0.1, 1e-6);
  EXPECT_NEAR(r->per_tau[1].rmse_m, std::sqrt(0.10 / 2), 1e-6);
}

TEST(MapQuality, MatchesBruteForceOnRandomClouds) {
  const Points g = RandomPoints(1500, 3);
  Points e = RandomPoints(1200, 4);
  e.push_back({20, 20, 20});  // far outlier: in E, not in C
  MapQualityParams params = PlainParams({0.05f, 0.2f, 0.5f});
  params.correspondence_max_m = 0.3f;  // so tau 0.5 exercises the "only C" rule
  auto r = EvaluateMapQuality(e, g, params);
  ASSERT_TRUE(r.ok()) << r.status().ToString();

  std::vector<double> deg, dge;
  for (const auto& p : e) deg.push_back(BruteNearest(p, g));
  for (const auto& p : g) dge.push_back(BruteNearest(p, e));
  size_t c = 0;
  double sum_eg = 0, sum_ge = 0;
  for (double d : deg) c += d <= 0.3, sum_eg += d;
  for (double d : dge) sum_ge += d;
  EXPECT_EQ(r->correspondences, c);
  EXPECT_NEAR(r->chamfer_m, sum_eg / e.size() + sum_ge / g.size(), 1e-5);
  for (const auto& t : r->per_tau) {
    double sq = 0, sq_all = 0;
    size_t in_c = 0, in = 0, cov = 0;
    for (double d : deg) {
      if (d <= t.tau_m && d <= 0.3) sq += d * d, ++in_c;
      if (d <= t.tau_m) sq_all += d * d, ++in;
    }
    for (double d : dge) cov += d <= t.tau_m;
    EXPECT_NEAR(t.ac_m, std::sqrt(sq / c), 1e-6) << "tau " << t.tau_m;
    EXPECT_NEAR(t.com, double(in_c) / e.size(), 1e-9) << "tau " << t.tau_m;
    EXPECT_NEAR(t.coverage, double(cov) / g.size(), 1e-9) << "tau " << t.tau_m;
    EXPECT_NEAR(t.ghost_ratio, 1.0 - double(in) / e.size(), 1e-9) << "tau " << t.tau_m;
    EXPECT_NEAR(t.rmse_m, in ? std::sqrt(sq_all / in) : 0.0, 1e-6) << "tau " << t.tau_m;
  }
}

TEST(MapQuality, DownsamplingMergesDuplicates) {
  // Every point twice: after 0.01 m downsampling the metrics equal those of the single copy.
  const Points g = Grid(30, 30, 0.5f);
  Points e = g;
  for (auto& p : e) p.y() += 0.12f;
  Points e2 = e;
  e2.insert(e2.end(), e.begin(), e.end());
  MapQualityParams params = PlainParams();
  params.downsample_voxel_m = 0.01f;
  auto a = EvaluateMapQuality(e, g, params);
  auto b = EvaluateMapQuality(e2, g, params);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(b->map_points, e.size());
  EXPECT_NEAR(a->per_tau[0].ac_m, b->per_tau[0].ac_m, 1e-6);
  EXPECT_NEAR(a->chamfer_m, b->chamfer_m, 1e-6);
}

TEST(MapQuality, RejectsBadInputWithAMessage) {
  const Points g = RandomPoints(100, 5);
  auto r = EvaluateMapQuality(Points{}, g, PlainParams());
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("map (E) has no points"), std::string::npos);
  Points bad = g;
  bad[3].x() = std::numeric_limits<float>::quiet_NaN();
  r = EvaluateMapQuality(bad, g, PlainParams());
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("non-finite"), std::string::npos);
  r = EvaluateMapQuality(g, g, PlainParams({-1.0f}));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("tau"), std::string::npos);
}

// Three orthogonal planes: enough structure to pin down all six degrees of freedom.
Points Corner(size_t n_per_plane, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.f, 6.f);
  Points p;
  for (size_t i = 0; i < n_per_plane; ++i) {
    p.emplace_back(u(rng), u(rng), 0.f);
    p.emplace_back(u(rng), 0.f, u(rng) * 0.5f);
    p.emplace_back(0.f, u(rng), u(rng) * 0.5f);
    p.emplace_back(3.f + u(rng) * 0.1f, 3.f, u(rng) * 0.3f);  // a post
  }
  return p;
}

TEST(MapQuality, RegistrationRemovesAKnownMisalignment) {
  if (!RegistrationAvailable()) GTEST_SKIP() << "built without mapkeep_align (GICP)";
  const Points g = Corner(3000, 6);
  const Isometry3d T_map_gt = MakeTransform(0.25, -0.15, 0.1, 3.0 * std::numbers::pi / 180);
  Points e = Corner(3000, 7);  // a different sampling of the same surfaces
  for (auto& p : e) p = (T_map_gt.cast<float>() * p).eval();
  MapQualityParams params = PlainParams({0.05f});
  params.register_to_gt = true;
  auto r = EvaluateMapQuality(e, g, params);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE(r->registered);
  EXPECT_LT(TranslationError(r->T_gt_map, T_map_gt.inverse()), 0.03);
  EXPECT_LT(RotationErrorDeg(r->T_gt_map, T_map_gt.inverse()), 0.5);
  auto unregistered = EvaluateMapQuality(e, g, PlainParams({0.05f}));
  ASSERT_TRUE(unregistered.ok());
  EXPECT_GT(r->per_tau[0].com, unregistered->per_tau[0].com + 0.3);
}

// Above registration_max_points every k-th point goes to GICP: the known misalignment is still
// removed, and the registration reports the thinned counts.
TEST(MapQuality, RegistrationOnAThinnedCopyRemovesAKnownMisalignment) {
  if (!RegistrationAvailable()) GTEST_SKIP() << "built without mapkeep_align (GICP)";
  const Points g = Corner(6000, 16);  // 24 k points
  const Isometry3d T_map_gt = MakeTransform(0.25, -0.15, 0.1, 3.0 * std::numbers::pi / 180);
  Points e = Corner(6000, 17);
  for (auto& p : e) p = (T_map_gt.cast<float>() * p).eval();
  MapQualityParams params = PlainParams({0.05f});
  params.register_to_gt = true;
  params.registration_max_points = 5000;  // every 5th point
  auto r = EvaluateMapQuality(e, g, params);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->registration_map_points, 4800u);
  EXPECT_EQ(r->registration_gt_points, 4800u);
  EXPECT_LT(TranslationError(r->T_gt_map, T_map_gt.inverse()), 0.03);
  EXPECT_LT(RotationErrorDeg(r->T_gt_map, T_map_gt.inverse()), 0.5);
  EXPECT_EQ(r->map_points, e.size());  // the metrics still count every point
}

// -------------------------------------------------------------------------------- MME --

TEST(MeanMapEntropy, MatchesBruteForce) {
  const Points p = RandomPoints(1500, 8, 0.f, 0.5f);  // dense: ~20 neighbours in 0.1 m
  size_t used = 0;
  const double mme = MeanMapEntropy(p, 0.1f, 10, &used);
  double sum = 0;
  size_t n_used = 0;
  for (size_t i = 0; i < p.size(); ++i) {
    std::vector<Eigen::Vector3d> nb;
    for (size_t j = 0; j < p.size(); ++j)
      if (j != i && (p[j] - p[i]).norm() <= 0.1f) nb.push_back(p[j].cast<double>());
    if (nb.size() < 10) continue;
    Eigen::Vector3d mu = Eigen::Vector3d::Zero();
    for (const auto& q : nb) mu += q;
    mu /= nb.size();
    Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
    for (const auto& q : nb) c += (q - mu) * (q - mu).transpose();
    c /= double(nb.size() - 1);
    sum += 0.5 * std::log(2 * std::numbers::pi * std::numbers::e * c.determinant());
    ++n_used;
  }
  ASSERT_GT(n_used, 100u);
  EXPECT_EQ(used, n_used);
  EXPECT_NEAR(mme, sum / n_used, 1e-6);
}

// MME finds each point's neighbours by one box query per KD-tree leaf (issue 22): bit for bit
// the brute-force MME with nanoflann's neighbour test (float sum of squared differences <
// radius^2, the point itself excluded, duplicates included) and input-order sums, on a dense
// cloud, a clustered one with duplicates, one 5 km from the origin (coarser floats), with a
// query stride and on 1 to 3 threads.
TEST(MeanMapEntropy, BitIdenticalToBruteForceNeighbourSets) {
  auto reference = [](const Points& p, float radius, int min_nb, size_t stride, size_t* used) {
    const float r2 = radius * radius;
    double sum = 0.0;
    *used = 0;
    for (size_t i = 0; i < p.size(); i += stride) {
      std::vector<size_t> nb;
      for (size_t k = 0; k < p.size(); ++k) {
        if (k == i) continue;
        float d2 = 0.0f;
        for (int a = 0; a < 3; ++a) {
          const float diff = p[i][a] - p[k][a];
          d2 += diff * diff;
        }
        if (d2 < r2) nb.push_back(k);
      }
      if (nb.size() < static_cast<size_t>(std::max(min_nb, 2))) continue;
      Eigen::Vector3d s = Eigen::Vector3d::Zero();
      for (size_t k : nb) s += p[k].cast<double>();
      const Eigen::Vector3d mu = s / static_cast<double>(nb.size());
      Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
      for (size_t k : nb) {
        const Eigen::Vector3d d = p[k].cast<double>() - mu;
        c.noalias() += d * d.transpose();
      }
      c /= static_cast<double>(nb.size() - 1);
      const double det = c.determinant();
      if (!(det > 0.0)) continue;
      sum += 0.5 * std::log(2.0 * std::numbers::pi * std::numbers::e * det);
      ++*used;
    }
    return *used ? sum / static_cast<double>(*used) : 0.0;
  };
  std::vector<Points> clouds;
  clouds.push_back(RandomPoints(3000, 41, 0.f, 0.5f));
  {
    Points c = RandomPoints(1500, 42, 0.f, 1.0f);
    for (int i = 0; i < 1500; ++i) c.push_back(c[static_cast<size_t>(i * 7) % 1500]);  // duplicates
    for (int i = 0; i < 500; ++i) c.push_back(c[static_cast<size_t>(i)] + Eigen::Vector3f(0.0999f, 0.f, 0.f));
    clouds.push_back(c);
  }
  {
    Points c = RandomPoints(3000, 43, 0.f, 0.6f);
    for (auto& q : c) q += Eigen::Vector3f(5000.f, -5000.f, 100.f);
    clouds.push_back(c);
  }
  for (size_t c = 0; c < clouds.size(); ++c)
    for (size_t max_points : {size_t{0}, size_t{700}}) {
      const size_t n = clouds[c].size();
      const size_t stride = (max_points > 0 && n > max_points) ? (n + max_points - 1) / max_points : 1;
      size_t used_ref = 0;
      const double want = reference(clouds[c], 0.1f, 10, stride, &used_ref);
      ASSERT_GT(used_ref, 10u) << "cloud " << c;
      for (int threads : {1, 2, 3}) {
        size_t used = 0;
        const double got = MeanMapEntropy(clouds[c], 0.1f, 10, &used, max_points, threads);
        EXPECT_EQ(used, used_ref) << "cloud " << c << " max_points " << max_points;
        EXPECT_EQ(got, want) << "cloud " << c << " max_points " << max_points << " threads " << threads;
      }
    }
}

TEST(MeanMapEntropy, CrisperMapHasLowerEntropyAndFlatOneIsSkipped) {
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.f, 2.f);
  std::normal_distribution<float> thin(0.f, 0.005f), thick(0.f, 0.03f);
  Points crisp, blurry, flat;
  for (int i = 0; i < 20000; ++i) {
    const float x = u(rng), y = u(rng);
    crisp.emplace_back(x, y, thin(rng));
    blurry.emplace_back(x, y, thick(rng));
    flat.emplace_back(x, y, 0.f);
  }
  size_t used_flat = 1;
  EXPECT_LT(MeanMapEntropy(crisp), MeanMapEntropy(blurry));
  EXPECT_EQ(MeanMapEntropy(flat, 0.1f, 10, &used_flat), 0.0);
  EXPECT_EQ(used_flat, 0u);  // det = 0 on a perfect plane: skipped, not -inf
}

// -------------------------------------------------------------------------- AWD / SCS --

TEST(GaussianW2, KnownClosedForms) {
  const Eigen::Vector3d a(1, 2, 3), b(1.3, 2.4, 3);
  const Eigen::Matrix3d S = Eigen::Vector3d(0.2, 0.5, 0.1).asDiagonal();
  EXPECT_NEAR(GaussianW2(a, S, b, S), 0.5, 1e-9);  // equal covariances: |mu_a - mu_b|
  // Diagonal (commuting) covariances: W^2 = |dmu|^2 + sum (sqrt(a_i) - sqrt(b_i))^2.
  const Eigen::Vector3d da(0.04, 0.09, 0.25), db(0.01, 0.16, 0.25);
  const double expect = std::sqrt(0.25 + 0.01 + 0.01 + 0.0);
  EXPECT_NEAR(GaussianW2(a, da.asDiagonal(), b, db.asDiagonal()), expect, 1e-9);
  // Symmetric in its arguments for general (non-commuting) SPD matrices.
  std::mt19937 rng(10);
  std::normal_distribution<double> n01;
  for (int k = 0; k < 20; ++k) {
    Eigen::Matrix3d A, B;
    for (int i = 0; i < 9; ++i) A(i / 3, i % 3) = n01(rng), B(i / 3, i % 3) = n01(rng);
    const Eigen::Matrix3d SA = A * A.transpose() + 0.01 * Eigen::Matrix3d::Identity();
    const Eigen::Matrix3d SB = B * B.transpose() + 0.01 * Eigen::Matrix3d::Identity();
    EXPECT_NEAR(GaussianW2(a, SA, b, SB), GaussianW2(b, SB, a, SA), 1e-6);
    EXPECT_NEAR(GaussianW2(a, SA, a, SA), 0.0, 1e-6);
  }
}

TEST(AverageWassersteinDistance, TwoGaussiansGiveTheirW2) {
  // One big voxel (100 m) around mean (50,50,50): E ~ N(mu_e, S_e), G ~ N(mu_g, S_g).
  std::mt19937 rng(11);
  std::normal_distribution<float> n01;
  const Eigen::Vector3d mu_e(50.2, 50, 50), mu_g(50, 50.1, 50);
  const Eigen::Vector3d sd_e(0.5, 0.3, 0.1), sd_g(0.3, 0.3, 0.2);
  Points e, g;
  for (int i = 0; i < 60000; ++i) {
    e.emplace_back((mu_e + sd_e.cwiseProduct(Eigen::Vector3d(n01(rng), n01(rng), n01(rng)))).cast<float>());
    g.emplace_back((mu_g + sd_g.cwiseProduct(Eigen::Vector3d(n01(rng), n01(rng), n01(rng)))).cast<float>());
  }
  const double truth = std::sqrt(0.04 + 0.01 + (sd_e - sd_g).squaredNorm());
  const AwdResult r = AverageWassersteinDistance(e, g, 100.0f, 100, 5);
  ASSERT_EQ(r.voxels, 1u);
  EXPECT_NEAR(r.awd_m, truth, 0.01);
  EXPECT_NEAR(r.scs, 0.0, 1e-12);  // a single voxel: no spread
}

TEST(AverageWassersteinDistance, ConstantOffsetGivesThatOffsetAndZeroScs) {
  // 4x4x4 voxels of 3 m, 300 points in each, kept 0.5 m away from the faces so that a 5 cm
  // offset moves no point into another voxel: then W = 0.05 m in every voxel and SCS = 0.
  std::mt19937 rng(12);
  std::uniform_real_distribution<float> u(0.5f, 2.5f);
  Points g;
  for (int x = 0; x < 4; ++x)
    for (int y = 0; y < 4; ++y)
      for (int z = 0; z < 4; ++z)
        for (int i = 0; i < 300; ++i) g.emplace_back(3.f * x + u(rng), 3.f * y + u(rng), 3.f * z + u(rng));
  Points e = g;
  for (auto& p : e) p += Eigen::Vector3f(0.03f, 0.04f, 0.f);
  const AwdResult r = AverageWassersteinDistance(e, g, 3.0f, 100, 5);
  ASSERT_EQ(r.voxels, 64u);
  EXPECT_NEAR(r.awd_m, 0.05, 1e-4);
  for (double w : r.voxel_w_m) EXPECT_NEAR(w, 0.05, 1e-4);
  EXPECT_LT(r.scs, 1e-3);
  // One voxel off by 0.5 m instead: SCS becomes clearly positive.
  for (auto& p : e)
    if (p.x() < 3.f && p.y() < 3.f && p.z() < 3.f) p.z() += 0.45f;
  const AwdResult spread = AverageWassersteinDistance(e, g, 3.0f, 100, 5);
  EXPECT_GT(spread.scs, 0.1);
  // Identical maps: W = 0 in every voxel.
  const AwdResult same = AverageWassersteinDistance(g, g, 3.0f, 100, 5);
  EXPECT_NEAR(same.awd_m, 0.0, 1e-4);
}

TEST(AverageWassersteinDistance, VoxelsWithFewPointsAreIgnored) {
  const Points g = RandomPoints(50, 13, 0.f, 2.f);
  const AwdResult r = AverageWassersteinDistance(g, g, 3.0f, 100, 5);
  EXPECT_EQ(r.voxels, 0u);
  EXPECT_EQ(r.awd_m, 0.0);
}

// ----------------------------------------------------------------------------- states --

TEST(States, HandMadeExample) {
  // 4 static (3 kept), 2 quasi-static (1 removed), 4 dynamic (3 removed), 1 unknown byte.
  Points in;
  std::vector<uint8_t> st;
  auto add = [&](float x, uint8_t s) { in.emplace_back(x, 0, 0), st.push_back(s); };
  for (int i = 0; i < 4; ++i) add(float(i), 0);
  add(10, 1), add(11, 1);
  for (int i = 0; i < 4; ++i) add(20.f + i, 2);
  add(30, 7);
  const Points out = {{0.05f, 0, 0}, {1, 0.05f, 0}, {2, 0, 0}, {3.5f, 0, 0},  // static 3 kept
                      {10, 0, 0.08f},                                         // quasi kept
                      {20, 0, 0}};                                            // dynamic kept
  auto r = EvaluateStates(in, st, out);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->static_total, 4u);
  EXPECT_EQ(r->static_kept, 3u);
  EXPECT_EQ(r->quasi_removed, 1u);
  EXPECT_EQ(r->dynamic_removed, 3u);
  EXPECT_EQ(r->ignored, 1u);
  EXPECT_DOUBLE_EQ(r->sa, 0.75);
  EXPECT_DOUBLE_EQ(r->qa, 0.5);
  EXPECT_DOUBLE_EQ(r->da, 0.75);
  EXPECT_DOUBLE_EQ(r->da_all, 4.0 / 6);
  EXPECT_NEAR(r->aa, std::sqrt(0.75 * 4.0 / 6), 1e-12);
  EXPECT_NEAR(r->ha, 2 * 0.75 * (4.0 / 6) / (0.75 + 4.0 / 6), 1e-12);
}

TEST(States, RejectsMismatchedCounts) {
  auto r = EvaluateStates(Points(5), std::vector<uint8_t>(4), Points(1));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("4 states for 5 input points"), std::string::npos);
}

// ---------------------------------------------------------------------------- changes --

TEST(Changes, SyntheticRemovedAndAddedCase) {
  // Ground 20x20 m (static, observed by the session for x < 10, by the prior everywhere);
  // a wall at x = 5 was removed, a box at x = 15 was added.
  ChangeTruth truth;
  for (int i = 0; i < 100; ++i)
    for (int j = 0; j < 100; ++j) {
      truth.static_surface.emplace_back(i * 0.2f, j * 0.2f, 0.f);
      truth.observed_by_session.push_back(i * 0.2f < 10.f);
      truth.observed_by_prior.push_back(1);
    }
  for (int j = 0; j < 50; ++j)
    for (int k = 1; k <= 10; ++k) truth.removed_surface.emplace_back(5.f, j * 0.2f, k * 0.2f);
  for (int j = 0; j < 10; ++j)
    for (int k = 1; k <= 10; ++k) truth.added_surface.emplace_back(15.f, j * 0.2f, k * 0.2f);
  for (size_t i = 0; i < truth.static_surface.size(); ++i)
    if (!truth.observed_by_session[i]) truth.prior_unobserved.push_back(truth.static_surface[i]);

  // The lifelong map: all ground, 10% of the wall left over (residue), half of the box.
  PointCloud map;
  map.points = truth.static_surface;
  for (size_t i = 0; i < truth.removed_surface.size(); i += 10) map.points.push_back(truth.removed_surface[i]);
  for (size_t i = 0; i < truth.added_surface.size(); ++i)
    if (truth.added_surface[i].y() < 0.95f) map.points.push_back(truth.added_surface[i]);
  auto r = EvaluateChanges(map, truth, {.tau_m = 0.05f});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->removed_residue, 0.1, 1e-9);
  EXPECT_NEAR(r->added_coverage, 0.5, 1e-9);
  EXPECT_NEAR(r->unobserved_kept, 1.0, 1e-12);
  EXPECT_FALSE(r->has_confusion);

  // Remove half of the unobserved ground: unobserved_kept drops to about 0.5.
  PointCloud eroded;
  for (const auto& p : map.points)
    if (!(p.x() >= 10.f && p.y() < 10.f)) eroded.points.push_back(p);
  auto e = EvaluateChanges(eroded, truth, {.tau_m = 0.05f});
  ASSERT_TRUE(e.ok());
  EXPECT_NEAR(e->unobserved_kept, 0.5, 1e-9);
}

TEST(Changes, ConfusionOfTheFiveClasses) {
  ChangeTruth truth;
  truth.static_surface = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}};
  truth.observed_by_session = {1, 1, 0};  // co-existing, newly explored, previously explored
  truth.observed_by_prior = {1, 0, 1};
  truth.removed_surface = {{3, 0, 0}};
  truth.added_surface = {{4, 0, 0}};
  PointCloud map;
  map.points = {{0, 0, 0.01f}, {1, 0, 0.01f}, {2, 0, 0.01f}, {3, 0, 0.01f}, {4, 0, 0.01f},
                {0.02f, 0, 0}, {9, 9, 9}};
  using C = ChangeClass;
  map.change = {uint8_t(C::kCoExisting),  uint8_t(C::kNewlyExplored), uint8_t(C::kPreviouslyExplored),
                uint8_t(C::kObsolete),    uint8_t(C::kEmerging),      uint8_t(C::kObsolete),
                uint8_t(C::kCoExisting)};
  const auto t = ChangeTruthClasses(map.points, truth, {});
  EXPECT_EQ(t, (std::vector<uint8_t>{3, 2, 1, 4, 5, 3, 0}));
  auto r = EvaluateChanges(map, truth, {});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_TRUE(r->has_confusion);
  EXPECT_EQ(r->points_without_truth, 1u);
  EXPECT_EQ(r->confusion[3][3], 1u);
  EXPECT_EQ(r->confusion[3][4], 1u);  // a co-existing point wrongly called obsolete
  EXPECT_EQ(r->confusion[2][2], 1u);
  EXPECT_EQ(r->confusion[1][1], 1u);
  EXPECT_EQ(r->confusion[4][4], 1u);
  EXPECT_EQ(r->confusion[5][5], 1u);
  EXPECT_NEAR(r->accuracy, 5.0 / 6, 1e-12);
  EXPECT_NEAR(r->recall[3], 0.5, 1e-12);
  EXPECT_NEAR(r->precision[4], 0.5, 1e-12);
  // Points the map marks obsolete are not "still in the map": the removed sample is gone.
  EXPECT_NEAR(r->removed_residue, 0.0, 1e-12);
  EXPECT_NEAR(r->added_coverage, 1.0, 1e-12);
}

TEST(Changes, RejectsFlagCountMismatch) {
  ChangeTruth truth;
  truth.static_surface = Points(3);
  truth.observed_by_session = {1, 0};
  PointCloud map;
  map.points = Points(2);
  auto r = EvaluateChanges(map, truth, {});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("2 flags for 3 static samples"), std::string::npos);
}

TEST(DeltaMap, PrecisionAndRecallOfAHandMadeDelta) {
  // True change: a removed wall (x = 5, 50 samples) and an added box face (x = 15, 40 samples).
  ChangeTruth truth;
  for (int j = 0; j < 50; ++j) truth.removed_surface.emplace_back(5.f, j * 0.2f, 1.f);
  for (int j = 0; j < 40; ++j) truth.added_surface.emplace_back(15.f, j * 0.2f, 1.f);
  // The delta map: 20 points on the wall (obsolete), 10 on the first quarter of the added face
  // (emerging), 30 on ground far from any change (emerging: wrong), 1 obsolete on the added face.
  PointCloud delta;
  using C = ChangeClass;
  for (int j = 0; j < 20; ++j) {
    delta.points.emplace_back(5.05f, j * 0.2f, 1.f);
    delta.change.push_back(uint8_t(C::kObsolete));
  }
  for (int j = 0; j < 10; ++j) {
    delta.points.emplace_back(15.f, j * 0.2f, 1.1f);
    delta.change.push_back(uint8_t(C::kEmerging));
  }
  for (int j = 0; j < 30; ++j) {
    delta.points.emplace_back(30.f + j, 0.f, 0.f);
    delta.change.push_back(uint8_t(C::kEmerging));
  }
  delta.points.emplace_back(15.f, 7.7f, 1.f);
  delta.change.push_back(uint8_t(C::kObsolete));
  auto r = EvaluateDeltaMap(delta, truth, {.tau_m = 0.2f});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->delta_points, 61u);
  EXPECT_EQ(r->delta_true, 31u);
  EXPECT_NEAR(r->precision, 31.0 / 61.0, 1e-12);
  // Added samples within 0.2 m of a delta point: j = 0..9 (j = 10 at y = 2.0 is
  // sqrt(0.2^2 + 0.1^2) > 0.2 from the last emerging point) + j = 38, 39 (0.1 m from the stray
  // obsolete point at y = 7.7).
  EXPECT_EQ(r->added_found, 12u);
  EXPECT_NEAR(r->recall_added, 12.0 / 40.0, 1e-12);
  // Removed samples j = 0..20 lie within 0.2 m of the 20 wall points (j = 20 at y = 4.0 is
  // sqrt(0.05^2 + 0.2^2) > 0.2 from y = 3.8: j = 0..19).
  EXPECT_EQ(r->removed_found, 20u);
  EXPECT_EQ(r->emerging_points, 40u);
  EXPECT_EQ(r->emerging_true, 10u);
  EXPECT_EQ(r->obsolete_points, 21u);
  EXPECT_EQ(r->obsolete_true, 20u);  // the stray one is near the added face, not the removed
}

TEST(DeltaMap, EmptyDeltaAndNoChange) {
  ChangeTruth truth;
  PointCloud delta;
  auto r = EvaluateDeltaMap(delta, truth, {});
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->precision, 1.0);
  EXPECT_EQ(r->recall_added, 1.0);
  // A change nobody reported: recall 0; a delta with nothing true: precision 0.
  truth.added_surface = {{1, 1, 1}};
  auto missed = EvaluateDeltaMap(delta, truth, {});
  ASSERT_TRUE(missed.ok());
  EXPECT_EQ(missed->recall_added, 0.0);
  delta.points = {{9, 9, 9}};
  auto wrong = EvaluateDeltaMap(delta, truth, {});
  ASSERT_TRUE(wrong.ok());
  EXPECT_EQ(wrong->precision, 0.0);
  auto bad = EvaluateDeltaMap(delta, truth, {.tau_m = 0.0f});
  EXPECT_FALSE(bad.ok());
  // Precision against a wider truth (every sample), recall against the observable part only.
  ChangeTruth observable, every;
  every.added_surface = {{0, 0, 0}, {9, 9, 9}};
  observable.added_surface = {{0, 0, 0}, {0, 1, 0}};
  delta.points = {{0, 0, 0.1f}, {9, 9, 9}};
  auto split = EvaluateDeltaMap(delta, observable, every, {});
  ASSERT_TRUE(split.ok());
  EXPECT_EQ(split->precision, 1.0);      // both delta points are on true change
  EXPECT_EQ(split->recall_added, 0.5);   // (0, 1, 0) was observable and not reported
}

// -------------------------------------------------------------------------- alignment --

TEST(Alignment, KnownPerturbations) {
  const Isometry3d T_gt = MakeTransform(10, -4, 0.5, 0.7);
  const double deg = std::numbers::pi / 180;
  const AlignResult tight = EvaluateAlignment(T_gt * MakeTransform(0.03, 0, 0, 0.1 * deg), T_gt);
  EXPECT_NEAR(tight.translation_error_m, 0.03, 1e-9);
  EXPECT_NEAR(tight.rotation_error_deg, 0.1, 1e-6);
  EXPECT_TRUE(tight.success);
  EXPECT_TRUE(tight.tight_success);
  const AlignResult loose = EvaluateAlignment(T_gt * MakeTransform(0, 0.1, 0, 0.5 * deg), T_gt);
  EXPECT_TRUE(loose.success);
  EXPECT_FALSE(loose.tight_success);
  const AlignResult bad = EvaluateAlignment(MakeTransform(0, 0, 0, 2 * deg) * T_gt, T_gt);
  EXPECT_NEAR(bad.rotation_error_deg, 2.0, 1e-6);
  EXPECT_FALSE(bad.success);
  // A pure translation error of 0.3 m fails whatever the rotation.
  Isometry3d shifted = T_gt;
  shifted.translation() += Eigen::Vector3d(0.18, 0.24, 0);
  const AlignResult far = EvaluateAlignment(shifted, T_gt);
  EXPECT_NEAR(far.translation_error_m, 0.3, 1e-9);
  EXPECT_FALSE(far.success);
}

}  // namespace
}  // namespace mapkeep::eval
