#include "core/eval/metrics.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <span>
#include <thread>
#include <tuple>

#include <Eigen/Eigenvalues>

#include "core/common/kdtree.h"
#include "core/common/transform.h"
#include "core/common/voxel_hash.h"

#ifdef MAPKEEP_EVAL_HAVE_GICP
#include "core/align/gicp.h"
#endif

namespace mapkeep::eval {
namespace {

using Clock = std::chrono::steady_clock;
double SecondsSince(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// Voxel (m) of the spatial order of the KD-trees' points when AWD's voxel is not given.
constexpr float kOrderVoxelM = 3.0f;
// KD-tree leaf size (points): only speed depends on it, never a result (exact searches).
constexpr int kLeafSize = 32;

size_t Threads(int num_threads) {
  return num_threads > 0 ? static_cast<size_t>(num_threads)
                         : std::max(1u, std::thread::hardware_concurrency());
}

// Runs a() on a second thread and b() on this one (both on this one when threads < 2).
template <typename A, typename B>
void RunBoth(A&& a, B&& b, size_t threads) {
  if (threads < 2) {
    a();
    b();
    return;
  }
  std::thread t([&a] { a(); });
  b();
  t.join();
}

// Every k-th point, k = ceil(n / max_points) (deterministic).
std::vector<Eigen::Vector3f> EveryKth(const std::vector<Eigen::Vector3f>& pts, size_t max_points) {
  const size_t k = (pts.size() + max_points - 1) / max_points;
  std::vector<Eigen::Vector3f> out;
  out.reserve(pts.size() / k + 1);
  for (size_t i = 0; i < pts.size(); i += k) out.push_back(pts[i]);
  return out;
}

// Point indices voxel by voxel, voxels sorted by key: nearby queries follow each other, so a
// KD-tree walk finds the nodes of the previous query still in cache.
std::vector<uint32_t> SpatialOrder(const VoxelGrouping& g) {
  std::vector<uint32_t> voxels(g.num_voxels());
  for (uint32_t v = 0; v < voxels.size(); ++v) voxels[v] = v;
  std::sort(voxels.begin(), voxels.end(), [&](uint32_t a, uint32_t b) {
    const VoxelKey& ka = g.keys[a];
    const VoxelKey& kb = g.keys[b];
    return std::tie(ka.x, ka.y, ka.z) < std::tie(kb.x, kb.y, kb.z);
  });
  std::vector<uint32_t> order;
  order.reserve(g.order.size());
  for (uint32_t v : voxels)
    order.insert(order.end(), g.order.begin() + g.offsets[v], g.order.begin() + g.offsets[v + 1]);
  return order;
}

// A KD-tree over a copy of the points in SpatialOrder: a leaf's points are contiguous in memory
// and the tree is built and walked with few cache misses. The tree's nodes and leaves hold the
// same point sets as a tree over the points in their own order (nanoflann splits by bounding
// boxes and counts), so nearest distances are the same to the bit.
struct OrderedTree {
  std::vector<uint32_t> order;          // position j holds point order[j]
  std::vector<Eigen::Vector3f> points;  // points[j] = input[order[j]]
  KdTree3f tree;
};

void BuildOrderedTree(const std::vector<Eigen::Vector3f>& input, const VoxelGrouping& g, OrderedTree* t) {
  t->order = SpatialOrder(g);
  t->points.resize(t->order.size());
  for (size_t j = 0; j < t->order.size(); ++j) t->points[j] = input[t->order[j]];
  t->tree.Build(t->points, kLeafSize);
}

// nn distance (unbounded) of every point of `query` to `reference`, indexed as query's input.
std::vector<float> NearestDistances(const OrderedTree& query, const OrderedTree& reference, int num_threads) {
  std::vector<float> d(query.points.size(), std::numeric_limits<float>::infinity());
  if (reference.tree.size() == 0) return d;
  ParallelFor(
      query.points.size(),
      [&](size_t b, size_t e) {
        for (size_t j = b; j < e; ++j) {
          uint32_t idx;
          float dsq;
          if (reference.tree.Nearest(query.points[j], &idx, &dsq)) d[query.order[j]] = std::sqrt(dsq);
        }
      },
      num_threads);
  return d;
}

double Ratio(size_t num, size_t den, double if_empty) {
  return den == 0 ? if_empty : static_cast<double>(num) / static_cast<double>(den);
}

// Mean and sample covariance (n-1) of points[order[b..e)].
void MeanCov(const std::vector<Eigen::Vector3f>& points, const uint32_t* idx, size_t n,
             Eigen::Vector3d* mu, Eigen::Matrix3d* cov) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < n; ++i) sum += points[idx[i]].cast<double>();
  *mu = sum / static_cast<double>(n);
  Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d d = points[idx[i]].cast<double>() - *mu;
    c.noalias() += d * d.transpose();
  }
  *cov = n > 1 ? Eigen::Matrix3d(c / static_cast<double>(n - 1)) : Eigen::Matrix3d::Zero();
}

Eigen::Matrix3d SqrtPsd(const Eigen::Matrix3d& S) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(0.5 * (S + S.transpose()));
  const Eigen::Vector3d ev = es.eigenvalues().cwiseMax(0.0).cwiseSqrt();
  return es.eigenvectors() * ev.asDiagonal() * es.eigenvectors().transpose();
}

}  // namespace

bool RegistrationAvailable() {
#ifdef MAPKEEP_EVAL_HAVE_GICP
  return true;
#else
  return false;
#endif
}

// ---------------------------------------------------------------------------------- MME --

namespace {

// MME over the points of `t` (input indices i = q * stride are the queries). Each point's
// neighbours are summed in input order and the per-point terms are summed in input order, so the
// result depends neither on the threads nor on the tree's layout.
double MeanMapEntropyWithTree(const OrderedTree& t, float radius_m, int min_neighbors, size_t* used_points,
                              size_t max_points, int num_threads) {
  if (used_points) *used_points = 0;
  const size_t n_points = t.points.size();
  if (n_points == 0 || radius_m <= 0.0f) return 0.0;
  const size_t stride =
      (max_points > 0 && n_points > max_points) ? (n_points + max_points - 1) / max_points : 1;
  const size_t queries = (n_points + stride - 1) / stride;
  const double k2PiE = 2.0 * std::numbers::pi * std::numbers::e;
  std::vector<double> term(queries, std::numeric_limits<double>::quiet_NaN());
  // Neighbours leaf by leaf: the points within radius_m of a leaf's points all lie in the leaf's
  // bounding box grown by `margin` (radius_m plus more than the rounding of these float
  // differences can take), so one exact box query (KdTree3f::InBox, comparisons only) per leaf
  // gives candidates, and a candidate k is a neighbour of j exactly when the squared distance
  // computed as nanoflann's L2 (sum over x, y, z of (p_j - p_k)^2 in float) is < radius_m^2:
  // the set nanoflann's radius search returns, found without one tree descent per point. Each
  // term is stored by input index, so neither the leaf order nor the threads change anything.
  const float r2 = radius_m * radius_m;  // as KdTree3f::Radius
  const std::span<const uint32_t> leaf_order = t.tree.LeafOrder();
  const std::vector<std::pair<uint32_t, uint32_t>> leaves = t.tree.LeafRanges();
  ParallelFor(
      leaves.size(),
      [&](size_t lb, size_t le) {
        std::vector<uint32_t> candidates;
        std::vector<std::pair<uint32_t, uint32_t>> by_input;  // (input index, position)
        for (size_t l = lb; l < le; ++l) {
          const auto [begin, end] = leaves[l];
          if (begin == end) continue;
          bool any_query = false;
          Eigen::Vector3f lo = t.points[leaf_order[begin]], hi = lo;
          for (uint32_t jj = begin; jj < end; ++jj) {
            const uint32_t j = leaf_order[jj];
            any_query |= t.order[j] % stride == 0;
            lo = lo.cwiseMin(t.points[j]);
            hi = hi.cwiseMax(t.points[j]);
          }
          if (!any_query) continue;
          const float extent = std::max(lo.cwiseAbs().maxCoeff(), hi.cwiseAbs().maxCoeff());
          const float margin = radius_m * 1.01f + extent * 1e-6f;
          candidates.clear();
          t.tree.InBox(lo - Eigen::Vector3f::Constant(margin), hi + Eigen::Vector3f::Constant(margin),
                       candidates);
          for (uint32_t jj = begin; jj < end; ++jj) {
            const uint32_t j = leaf_order[jj];
            const uint32_t i = t.order[j];
            if (i % stride != 0) continue;
            const Eigen::Vector3f& q = t.points[j];
            by_input.clear();
            for (uint32_t k : candidates) {
              if (k == j) continue;
              const Eigen::Vector3f& p = t.points[k];
              float d2 = 0.0f;
              for (int a = 0; a < 3; ++a) {
                const float diff = q[a] - p[a];
                d2 += diff * diff;
              }
              if (d2 < r2) by_input.emplace_back(t.order[k], k);
            }
            const size_t n = by_input.size();
            if (n < static_cast<size_t>(std::max(min_neighbors, 2))) continue;
            std::sort(by_input.begin(), by_input.end());
            Eigen::Vector3d s = Eigen::Vector3d::Zero();
            for (const auto& [in, k] : by_input) s += t.points[k].cast<double>();
            const Eigen::Vector3d mu = s / static_cast<double>(n);
            Eigen::Matrix3d c = Eigen::Matrix3d::Zero();
            for (const auto& [in, k] : by_input) {
              const Eigen::Vector3d d = t.points[k].cast<double>() - mu;
              c.noalias() += d * d.transpose();
            }
            c /= static_cast<double>(n - 1);
            const double det = c.determinant();
            if (!(det > 0.0)) continue;
            // MapEval's form: 0.5 ln(2 pi e det(Sigma)) (not (2 pi e)^3, see docs/metrics.md).
            term[i / stride] = 0.5 * std::log(k2PiE * det);
          }
        }
      },
      num_threads, 64);
  double sum = 0.0;
  size_t used = 0;
  for (double v : term)
    if (!std::isnan(v)) sum += v, ++used;
  if (used_points) *used_points = used;
  return used ? sum / static_cast<double>(used) : 0.0;
}

}  // namespace

double MeanMapEntropy(const std::vector<Eigen::Vector3f>& points, float radius_m,
                      int min_neighbors, size_t* used_points, size_t max_points,
                      int num_threads) {
  if (used_points) *used_points = 0;
  if (points.empty() || radius_m <= 0.0f) return 0.0;
  OrderedTree t;
  BuildOrderedTree(points, GroupByVoxel(points, kOrderVoxelM, 16), &t);
  return MeanMapEntropyWithTree(t, radius_m, min_neighbors, used_points, max_points, num_threads);
}

// ---------------------------------------------------------------------------- AWD / SCS --

double GaussianW2(const Eigen::Vector3d& mu_a, const Eigen::Matrix3d& S_a,
                  const Eigen::Vector3d& mu_b, const Eigen::Matrix3d& S_b) {
  const Eigen::Matrix3d sb = SqrtPsd(S_b);
  const Eigen::Matrix3d cross = SqrtPsd(sb * S_a * sb);
  const double w2 = (mu_a - mu_b).squaredNorm() + (S_a + S_b - 2.0 * cross).trace();
  return std::sqrt(std::max(0.0, w2));
}

namespace {

// AWD / SCS with both maps already grouped by voxel_m (GroupByVoxel).
AwdResult AwdFromGroupings(const std::vector<Eigen::Vector3f>& map, const VoxelGrouping& gm,
                           const std::vector<Eigen::Vector3f>& gt, const VoxelGrouping& gg,
                           int min_points, int scs_window_voxels, int num_threads) {
  AwdResult out;
  const size_t need = static_cast<size_t>(std::max(min_points, 2));
  // Candidate voxels: enough points in both maps.
  std::vector<std::pair<uint32_t, uint32_t>> pairs;
  for (uint32_t v = 0; v < gm.num_voxels(); ++v) {
    if (gm.offsets[v + 1] - gm.offsets[v] < need) continue;
    const uint32_t w = gg.index.Find(gm.keys[v]);
    if (w == VoxelMap::kEmpty || gg.offsets[w + 1] - gg.offsets[w] < need) continue;
    pairs.emplace_back(v, w);
  }
  // Deterministic order (by key) so results do not depend on hash layout.
  std::sort(pairs.begin(), pairs.end(), [&](const auto& a, const auto& b) {
    const VoxelKey& ka = gm.keys[a.first];
    const VoxelKey& kb = gm.keys[b.first];
    return std::tie(ka.x, ka.y, ka.z) < std::tie(kb.x, kb.y, kb.z);
  });
  out.voxels = pairs.size();
  out.voxel_w_m.assign(pairs.size(), 0.0);
  out.voxel_keys.resize(pairs.size());
  ParallelFor(
      pairs.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          const auto [v, w] = pairs[i];
          Eigen::Vector3d mu_e, mu_g;
          Eigen::Matrix3d S_e, S_g;
          MeanCov(map, gm.order.data() + gm.offsets[v], gm.offsets[v + 1] - gm.offsets[v], &mu_e,
                  &S_e);
          MeanCov(gt, gg.order.data() + gg.offsets[w], gg.offsets[w + 1] - gg.offsets[w], &mu_g,
                  &S_g);
          out.voxel_w_m[i] = GaussianW2(mu_e, S_e, mu_g, S_g);
          const VoxelKey& k = gm.keys[v];
          out.voxel_keys[i] = Eigen::Vector3i(k.x, k.y, k.z);
        }
      },
      num_threads);
  if (pairs.empty()) return out;
  double sum = 0.0;
  for (double w : out.voxel_w_m) sum += w;
  out.awd_m = sum / static_cast<double>(pairs.size());

  // SCS: for each valid voxel, std/mean (population std) of W over the valid voxels within
  // +-window on each axis (itself included); mean over voxels whose window mean is > 0.
  VoxelMap valid(pairs.size());
  for (uint32_t i = 0; i < pairs.size(); ++i) {
    const Eigen::Vector3i& k = out.voxel_keys[i];
    valid.Insert(VoxelKey{k.x(), k.y(), k.z()}, i);
  }
  const int r = std::max(0, scs_window_voxels);
  double scs_sum = 0.0;
  size_t scs_n = 0;
  for (size_t i = 0; i < pairs.size(); ++i) {
    const Eigen::Vector3i& k = out.voxel_keys[i];
    double s = 0.0, s2 = 0.0;
    size_t n = 0;
    for (int dx = -r; dx <= r; ++dx)
      for (int dy = -r; dy <= r; ++dy)
        for (int dz = -r; dz <= r; ++dz) {
          const uint32_t j = valid.Find(VoxelKey{k.x() + dx, k.y() + dy, k.z() + dz});
          if (j == VoxelMap::kEmpty) continue;
          const double w = out.voxel_w_m[j];
          s += w;
          s2 += w * w;
          ++n;
        }
    const double mean = s / static_cast<double>(n);
    if (!(mean > 0.0)) continue;
    const double var = std::max(0.0, s2 / static_cast<double>(n) - mean * mean);
    scs_sum += std::sqrt(var) / mean;
    ++scs_n;
  }
  out.scs = scs_n ? scs_sum / static_cast<double>(scs_n) : 0.0;
  return out;
}

}  // namespace

AwdResult AverageWassersteinDistance(const std::vector<Eigen::Vector3f>& map,
                                     const std::vector<Eigen::Vector3f>& gt, float voxel_m,
                                     int min_points, int scs_window_voxels, int num_threads) {
  if (map.empty() || gt.empty() || voxel_m <= 0.0f) return {};
  const VoxelGrouping gm = GroupByVoxel(map, voxel_m);
  const VoxelGrouping gg = GroupByVoxel(gt, voxel_m);
  return AwdFromGroupings(map, gm, gt, gg, min_points, scs_window_voxels, num_threads);
}

// -------------------------------------------------------------------------- map quality --

Result<MapQualityResult> EvaluateMapQuality(const std::vector<Eigen::Vector3f>& map_in,
                                            const std::vector<Eigen::Vector3f>& gt_in,
                                            const MapQualityParams& params) {
  if (map_in.empty()) return Status::InvalidArgument("evaluate: the map (E) has no points");
  if (gt_in.empty()) return Status::InvalidArgument("evaluate: the ground truth (G) has no points");
  if (params.taus_m.empty()) return Status::InvalidArgument("evaluate: no tau given");
  for (float t : params.taus_m)
    if (!(t > 0.0f)) return Status::InvalidArgument("evaluate: tau must be > 0, got " + std::to_string(t));
  if (!(params.correspondence_max_m > 0.0f))
    return Status::InvalidArgument("evaluate: correspondence_max_m must be > 0");
  for (const auto* cloud : {&map_in, &gt_in})
    for (const auto& p : *cloud)
      if (!p.allFinite())
        return Status::InvalidArgument(std::string("evaluate: ") +
                                       (cloud == &map_in ? "the map" : "the ground truth") +
                                       " has non-finite points");

  MapQualityResult r;
  r.map_points_input = map_in.size();
  r.gt_points_input = gt_in.size();
  const size_t threads = Threads(params.num_threads);
  auto t0 = Clock::now();
  // E and G as evaluated: the inputs themselves when nothing changes them (no copy).
  std::vector<Eigen::Vector3f> E_own, G_own;
  const std::vector<Eigen::Vector3f>* Ep = &map_in;
  const std::vector<Eigen::Vector3f>* Gp = &gt_in;
  if (params.downsample_voxel_m > 0.0f) {
    E_own = VoxelDownsamplePoints(map_in, params.downsample_voxel_m, static_cast<int>(threads));
    G_own = VoxelDownsamplePoints(gt_in, params.downsample_voxel_m, static_cast<int>(threads));
    Ep = &E_own;
    Gp = &G_own;
  }
  const std::vector<Eigen::Vector3f>& G = *Gp;
  r.map_points = Ep->size();
  r.gt_points = G.size();
  r.seconds_prepare = SecondsSince(t0);

  t0 = Clock::now();
  if (params.register_to_gt) {
#ifdef MAPKEEP_EVAL_HAVE_GICP
    align::GicpParams gp;
    gp.max_correspondence_m = params.gicp_max_correspondence_m;
    gp.num_threads = params.num_threads;
    gp.max_source_points = params.gicp_max_source_points;
    // Every k-th point of each cloud (k = ceil(n / registration_max_points)) before GICP: its
    // stage filters and target trees then cost O(budget), not O(map).
    const size_t budget = params.registration_max_points > 0 ? params.registration_max_points : 0;
    std::vector<Eigen::Vector3f> E_reg, G_reg;
    const bool thin_e = budget && Ep->size() > budget, thin_g = budget && G.size() > budget;
    if (thin_e) E_reg = EveryKth(*Ep, budget);
    if (thin_g) G_reg = EveryKth(G, budget);
    r.registration_map_points = thin_e ? E_reg.size() : Ep->size();
    r.registration_gt_points = thin_g ? G_reg.size() : G.size();
    auto reg = align::RunGicp(thin_e ? E_reg : *Ep, thin_g ? G_reg : G, params.T_gt_map_guess, gp);
    if (!reg.ok()) return reg.status().WithContext("evaluate: registering E to G");
    r.registered = true;
    r.registration_converged = reg->converged;
    r.registration_fitness = reg->fitness;
    r.T_gt_map = reg->T_target_source;
#else
    return Status::Unsupported(
        "evaluate: registration needs mapkeep_align (GICP), which this build lacks; "
        "use --no-register");
#endif
  } else {
    r.T_gt_map = params.T_gt_map_guess;
  }
  if (!r.T_gt_map.isApprox(Eigen::Isometry3d::Identity())) {
    if (Ep != &E_own) E_own = map_in;
    Ep = &E_own;
    const Eigen::Isometry3f T = r.T_gt_map.cast<float>();
    ParallelFor(
        E_own.size(),
        [&](size_t b, size_t e) {
          for (size_t i = b; i < e; ++i) E_own[i] = T * E_own[i];
        },
        params.num_threads);
  }
  const std::vector<Eigen::Vector3f>& E = *Ep;
  r.seconds_register = SecondsSince(t0);

  // Both KD-trees built once (E's serves the G -> E distances and MME), one per thread, and
  // both maps grouped by AWD voxels (AWD itself and a cache-friendly query order).
  t0 = Clock::now();
  const float group_voxel_m = params.awd_voxel_m > 0.0f ? params.awd_voxel_m : kOrderVoxelM;
  VoxelGrouping group_g, group_e;
  OrderedTree tree_g, tree_e;
  RunBoth(
      [&] {
        group_g = GroupByVoxel(G, group_voxel_m, 16);
        BuildOrderedTree(G, group_g, &tree_g);
      },
      [&] {
        group_e = GroupByVoxel(E, group_voxel_m, 16);
        BuildOrderedTree(E, group_e, &tree_e);
      },
      threads);
  // Nearest distances both ways (unbounded: CD needs every distance).
  const std::vector<float> d_ge = NearestDistances(tree_g, tree_e, params.num_threads);
  std::vector<float> d_eg = NearestDistances(tree_e, tree_g, params.num_threads);
  r.seconds_distances = SecondsSince(t0);

  const size_t nt = params.taus_m.size();
  std::vector<double> sq_in(nt, 0.0);
  std::vector<size_t> cnt_in_c(nt, 0), cnt_in(nt, 0), cov_in(nt, 0);
  double sum_eg = 0.0, sum_ge = 0.0;
  size_t corr = 0;
  const float cmax = params.correspondence_max_m;
  for (float d : d_eg) {
    sum_eg += d;
    const bool in_c = d <= cmax;
    corr += in_c;
    for (size_t t = 0; t < nt; ++t)
      if (d <= params.taus_m[t]) {
        sq_in[t] += static_cast<double>(d) * d;
        ++cnt_in[t];
        cnt_in_c[t] += in_c;
      }
  }
  for (float d : d_ge) {
    sum_ge += d;
    for (size_t t = 0; t < nt; ++t) cov_in[t] += d <= params.taus_m[t];
  }
  r.correspondences = corr;
  r.mean_map_to_gt_m = sum_eg / static_cast<double>(E.size());
  r.mean_gt_to_map_m = sum_ge / static_cast<double>(G.size());
  r.chamfer_m = r.mean_map_to_gt_m + r.mean_gt_to_map_m;
  for (size_t t = 0; t < nt; ++t) {
    TauMetrics m;
    m.tau_m = params.taus_m[t];
    // sq_in counts d <= tau; with tau <= correspondence_max those are all in C. For a tau above
    // correspondence_max, MapEval's AC only sums over C: recompute below.
    double sq_c = sq_in[t];
    if (m.tau_m > cmax) {
      sq_c = 0.0;
      for (float d : d_eg)
        if (d <= m.tau_m && d <= cmax) sq_c += static_cast<double>(d) * d;
    }
    m.ac_m = corr ? std::sqrt(sq_c / static_cast<double>(corr)) : 0.0;
    m.com = Ratio(cnt_in_c[t], E.size(), 0.0);
    m.coverage = Ratio(cov_in[t], G.size(), 0.0);
    m.inliers = cnt_in[t];
    m.ghost_ratio = 1.0 - Ratio(cnt_in[t], E.size(), 0.0);
    m.rmse_m = cnt_in[t] ? std::sqrt(sq_in[t] / static_cast<double>(cnt_in[t])) : 0.0;
    r.per_tau.push_back(m);
  }

  t0 = Clock::now();
  if (params.compute_mme)
    r.mme = MeanMapEntropyWithTree(tree_e, params.mme_radius_m, params.mme_min_neighbors, &r.mme_points,
                                   params.mme_max_points, params.num_threads);
  r.seconds_mme = SecondsSince(t0);
  t0 = Clock::now();
  if (params.compute_awd && params.awd_voxel_m > 0.0f)
    r.awd = AwdFromGroupings(E, group_e, G, group_g, params.awd_min_points, params.scs_window_voxels,
                             params.num_threads);
  r.seconds_awd = SecondsSince(t0);
  if (params.keep_distances) {
    if (Ep == &E_own) r.map_points_evaluated = std::move(E_own);
    else r.map_points_evaluated = map_in;
    r.map_to_gt_m = std::move(d_eg);
  }
  return r;
}

Result<MapQualityResult> EvaluateMapQuality(const PointCloud& map, const PointCloud& gt,
                                            const MapQualityParams& params) {
  return EvaluateMapQuality(map.points, gt.points, params);
}

// ------------------------------------------------------------------------------- states --

Result<StatesResult> EvaluateStates(const std::vector<Eigen::Vector3f>& input_points,
                                    const std::vector<uint8_t>& states,
                                    const std::vector<Eigen::Vector3f>& output_map,
                                    const StatesParams& params) {
  if (input_points.size() != states.size())
    return Status::InvalidArgument("states: " + std::to_string(states.size()) + " states for " +
                                   std::to_string(input_points.size()) + " input points");
  if (!(params.r_keep_m > 0.0f)) return Status::InvalidArgument("states: r_keep must be > 0");
  const KdTree3f tree(output_map);
  std::atomic<size_t> totals[3] = {0, 0, 0}, kept[3] = {0, 0, 0};
  std::atomic<size_t> ignored{0};
  ParallelFor(
      input_points.size(),
      [&](size_t b, size_t e) {
        size_t t[3] = {0, 0, 0}, k[3] = {0, 0, 0}, ign = 0;
        for (size_t i = b; i < e; ++i) {
          const uint8_t s = states[i];
          if (s > 2) {
            ++ign;
            continue;
          }
          ++t[s];
          if (!output_map.empty() && tree.AnyWithin(input_points[i], params.r_keep_m)) ++k[s];
        }
        for (int s = 0; s < 3; ++s) {
          totals[s] += t[s];
          kept[s] += k[s];
        }
        ignored += ign;
      },
      params.num_threads);
  StatesResult r;
  r.static_total = totals[0];
  r.static_kept = kept[0];
  r.quasi_total = totals[1];
  r.quasi_removed = totals[1] - kept[1];
  r.dynamic_total = totals[2];
  r.dynamic_removed = totals[2] - kept[2];
  r.ignored = ignored;
  r.sa = Ratio(r.static_kept, r.static_total, 1.0);
  r.qa = Ratio(r.quasi_removed, r.quasi_total, 1.0);
  r.da = Ratio(r.dynamic_removed, r.dynamic_total, 1.0);
  r.da_all = Ratio(r.quasi_removed + r.dynamic_removed, r.quasi_total + r.dynamic_total, 1.0);
  r.aa = std::sqrt(r.sa * r.da_all);
  r.ha = (r.sa + r.da_all) > 0.0 ? 2.0 * r.sa * r.da_all / (r.sa + r.da_all) : 0.0;
  return r;
}

// ------------------------------------------------------------------------------ changes --

std::vector<uint8_t> ChangeTruthClasses(const std::vector<Eigen::Vector3f>& map,
                                        const ChangeTruth& truth, const ChangeParams& params) {
  std::vector<uint8_t> out(map.size(), static_cast<uint8_t>(ChangeClass::kUnknown));
  const float r = params.truth_radius_m;
  const KdTree3f t_removed(truth.removed_surface), t_added(truth.added_surface),
      t_static(truth.static_surface);
  const bool have_s = truth.observed_by_session.size() == truth.static_surface.size();
  const bool have_p = truth.observed_by_prior.size() == truth.static_surface.size();
  constexpr float kInf = std::numeric_limits<float>::infinity();
  ParallelFor(
      map.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          uint32_t ir = 0, ia = 0, is = 0;
          float dr = kInf, da = kInf, ds = kInf;
          if (t_removed.size() && !t_removed.Nearest(map[i], &ir, &dr)) dr = kInf;
          if (t_added.size() && !t_added.Nearest(map[i], &ia, &da)) da = kInf;
          if (t_static.size() && !t_static.Nearest(map[i], &is, &ds)) ds = kInf;
          const float best = std::min({dr, da, ds});
          if (!(best <= r * r)) continue;
          ChangeClass c = ChangeClass::kUnknown;
          if (dr == best) {
            c = ChangeClass::kObsolete;
          } else if (da == best) {
            c = ChangeClass::kEmerging;
          } else if (have_s) {
            if (!truth.observed_by_session[is]) c = ChangeClass::kPreviouslyExplored;
            else if (have_p) c = truth.observed_by_prior[is] ? ChangeClass::kCoExisting
                                                               : ChangeClass::kNewlyExplored;
          }
          out[i] = static_cast<uint8_t>(c);
        }
      },
      params.num_threads);
  return out;
}

Result<ChangeResult> EvaluateChanges(const PointCloud& map, const ChangeTruth& truth,
                                     const ChangeParams& params) {
  if (!(params.tau_m > 0.0f)) return Status::InvalidArgument("changes: tau must be > 0");
  const std::string why = map.Validate();
  if (!why.empty()) return Status::InvalidArgument("changes: map: " + why);
  if (!truth.observed_by_session.empty() &&
      truth.observed_by_session.size() != truth.static_surface.size())
    return Status::InvalidArgument("changes: observed_by_session has " +
                                   std::to_string(truth.observed_by_session.size()) +
                                   " flags for " + std::to_string(truth.static_surface.size()) +
                                   " static samples");
  if (!truth.observed_by_prior.empty() &&
      truth.observed_by_prior.size() != truth.static_surface.size())
    return Status::InvalidArgument("changes: observed_by_prior has " +
                                   std::to_string(truth.observed_by_prior.size()) +
                                   " flags for " + std::to_string(truth.static_surface.size()) +
                                   " static samples");
  // Points "still in the map": all but those the map itself marks obsolete.
  std::vector<Eigen::Vector3f> kept;
  if (map.has_change()) {
    kept.reserve(map.size());
    for (size_t i = 0; i < map.size(); ++i)
      if (map.change[i] != static_cast<uint8_t>(ChangeClass::kObsolete)) kept.push_back(map.points[i]);
  }
  const std::vector<Eigen::Vector3f>& present = map.has_change() ? kept : map.points;
  const KdTree3f tree(present);
  auto share_within = [&](const std::vector<Eigen::Vector3f>& q, double if_empty) {
    std::atomic<size_t> hit{0};
    if (!present.empty())
      ParallelFor(
          q.size(),
          [&](size_t b, size_t e) {
            size_t h = 0;
            for (size_t i = b; i < e; ++i) h += tree.AnyWithin(q[i], params.tau_m);
            hit += h;
          },
          params.num_threads);
    return Ratio(hit, q.size(), if_empty);
  };
  ChangeResult r;
  r.removed_samples = truth.removed_surface.size();
  r.added_samples = truth.added_surface.size();
  r.unobserved_samples = truth.prior_unobserved.size();
  r.removed_residue = share_within(truth.removed_surface, 0.0);
  r.added_coverage = share_within(truth.added_surface, 1.0);
  r.unobserved_kept = share_within(truth.prior_unobserved, 1.0);

  if (map.has_change()) {
    r.has_confusion = true;
    const std::vector<uint8_t> t = ChangeTruthClasses(map.points, truth, params);
    size_t total = 0, diag = 0;
    for (size_t i = 0; i < map.size(); ++i) {
      if (t[i] == 0) {
        ++r.points_without_truth;
        continue;
      }
      const uint8_t p = map.change[i] < kNumChangeClasses ? map.change[i] : 0;
      ++r.confusion[t[i]][p];
      ++total;
      diag += t[i] == p;
    }
    for (int c = 1; c < kNumChangeClasses; ++c) {
      size_t row = 0, col = 0;
      for (int o = 0; o < kNumChangeClasses; ++o) {
        row += r.confusion[c][o];
        col += r.confusion[o][c];
      }
      r.recall[c] = Ratio(r.confusion[c][c], row, 0.0);
      r.precision[c] = Ratio(r.confusion[c][c], col, 0.0);
    }
    r.accuracy = Ratio(diag, total, 0.0);
  }
  return r;
}

Result<DeltaResult> EvaluateDeltaMap(const PointCloud& delta_map, const ChangeTruth& truth,
                                     const ChangeParams& params) {
  return EvaluateDeltaMap(delta_map, truth, truth, params);
}

Result<DeltaResult> EvaluateDeltaMap(const PointCloud& delta_map, const ChangeTruth& truth,
                                     const ChangeTruth& precision_truth, const ChangeParams& params) {
  if (!(params.tau_m > 0.0f)) return Status::InvalidArgument("delta map: tau must be > 0");
  const std::string why = delta_map.Validate();
  if (!why.empty()) return Status::InvalidArgument("delta map: " + why);
  const float tau = params.tau_m;
  const KdTree3f t_delta(delta_map.points), t_removed(precision_truth.removed_surface),
      t_added(precision_truth.added_surface);
  // Per delta point: 1 near removed, 2 near added (bits).
  std::vector<uint8_t> near(delta_map.size(), 0);
  ParallelFor(
      delta_map.size(),
      [&](size_t b, size_t e) {
        for (size_t i = b; i < e; ++i) {
          const Eigen::Vector3f& p = delta_map.points[i];
          near[i] = static_cast<uint8_t>((t_removed.size() && t_removed.AnyWithin(p, tau) ? 1 : 0) |
                                         (t_added.size() && t_added.AnyWithin(p, tau) ? 2 : 0));
        }
      },
      params.num_threads);
  auto found = [&](const std::vector<Eigen::Vector3f>& q) {
    std::atomic<size_t> hit{0};
    if (delta_map.empty()) return size_t{0};
    ParallelFor(
        q.size(),
        [&](size_t b, size_t e) {
          size_t h = 0;
          for (size_t i = b; i < e; ++i) h += t_delta.AnyWithin(q[i], tau);
          hit += h;
        },
        params.num_threads);
    return hit.load();
  };
  DeltaResult r;
  r.delta_points = delta_map.size();
  for (size_t i = 0; i < near.size(); ++i) {
    r.delta_true += near[i] != 0;
    if (!delta_map.has_change()) continue;
    if (delta_map.change[i] == static_cast<uint8_t>(ChangeClass::kEmerging)) {
      ++r.emerging_points;
      r.emerging_true += (near[i] & 2) != 0;
    } else if (delta_map.change[i] == static_cast<uint8_t>(ChangeClass::kObsolete)) {
      ++r.obsolete_points;
      r.obsolete_true += (near[i] & 1) != 0;
    }
  }
  r.precision = Ratio(r.delta_true, r.delta_points, 1.0);
  r.added_samples = truth.added_surface.size();
  r.added_found = found(truth.added_surface);
  r.recall_added = Ratio(r.added_found, r.added_samples, 1.0);
  r.removed_samples = truth.removed_surface.size();
  r.removed_found = found(truth.removed_surface);
  r.recall_removed = Ratio(r.removed_found, r.removed_samples, 1.0);
  return r;
}

// ---------------------------------------------------------------------------- alignment --

AlignResult EvaluateAlignment(const Eigen::Isometry3d& T_est, const Eigen::Isometry3d& T_gt,
                              const AlignParams& params) {
  AlignResult r;
  r.translation_error_m = TranslationError(T_est, T_gt);
  r.rotation_error_deg = RotationErrorDeg(T_est, T_gt);
  r.success = r.translation_error_m < params.success_translation_m &&
              r.rotation_error_deg < params.success_rotation_deg;
  r.tight_success = r.translation_error_m < params.tight_translation_m &&
                    r.rotation_error_deg < params.tight_rotation_deg;
  return r;
}

}  // namespace mapkeep::eval
