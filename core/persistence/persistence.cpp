#include "core/persistence/persistence.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <mutex>
#include <tuple>
#include <type_traits>
#include <numeric>
#include <optional>
#include <string>

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>

#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/common/voxel_hash.h"
#include "core/persistence/objects.h"

namespace mapkeep::persistence {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point a) { return std::chrono::duration<double>(Clock::now() - a).count(); }

// Amanatides-Woo 3-D DDA: calls fn(key, ta, tb) for every voxel the segment a->b passes through
// (including the voxels of a and b), with the segment's parameter range [ta, tb] (0..1 along a->b)
// in that voxel.
template <typename Fn>
void TraverseVoxelSegments(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float inv_voxel, Fn&& fn) {
  const Eigen::Vector3f pa = a * inv_voxel, pb = b * inv_voxel;
  const Eigen::Vector3f d = pb - pa;
  int32_t k[3] = {static_cast<int32_t>(std::floor(pa.x())), static_cast<int32_t>(std::floor(pa.y())),
                  static_cast<int32_t>(std::floor(pa.z()))};
  const int32_t kend[3] = {static_cast<int32_t>(std::floor(pb.x())), static_cast<int32_t>(std::floor(pb.y())),
                           static_cast<int32_t>(std::floor(pb.z()))};
  int step[3];
  float t_max[3], t_delta[3];
  for (int i = 0; i < 3; ++i) {
    if (d[i] > 0) {
      step[i] = 1;
      t_delta[i] = 1.0f / d[i];
      t_max[i] = (static_cast<float>(k[i]) + 1.0f - pa[i]) * t_delta[i];
    } else if (d[i] < 0) {
      step[i] = -1;
      t_delta[i] = -1.0f / d[i];
      t_max[i] = (pa[i] - static_cast<float>(k[i])) * t_delta[i];
    } else {
      step[i] = 0;
      t_delta[i] = std::numeric_limits<float>::infinity();
      t_max[i] = std::numeric_limits<float>::infinity();
    }
  }
  const int max_steps = std::abs(kend[0] - k[0]) + std::abs(kend[1] - k[1]) + std::abs(kend[2] - k[2]) + 1;
  float t_in = 0.0f;
  for (int s = 0; s < max_steps; ++s) {
    const int i = t_max[0] < t_max[1] ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
    const bool last = (k[0] == kend[0] && k[1] == kend[1] && k[2] == kend[2]) || t_max[i] > 1.0f;
    const float t_out = last ? 1.0f : t_max[i];
    fn(VoxelKey{k[0], k[1], k[2]}, t_in, t_out);
    if (last) break;
    t_in = t_out;
    k[i] += step[i];
    t_max[i] += t_delta[i];
  }
}

// As TraverseVoxelSegments, without the parameter range: fn(key) for every voxel of a->b.
template <typename Fn>
void TraverseVoxels(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float inv_voxel, Fn&& fn) {
  TraverseVoxelSegments(a, b, inv_voxel, [&fn](const VoxelKey& key, float, float) { fn(key); });
}

// One ray from the scan origin o to its return q, without its first min_range_m and its last
// ray_end_margin_m: fn(key, u, t_end) for every fine voxel (inv_voxel) on it that lies in an
// occupied coarse cell (inv_coarse, `coarse`), so that rays skip the fine DDA through empty air.
// u is the unit direction and t_end the distance from o where the ray stops counting.
template <typename Fn>
void ForEachRayVoxel(const Eigen::Vector3f& o, const Eigen::Vector3f& q, const PersistenceParams& p,
                     float inv_voxel, float inv_coarse, const VoxelMap& coarse, Fn&& fn) {
  const Eigen::Vector3f d = q - o;
  const float len = d.norm();
  if (len <= p.min_range_m + p.ray_end_margin_m) return;
  const Eigen::Vector3f u = d / len;
  const float t_end = len - p.ray_end_margin_m;
  const Eigen::Vector3f a = o + u * p.min_range_m, z = q - u * p.ray_end_margin_m;
  TraverseVoxelSegments(a, z, inv_coarse, [&](const VoxelKey& ck, float ta, float tb) {
    if (coarse.Find(ck) == VoxelMap::kEmpty) return;
    TraverseVoxels(a + (z - a) * ta, a + (z - a) * tb, inv_voxel, [&](const VoxelKey& key) { fn(key, u, t_end); });
  });
}

// Remembered shapes and compared surfaces are thinned to one point per kShapeVoxel voxel.
constexpr float kShapeVoxel = 0.1f;

bool IsCandidateClass(uint16_t c, const PersistenceParams& p) {
  if (p.candidate_classes.empty()) return semantic::IsMovableClass(c);
  return std::find(p.candidate_classes.begin(), p.candidate_classes.end(), c) != p.candidate_classes.end();
}

// Low-confidence points take the majority label of the confident points within radius_m (label
// noise of a segmentation network is mostly isolated points). Points without confident
// neighbours keep their label. Returns the smoothed labels (empty when there are no labels).
// With outvote_ratio > 0, a confident point whose label is a candidate class takes the
// non-candidate label its confident neighbours carry outvote_ratio times more often than its own,
// and, the mirror, a confident point of a non-candidate class takes the candidate label its
// neighbours carry that many times more often (a car's point labelled "building" by the network
// goes with the car: left behind alone it keeps the car's place in the map; town seed 11, 5 %
// label noise: the ~200 such points of the session's parked cars held 2.2 k of their 17.6 k
// points within 0.1 m, the residue's r_keep, after persistence removed 98 % of them).
// Confidence threshold, radius and threads from p (low_confidence, label_smoothing_radius_m).
std::vector<uint16_t> SmoothLabels(const PointCloud& cloud, const std::vector<uint16_t>& labels,
                                   const PersistenceParams& p, double outvote_ratio) {
  const float low_confidence = p.low_confidence, radius_m = p.label_smoothing_radius_m;
  if (labels.empty() || cloud.confidence.empty() || radius_m <= 0) return labels;
  std::vector<uint16_t> out = labels;
  // Confident points on radius-sized voxels; a query visits the 27 voxels around it and stops
  // after kMaxVotes votes (dense aggregated sessions hold thousands of points per radius).
  constexpr int kMaxVotes = 32;
  constexpr float kAboveGround_m = 0.05f;
  std::vector<Eigen::Vector3f> conf_pts;
  std::vector<uint16_t> conf_labels;
  for (size_t i = 0; i < cloud.size(); ++i)
    if (cloud.confidence[i] >= low_confidence) {
      conf_pts.push_back(cloud.points[i]);
      conf_labels.push_back(labels[i]);
    }
  if (conf_pts.empty()) return labels;
  const VoxelGrouping g = GroupByVoxel(conf_pts, radius_m);
  const float inv = 1.0f / radius_m, r2 = radius_m * radius_m;
  // The confident points and labels in voxel order (slot q holds point g.order[q]): a query
  // reads its neighbour voxels' points contiguously instead of gathering them (the gather was
  // most of this function's time on 64-beam sessions).
  const std::vector<Eigen::Vector3f> by_voxel_pts = InVoxelOrder(g, conf_pts, p.num_threads);
  const std::vector<uint16_t> by_voxel_labels = InVoxelOrder(g, conf_labels, p.num_threads);
  // Voxels next to (or holding) a confident candidate-class point: a confident non-candidate
  // point outside them has nothing to be outvoted by (most of a map: structure and ground).
  VoxelMap near_candidate;
  if (outvote_ratio > 0) {
    VoxelMap seen;
    for (size_t j = 0; j < conf_pts.size(); ++j) {
      if (!IsCandidateClass(conf_labels[j], p)) continue;
      const VoxelKey k = ToVoxelKey(conf_pts[j], inv);
      if (seen.Find(k) != VoxelMap::kEmpty) continue;  // this voxel's neighbours are in already
      seen.Insert(k, 1);
      for (int dx = -1; dx <= 1; ++dx)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dz = -1; dz <= 1; ++dz) near_candidate.Insert({k.x + dx, k.y + dy, k.z + dz}, 1);
    }
  }
  auto candidate_near = [&](const VoxelKey& k) { return near_candidate.Find(k) != VoxelMap::kEmpty; };
  ParallelFor(cloud.size(), [&](size_t b, size_t e) {
    std::vector<std::pair<uint16_t, int>> votes;
    for (size_t i = b; i < e; ++i) {
      const bool confident = cloud.confidence[i] >= low_confidence;
      if (confident && outvote_ratio <= 0) continue;
      const bool own_candidate = IsCandidateClass(labels[i], p);
      const VoxelKey k = ToVoxelKey(cloud.points[i], inv);
      if (confident && !own_candidate && !candidate_near(k)) continue;
      const bool own_ground = semantic::IsGroundClass(labels[i]);
      votes.clear();
      int total = 0;
      // The point's place in its voxel (voxel units): a neighbour voxel whose nearest face,
      // edge or corner lies beyond the radius holds no vote (a quarter of the 26, on average)
      // and is not read. kSkipMargin keeps voxels whose points a float's rounding could still
      // put within the radius (1e-3 voxels is 0.3 mm at 0.3 m; coordinates 100 m from the origin
      // round at 8 um).
      constexpr float kSkipMargin = 1.002f;  // (1 + 1e-3)^2
      const Eigen::Vector3f f = cloud.points[i] * inv - Eigen::Vector3f(static_cast<float>(k.x), static_cast<float>(k.y), static_cast<float>(k.z));
      auto gap = [](int d, float fr) { return d < 0 ? fr : d > 0 ? 1.0f - fr : 0.0f; };
      for (int dx = -1; dx <= 1 && total < kMaxVotes; ++dx)
        for (int dy = -1; dy <= 1 && total < kMaxVotes; ++dy)
          for (int dz = -1; dz <= 1 && total < kMaxVotes; ++dz) {
            const float gx = gap(dx, f.x()), gy = gap(dy, f.y()), gz = gap(dz, f.z());
            if (gx * gx + gy * gy + gz * gz > kSkipMargin) continue;
            const uint32_t v = g.index.Find({k.x + dx, k.y + dy, k.z + dz});
            if (v == VoxelMap::kEmpty) continue;
            for (uint32_t q = g.offsets[v]; q < g.offsets[v + 1] && total < kMaxVotes; ++q) {
              const Eigen::Vector3f& x = by_voxel_pts[q];
              const uint16_t label = by_voxel_labels[q];
              if ((x - cloud.points[i]).squaredNorm() > r2) continue;
              // Ground below a confident candidate point is not a vote against it: a walker's
              // feet stand on the ground (label noise on the ground lies in its surface).
              if (confident && own_candidate && semantic::IsGroundClass(label) &&
                  x.z() < cloud.points[i].z() - kAboveGround_m)
                continue;
              // The mirror: an object above a ground point is no vote against the ground (the
              // ground around a car's wheels; a car's point labelled road lies in its surface).
              if (confident && own_ground && IsCandidateClass(label, p) &&
                  x.z() > cloud.points[i].z() + kAboveGround_m)
                continue;
              auto it = std::find_if(votes.begin(), votes.end(), [&](const auto& y) { return y.first == label; });
              if (it == votes.end()) votes.emplace_back(label, 1);
              else ++it->second;
              ++total;
            }
          }
      if (confident) {  // its own vote is among them (it is a confident point)
        int own = 0, best = 0;
        uint16_t best_cls = labels[i];
        for (const auto& [cls, n] : votes) {
          if (cls == labels[i]) own = n;
          else if (IsCandidateClass(cls, p) != own_candidate && n > best) best = n, best_cls = cls;
        }
        if (best > 0 && best >= outvote_ratio * std::max(own, 1)) out[i] = best_cls;
        continue;
      }
      int best = 0;
      for (const auto& [cls, n] : votes)
        if (n > best) { best = n; out[i] = cls; }
    }
  }, p.num_threads);
  return out;
}

/// xy bounding box of a point set (empty set: an empty box, which contains nothing).
Eigen::AlignedBox2f BoxOf(const std::vector<Eigen::Vector3f>& pts) {
  Eigen::AlignedBox2f b;
  for (const Eigen::Vector3f& x : pts) b.extend(x.head<2>());
  return b;
}

/// At most `cap` of `pts`, evenly spread over the sequence (all of them when there are fewer).
std::vector<Eigen::Vector3f> EvenlyThinned(const std::vector<Eigen::Vector3f>& pts, size_t cap) {
  if (pts.size() <= cap) return pts;
  std::vector<Eigen::Vector3f> out(cap);
  for (size_t k = 0; k < cap; ++k) out[k] = pts[k * pts.size() / cap];
  return out;
}

// An object's footprint in xy: the rectangle on the principal axes of its points, spanning the
// 1st-99th percentile along each (a few stray points that joined the cluster do not stretch it),
// grown by `margin_m`.
class ObjectFootprint {
 public:
  ObjectFootprint(const std::vector<Eigen::Vector3f>& pts, float margin_m)
      : f_(ComputePrincipalFootprint(pts)), margin_m_(margin_m) {}
  bool Contains(const Eigen::Vector3f& q) const {
    if (!f_.valid) return false;
    const Eigen::Vector2f u = f_.Local(q);
    return u.x() >= f_.lo[0] - margin_m_ && u.x() <= f_.hi[0] + margin_m_ &&
           u.y() >= f_.lo[1] - margin_m_ && u.y() <= f_.hi[1] + margin_m_;
  }

 private:
  PrincipalFootprint f_;
  float margin_m_;
};

struct Cluster {
  bool in_prior = false;
  bool geometric = false;  // found by shape (FindGeometricObjects), not by labels
  std::vector<uint32_t> points;
  uint16_t semantic_class = 0;
  Eigen::Vector3f centroid = Eigen::Vector3f::Zero();
};

// Clusters the candidate points `cand` of `cloud` (labels in `labels`), appending to `out`.
// Returns cluster id per point of the cloud (-1 where none).
Result<std::vector<int32_t>> ClusterCandidates(const PointCloud& cloud, const std::vector<uint16_t>& labels,
                                               const std::vector<uint32_t>& cand, bool in_prior,
                                               bool geometric, const PersistenceParams& p,
                                               std::vector<Cluster>& out) {
  std::vector<int32_t> per_point(cloud.size(), -1);
  std::vector<Eigen::Vector3f> pts(cand.size());
  for (size_t i = 0; i < cand.size(); ++i) pts[i] = cloud.points[cand[i]];
  MAPKEEP_ASSIGN_OR_RETURN(DbscanResult db, Dbscan(pts, p.dbscan));
  std::vector<std::vector<uint32_t>> members(db.num_clusters);
  for (size_t i = 0; i < cand.size(); ++i)
    if (db.labels[i] >= 0) members[db.labels[i]].push_back(cand[i]);
  // Sparse fringes (DBSCAN noise, clusters too small to stand alone) join the nearest point of a
  // cluster within attach_radius_m: the far side of a car, a walker's scattered returns.
  if (p.attach_radius_m > 0) {
    std::vector<Eigen::Vector3f> core_pts;
    std::vector<int32_t> core_cluster;
    for (size_t c = 0; c < members.size(); ++c)
      if (members[c].size() >= p.min_cluster_points)
        for (uint32_t i : members[c]) {
          core_pts.push_back(cloud.points[i]);
          core_cluster.push_back(static_cast<int32_t>(c));
        }
    if (!core_pts.empty()) {
      const KdTree3f tree(core_pts);
      const float r2 = p.attach_radius_m * p.attach_radius_m;
      for (size_t i = 0; i < cand.size(); ++i) {
        if (db.labels[i] >= 0 && members[db.labels[i]].size() >= p.min_cluster_points) continue;
        uint32_t j;
        float d2;
        if (tree.NearestWithin(pts[i], r2, &j, &d2)) members[core_cluster[j]].push_back(cand[i]);
      }
    }
  }
  auto majority = [&](const std::vector<uint32_t>& m) {
    std::map<uint16_t, size_t> votes;
    for (uint32_t i : m)
      if (!labels.empty()) ++votes[labels[i]];
    uint16_t cls = semantic::kUnlabeled;
    size_t best = 0;
    for (const auto& [c, n] : votes)
      if (n > best) best = n, cls = c;
    return cls;
  };
  // A cluster longer than any object of its class is several objects (a row of parked cars
  // that DBSCAN linked through the gaps): split it (SplitOversized).
  std::vector<std::vector<uint32_t>> pieces;
  for (auto& m : members) {
    if (m.size() < p.min_cluster_points) continue;
    const float max_length = MaxObjectLength(majority(m));
    for (auto& piece : SplitOversized(cloud.points, std::move(m), max_length))
      pieces.push_back(std::move(piece));
  }
  for (auto& m : pieces) {
    if (m.size() < p.min_cluster_points) continue;
    Cluster c;
    c.in_prior = in_prior;
    c.geometric = geometric;
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (uint32_t i : m) sum += cloud.points[i].cast<double>();
    c.centroid = (sum / static_cast<double>(m.size())).cast<float>();
    c.semantic_class = majority(m);
    const int32_t id = static_cast<int32_t>(out.size());
    for (uint32_t i : m) per_point[i] = id;
    c.points = std::move(m);
    out.push_back(std::move(c));
  }
  return per_point;
}

// Defined below, with the other surface comparisons.
Eigen::Vector3f RegistrationOffset(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                                   const KdTree3f& fixed_tree, float plane_radius_m, float max_offset_m);

}  // namespace

const char* RemovalReasonName(RemovalReason r) {
  switch (r) {
    case RemovalReason::kKept: return "kept";
    case RemovalReason::kDynamicFreeSpace: return "dynamic-free-space";
    case RemovalReason::kMovingClass: return "moving-class";
    case RemovalReason::kQuasiStatic: return "quasi-static";
    case RemovalReason::kIsolatedMovable: return "isolated-movable";
  }
  return "unknown";
}

Result<PersistenceResult> RunPersistence(const PersistenceInput& in, const PersistenceParams& p) {
  if (in.prior_map == nullptr || in.session_map == nullptr)
    return Status::InvalidArgument("persistence: prior_map and session_map are required");
  const PointCloud& prior = *in.prior_map;
  const PointCloud& session = *in.session_map;
  if (std::string e = prior.Validate(); !e.empty()) return Status::InvalidArgument("persistence: prior map: " + e);
  if (std::string e = session.Validate(); !e.empty()) return Status::InvalidArgument("persistence: session map: " + e);
  for (size_t i = 0; i < prior.size(); ++i)
    if (!prior.points[i].allFinite()) return Status::InvalidArgument("persistence: prior point " + std::to_string(i) + " is not finite");
  for (size_t i = 0; i < session.size(); ++i)
    if (!session.points[i].allFinite()) return Status::InvalidArgument("persistence: session point " + std::to_string(i) + " is not finite");
  const size_t num_scans = in.T_map_scan.size();
  const bool has_scans = num_scans > 0;
  if (has_scans) {
    if (session.scan_index.size() != session.size())
      return Status::InvalidArgument("persistence: the session has " + std::to_string(num_scans) +
                                     " scan poses but its points carry no scan_index");
    for (size_t i = 0; i < session.size(); ++i)
      if (session.scan_index[i] >= num_scans)
        return Status::InvalidArgument("persistence: session point " + std::to_string(i) + " has scan_index " +
                                       std::to_string(session.scan_index[i]) + ", only " + std::to_string(num_scans) + " scans");
    if (!in.scan_times_s.empty() && in.scan_times_s.size() != num_scans)
      return Status::InvalidArgument("persistence: " + std::to_string(in.scan_times_s.size()) + " scan times for " +
                                     std::to_string(num_scans) + " scans");
  }
  if (!(p.voxel_m > 0)) return Status::InvalidArgument("persistence: voxel_m must be > 0");
  if (p.min_shift_constraints < static_cast<int>(SurfaceMotion::kMinConstraints))
    return Status::InvalidArgument("persistence: min_shift_constraints must be >= " +
                                   std::to_string(SurfaceMotion::kMinConstraints) + " (got " +
                                   std::to_string(p.min_shift_constraints) + ")");
  if (!(p.min_object_shift_m >= 0) || !(p.shift_significance_chi2 >= 0))
    return Status::InvalidArgument("persistence: min_object_shift_m and shift_significance_chi2 must be >= 0");
  if (!(p.restore_dynamic_radius_m >= 0) || !std::isfinite(p.restore_dynamic_radius_m))
    return Status::InvalidArgument("persistence: restore_dynamic_radius_m must be a finite value >= 0 (got " +
                                   std::to_string(p.restore_dynamic_radius_m) + ")");

  PersistenceResult r;
  r.prior_keep.assign(prior.size(), 1);
  r.session_keep.assign(session.size(), 1);
  r.prior_reason.assign(prior.size(), 0);
  r.session_reason.assign(session.size(), 0);
  const float inv_voxel = 1.0f / p.voxel_m;
  auto scan_time = [&](size_t s) {
    return in.session_start_s + (in.scan_times_s.empty() ? 0.1 * static_cast<double>(s) : in.scan_times_s[s]);
  };
  const double session_end_s = has_scans ? scan_time(num_scans - 1) : in.session_start_s;

  // ---- 1. label transfer ----
  r.prior_labels = prior.label;
  if (!prior.has_label() && session.has_label() && !session.empty()) {
    KdTree3f tree(session.points);
    r.prior_labels.assign(prior.size(), semantic::kUnlabeled);
    const float r2 = p.label_transfer_radius_m * p.label_transfer_radius_m;
    ParallelFor(prior.size(), [&](size_t b, size_t e) {
      for (size_t i = b; i < e; ++i) {
        uint32_t j;
        float d2;
        if (tree.NearestWithin(prior.points[i], r2, &j, &d2)) r.prior_labels[i] = session.label[j];
      }
    }, p.num_threads);
  }

  // ---- 2. in-session dynamic removal (free space + moving classes) ----
  auto t0 = Clock::now();
  std::vector<std::vector<uint32_t>> points_of_scan(num_scans);
  for (size_t i = 0; has_scans && i < session.size(); ++i) points_of_scan[session.scan_index[i]].push_back(static_cast<uint32_t>(i));
  const int stride = std::max(1, p.ray_stride);
  std::vector<uint8_t> dynamic(session.size(), 0);
  if (has_scans && p.remove_dynamic) {
    const VoxelGrouping g = GroupByVoxel(session.points, p.voxel_m);
    const size_t nv = g.num_voxels();
    std::vector<uint32_t> hit_scans(nv, 0);
    ParallelFor(nv, [&](size_t b, size_t e) {
      std::vector<uint32_t> s;
      for (size_t v = b; v < e; ++v) {
        s.clear();
        for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) s.push_back(session.scan_index[g.order[k]]);
        std::sort(s.begin(), s.end());
        hit_scans[v] = static_cast<uint32_t>(std::unique(s.begin(), s.end()) - s.begin());
      }
    }, p.num_threads);
    // pass_scans[v]: distinct scans whose rays pass through v. Scans are processed by one
    // thread each, so a per-voxel "last scan" mark per thread chunk suffices; counts are atomic
    // free because each chunk writes its own array.
    // Lowest occupied z layer per xy column; voxels within ground_layers of it are never called
    // dynamic (below), so rays do not count passes through them (most grazing checks are there).
    std::vector<uint32_t> column_of(nv);
    std::vector<int32_t> column_min;
    {
      VoxelMap columns(nv / 4 + 16);
      for (size_t v = 0; v < nv; ++v) {
        const uint32_t next = static_cast<uint32_t>(column_min.size());
        const uint32_t c = columns.Insert({g.keys[v].x, g.keys[v].y, 0}, next);
        if (c == next) column_min.push_back(g.keys[v].z);
        else column_min[c] = std::min(column_min[c], g.keys[v].z);
        column_of[v] = c;
      }
    }
    std::vector<uint8_t> above_ground(nv);
    for (size_t v = 0; v < nv; ++v) above_ground[v] = g.keys[v].z - column_min[column_of[v]] > p.ground_layers;
    // Coarse occupancy (4 voxels a side) of the voxels above the ground, the only ones a pass
    // is counted in: rays skip the fine DDA through empty air and over open ground.
    const float inv_coarse = inv_voxel / 4;
    VoxelMap coarse(nv / 8 + 16);
    for (size_t v = 0; v < nv; ++v)
      if (above_ground[v])
        coarse.Insert({g.keys[v].x >= 0 ? g.keys[v].x / 4 : (g.keys[v].x - 3) / 4, g.keys[v].y >= 0 ? g.keys[v].y / 4 : (g.keys[v].y - 3) / 4,
                       g.keys[v].z >= 0 ? g.keys[v].z / 4 : (g.keys[v].z - 3) / 4}, 1);
    // The session's points in voxel order, read contiguously by the rays' point checks.
    const std::vector<Eigen::Vector3f> by_voxel = InVoxelOrder(g, session.points, p.num_threads);
    std::vector<std::vector<uint32_t>> pass_parts;
    std::mutex mu;
    const float clear_sq = p.ray_clearance_m * p.ray_clearance_m;
    ParallelFor(num_scans, [&](size_t b, size_t e) {
      std::vector<uint32_t> pass(nv, 0), mark(nv, std::numeric_limits<uint32_t>::max());
      for (size_t s = b; s < e; ++s) {
        const Eigen::Vector3f o = in.T_map_scan[s].translation().cast<float>();
        const auto& pts = points_of_scan[s];
        for (size_t k = 0; k < pts.size(); k += stride) {
          ForEachRayVoxel(o, session.points[pts[k]], p, inv_voxel, inv_coarse, coarse,
                          [&](const VoxelKey& key, const Eigen::Vector3f& u, float t_end) {
            const uint32_t v = g.index.Find(key);
            if (v == VoxelMap::kEmpty || !above_ground[v] || mark[v] == s) return;
            // The ray must pass where a point of the voxel was, not merely through its cube.
            for (uint32_t k2 = g.offsets[v]; k2 < g.offsets[v + 1]; ++k2) {
              const Eigen::Vector3f w = by_voxel[k2] - o;
              const float t = w.dot(u);
              if (t < t_end && (w - t * u).squaredNorm() <= clear_sq) {
                mark[v] = static_cast<uint32_t>(s);
                ++pass[v];
                break;
              }
            }
          });
        }
      }
      std::lock_guard<std::mutex> lock(mu);
      pass_parts.push_back(std::move(pass));
    }, p.num_threads, /*min_per_thread=*/1);
    for (size_t v = 0; v < nv; ++v) {
      if (!above_ground[v]) continue;
      uint32_t pass = 0;
      for (const auto& part : pass_parts) pass += part[v];
      if (static_cast<int>(pass) >= p.dynamic_min_pass_scans && pass > p.dynamic_pass_ratio * hit_scans[v])
        for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) dynamic[g.order[k]] = 1;
    }
  }
  for (size_t i = 0; i < session.size(); ++i) {
    if (dynamic[i]) {
      r.session_keep[i] = 0;
      r.session_reason[i] = static_cast<uint8_t>(RemovalReason::kDynamicFreeSpace);
      ++r.num_dynamic_free_space;
    } else if (has_scans && p.remove_moving_classes && session.has_label() && semantic::IsMovingClass(session.label[i])) {
      r.session_keep[i] = 0;
      r.session_reason[i] = static_cast<uint8_t>(RemovalReason::kMovingClass);
      ++r.num_moving_class;
    }
  }
  r.time_dynamic_s = Seconds(t0);

  // ---- 3. candidates and clustering ----
  t0 = Clock::now();
  // Labels after smoothing; a low-confidence point is a candidate when its smoothed label is a
  // candidate class or when no confident neighbour vouches for another label.
  // The prior's labels are a network's too (or transferred from this session): the same votes.
  const std::vector<uint16_t> prior_smooth =
      SmoothLabels(prior, r.prior_labels, p, p.remove_isolated_movable ? p.isolated_vote_ratio : 0.0);
  const std::vector<uint16_t> session_smooth =
      SmoothLabels(session, session.label, p, p.remove_isolated_movable ? p.isolated_vote_ratio : 0.0);
  auto is_candidate = [&](const std::vector<uint16_t>& raw, const std::vector<uint16_t>& labels,
                          const std::vector<float>& conf, size_t i) {
    if (!labels.empty() && IsCandidateClass(labels[i], p)) return true;
    return !conf.empty() && conf[i] < p.low_confidence && (labels.empty() || labels[i] == raw[i]);
  };
  // A map without labels (none given, none transferred): its candidates are the objects that
  // look movable (FindGeometricObjects), decided by the same evidence as labelled clusters.
  const bool prior_geometric = p.geometric_objects && r.prior_labels.empty();
  const bool session_geometric = p.geometric_objects && !session.has_label();
  std::vector<uint32_t> prior_cand, session_cand;
  if (prior_geometric) {
    const GeometricObjects g = FindGeometricObjects(prior.points, {}, p.geometric);
    for (size_t i = 0; i < prior.size(); ++i)
      if (g.is_object[i]) prior_cand.push_back(static_cast<uint32_t>(i));
  } else {
    for (size_t i = 0; i < prior.size(); ++i)
      if (is_candidate(r.prior_labels, prior_smooth, prior.confidence, i)) prior_cand.push_back(static_cast<uint32_t>(i));
  }
  if (session_geometric) {
    // Objects over all of the session's points: an object moves as a whole, so one that free
    // space flagged for the most part is dynamic in full (the rest of a car that kept pace
    // ahead of the robot, whose later places no later scan saw through often enough).
    const GeometricObjects g = FindGeometricObjects(session.points, {}, p.geometric);
    for (const auto& object : g.objects) {
      size_t flagged = 0;
      for (uint32_t i : object) flagged += dynamic[i];
      const bool moving = 2 * flagged >= object.size();
      for (uint32_t i : object) {
        if (!r.session_keep[i]) continue;
        if (!moving) {
          session_cand.push_back(i);
          continue;
        }
        r.session_keep[i] = 0;
        r.session_reason[i] = static_cast<uint8_t>(RemovalReason::kDynamicFreeSpace);
        ++r.num_dynamic_free_space;
      }
    }
    std::sort(session_cand.begin(), session_cand.end());
  } else {
    for (size_t i = 0; i < session.size(); ++i)
      if (r.session_keep[i] && is_candidate(session.label, session_smooth, session.confidence, i))
        session_cand.push_back(static_cast<uint32_t>(i));
  }
  std::vector<Cluster> clusters;
  MAPKEEP_ASSIGN_OR_RETURN(r.prior_cluster, ClusterCandidates(prior, prior_smooth, prior_cand, true,
                                                              prior_geometric, p, clusters));
  const size_t num_prior_clusters = clusters.size();
  MAPKEEP_ASSIGN_OR_RETURN(r.session_cluster, ClusterCandidates(session, session_smooth, session_cand, false,
                                                                session_geometric, p, clusters));
  const size_t nc = clusters.size();
  r.clusters.resize(nc);
  for (size_t c = 0; c < nc; ++c) {
    ClusterReport& rep = r.clusters[c];
    rep.id = static_cast<int>(c);
    rep.in_prior = clusters[c].in_prior;
    rep.semantic_class = clusters[c].semantic_class;
    rep.num_points = clusters[c].points.size();
    rep.centroid_m = clusters[c].centroid;
    rep.geometric = clusters[c].geometric;
  }
  // ---- 4. association: greedy one-to-one on sorted centroid distances within the gate ----
  {
    std::vector<std::tuple<float, uint32_t, uint32_t>> pairs;
    for (size_t a = 0; a < num_prior_clusters; ++a)
      for (size_t b = num_prior_clusters; b < nc; ++b) {
        const float d = (clusters[a].centroid - clusters[b].centroid).norm();
        if (d <= p.association_gate_m) pairs.emplace_back(d, static_cast<uint32_t>(a), static_cast<uint32_t>(b));
      }
    std::sort(pairs.begin(), pairs.end());
    for (const auto& [d, a, b] : pairs) {
      if (r.clusters[a].associated >= 0 || r.clusters[b].associated >= 0) continue;
      r.clusters[a].associated = static_cast<int>(b);
      r.clusters[b].associated = static_cast<int>(a);
      r.clusters[a].association_distance_m = r.clusters[b].association_distance_m = d;
    }
  }
  // Surfaces on kShapeVoxel voxels (the density of the history's remembered shapes).
  std::vector<std::vector<Eigen::Vector3f>> surface(nc);
  for (size_t c = 0; c < nc; ++c) {
    const PointCloud& cloud = clusters[c].in_prior ? prior : session;
    PointCloud pts;
    for (uint32_t i : clusters[c].points) pts.points.push_back(cloud.points[i]);
    surface[c] = VoxelDownsample(pts, kShapeVoxel).points;
  }
  const AgreementTest between_views{p.overlap_distance_m, p.surface_plane_radius_m, p.same_object_overlap};
  const AgreementTest with_prior_points{p.prior_overlap_distance_m, 0.0f, p.prior_same_object_overlap};
  // Two sessions' views, each registered with its own error: their offset's sigma is sqrt(2)
  // times one session's.
  const double views_registration_sigma_m = std::sqrt(2.0) * in.registration_sigma_m;
  // Between the session's view and an older one at cluster c's place, the session's heading
  // error adds its lever arm from where the session's scans were (HeadingLeverSigma;
  // development seed 9, hdl64e, labelled, session 2: a long-parked truck 78 m from the scans'
  // mean position, seen with 31 points, lay 0.105 m off the prior's view of it, the session
  // registered 0.030 m / 0.062 deg off there). SameObjectUnmoved allows it only where neither
  // view is dense: where one is, the plane motion tells registration from motion, and with the
  // lever's sigma in its covariance re-parks of 0.1-0.2 m far from the scans passed as unmoved
  // (development seeds 6 and 15, unlabelled, session 1: residue 0.151 -> 0.217 (vlp32c),
  // 0.166 -> 0.212 and 0.125 -> 0.205 (hdl64e)). Between two older views (a prior cluster and
  // a remembered sighting) there is no lever (0).
  Eigen::Vector2f pivot = Eigen::Vector2f::Zero();
  for (const Isometry3d& T : in.T_map_scan) pivot += T.translation().head<2>().cast<float>();
  if (!in.T_map_scan.empty()) pivot /= static_cast<float>(in.T_map_scan.size());
  std::vector<double> lever(nc, 0.0);
  for (size_t c = 0; c < nc; ++c) lever[c] = HeadingLeverSigma(in, pivot, clusters[c].centroid);
  auto same_object = [&](double lever_m, const AgreementTest& t, const KdTree3f& mine_tree,
                         const std::vector<Eigen::Vector3f>& mine, const std::vector<Eigen::Vector3f>& other,
                         float* overlap, float* shift) {
    return SameObjectUnmoved(mine, mine_tree, other, t, p, views_registration_sigma_m, overlap, shift, lever_m);
  };
  // The prior's and the session's points on 1 m cells, for the points near a cluster (the
  // prior's around session clusters below; both views' static surroundings of prior clusters,
  // further down). Grouped once, when first needed.
  constexpr float kCell_m = 1.0f;
  std::optional<VoxelGrouping> prior_cells, session_cells;
  auto cells_of = [&](std::optional<VoxelGrouping>& g, const PointCloud& cloud) -> const VoxelGrouping& {
    if (!g) g = GroupByVoxel(cloud.points, kCell_m);
    return *g;
  };
  // f(point index) for every point of g's cells from lo to hi (whole cells). An f that returns
  // bool stops the walk by returning true; the walk then returns true.
  auto for_each_in_cells = [](const VoxelGrouping& g, const VoxelKey& lo, const VoxelKey& hi, auto&& f) {
    for (int32_t x = lo.x; x <= hi.x; ++x)
      for (int32_t y = lo.y; y <= hi.y; ++y)
        for (int32_t z = lo.z; z <= hi.z; ++z) {
          const uint32_t v = g.index.Find({x, y, z});
          if (v == VoxelMap::kEmpty) continue;
          for (uint32_t k = g.offsets[v]; k < g.offsets[v + 1]; ++k) {
            if constexpr (std::is_same_v<decltype(f(g.order[k])), bool>) {
              if (f(g.order[k])) return true;
            } else {
              f(g.order[k]);
            }
          }
        }
    return false;
  };
  // Session clusters whose surface the prior map holds (any prior point, not only clusters).
  // Without the session's lever arm: the prior's points around a cluster are whatever stands
  // there (ground, kerbs, what the cleaning left of a car parked there before), and with the
  // lever's allowance their sparse remnants held a car re-parked under a metre (development
  // seed 5, vlp32c, unlabelled, session 1: 1,601 points kept, residue 0.139 -> 0.153).
  std::vector<uint8_t> held_by_prior(nc, 0);
  if (!prior.empty() && nc > num_prior_clusters) {
    const VoxelGrouping& pg = cells_of(prior_cells, prior);
    ParallelFor(nc - num_prior_clusters, [&](size_t b, size_t e) {
      for (size_t c = num_prior_clusters + b; c < num_prior_clusters + e; ++c) {
        Eigen::Vector3f lo = surface[c].front(), hi = lo;
        for (const Eigen::Vector3f& x : surface[c]) {
          lo = lo.cwiseMin(x);
          hi = hi.cwiseMax(x);
        }
        PointCloud near_cloud;
        for_each_in_cells(pg, ToVoxelKey(lo - Eigen::Vector3f::Constant(0.5f), 1.0f / kCell_m),
                          ToVoxelKey(hi + Eigen::Vector3f::Constant(0.5f), 1.0f / kCell_m),
                          [&](uint32_t i) { near_cloud.points.push_back(prior.points[i]); });
        if (near_cloud.empty()) continue;
        const PointCloud down = VoxelDownsample(near_cloud, kShapeVoxel);
        const KdTree3f tc(surface[c]);
        held_by_prior[c] = same_object(0.0, with_prior_points, tc, surface[c], down.points, nullptr, nullptr);
      }
    }, p.num_threads, /*min_per_thread=*/1);
  }
  // Per prior cluster: the offset between the session's and the prior's views of the static
  // surroundings (a ring around the cluster's box). Two views of a prior cluster that disagree as
  // registered are compared again with it undone: the views of an unmoved surface are offset by
  // the registration error, which a rotation error makes vary over the map (0.02 deg at 100 m is
  // 3.5 cm), and overlap_distance_m sits at the sensor's noise, below it. heldout_bench's town,
  // development seed 5, hdl64e, no labels: a session aligned 0.045 m off put a building wing's
  // face 0.05 m from the prior's, agreement 0.12, and the wing went with the parts the session
  // never saw. A second chance, not a replacement: the ring also holds surfaces that are not the
  // object's and did not keep still (parts of re-parked cars no cluster holds, foliage). Undone
  // for every pair (development seed 1, hdl64e, no labels, session 1), 4 of 15 pairs that agreed
  // as registered disagreed (one 0.41 -> 0.01) while the ring's own agreement rose; on the
  // held-out worlds the persistent vehicles kept fell in 15 of 60 sessions (105 vlp32c
  // labelled, session 1: 0.990 -> 0.391). Measured on the surroundings, not on the object
  // itself: fitted on the object, the offset would also absorb another car parked in the same
  // bay a few centimetres off. At most three sigmas of the views' registration offset; the ring
  // reaches kRing_m beyond the box (the nearest ground and facades; the rotation error's lever
  // arm changes by millimetres over it).
  // kInner_m keeps the object's own edge out of its ring (a cluster's surface box misses the
  // returns at its border that DBSCAN left out).
  constexpr float kRing_m = 4.0f, kInner_m = 0.5f;
  const float max_offset = static_cast<float>(3.0 * views_registration_sigma_m);
  std::vector<Eigen::Vector3f> offset(nc, Eigen::Vector3f::Zero());
  std::vector<uint8_t> offset_known(nc, 0);
  const bool offsets_apply = max_offset > 0 && !prior.empty() && !session.empty();
  // The static points of one view (of no cluster: a neighbouring car re-parked in the next bay
  // would drag the offset with it) in the ring between `inner` and kRing_m beyond it, cut exactly
  // from its cells' points (so the cell size sets speed, not the ring).
  auto ring_points = [&](const VoxelGrouping& g, const PointCloud& cloud, const std::vector<int32_t>& cluster,
                         const std::vector<uint8_t>& keep, const Eigen::AlignedBox3f& inner) {
    const Eigen::AlignedBox3f outer(inner.min() - Eigen::Vector3f(kRing_m, kRing_m, 1.0f),
                                    inner.max() + Eigen::Vector3f(kRing_m, kRing_m, 1.0f));
    PointCloud out;
    for_each_in_cells(g, ToVoxelKey(outer.min(), 1.0f / kCell_m), ToVoxelKey(outer.max(), 1.0f / kCell_m),
                      [&](uint32_t i) {
                        const Eigen::Vector3f& q = cloud.points[i];
                        if (cluster[i] < 0 && keep[i] && outer.contains(q) && !inner.contains(q)) out.points.push_back(q);
                      });
    return out;
  };
  // The offset to add to the session's points at prior cluster c's place, to put them in the
  // prior's view of it (0 where the ring holds too little of either view). Reads only.
  auto estimate_offset = [&](size_t c) -> Eigen::Vector3f {
    if (surface[c].empty()) return Eigen::Vector3f::Zero();
    Eigen::AlignedBox3f inner;
    for (const Eigen::Vector3f& x : surface[c]) inner.extend(x);
    inner.min() -= Eigen::Vector3f::Constant(kInner_m);
    inner.max() += Eigen::Vector3f::Constant(kInner_m);
    const PointCloud pr = ring_points(*prior_cells, prior, r.prior_cluster, r.prior_keep, inner);
    const PointCloud se = ring_points(*session_cells, session, r.session_cluster, r.session_keep, inner);
    // Fewer than 30 points a side: a scrap of a ring (a few returns at the range limit), the
    // offset left at 0 without a fit; above it kMinPlanes decides which directions move.
    if (pr.size() < 30 || se.size() < 30) return Eigen::Vector3f::Zero();
    const std::vector<Eigen::Vector3f> pr_down = VoxelDownsample(pr, kShapeVoxel).points;
    const KdTree3f pr_tree(pr_down);
    const std::vector<Eigen::Vector3f> se_down = VoxelDownsample(se, kShapeVoxel).points;
    const Eigen::Vector3f t = RegistrationOffset(se_down, pr_down, pr_tree, p.surface_plane_radius_m, max_offset);
    // The offset stands where it puts more of the session's surroundings on the prior's surface
    // than no offset does: surroundings that changed (a new wall a few centimetres before an old
    // one, cars no cluster holds) pull the least-squares fit, and the fit is then no better
    // account of the place than the registration it was meant to correct.
    std::vector<Eigen::Vector3f> probe = EvenlyThinned(se_down, 1024);
    const double before = SurfaceAgreement(probe, pr_down, pr_tree, p.overlap_distance_m, p.surface_plane_radius_m);
    for (Eigen::Vector3f& x : probe) x += t;
    const double after = SurfaceAgreement(probe, pr_down, pr_tree, p.overlap_distance_m, p.surface_plane_radius_m);
    return after > before ? t : Eigen::Vector3f::Zero();
  };
  // Both views on cells before estimate_offset reads them from several threads.
  auto group_views = [&] {
    cells_of(prior_cells, prior);
    cells_of(session_cells, session);
  };
  auto offset_at = [&](size_t c) -> Eigen::Vector3f {
    if (!offset_known[c] && offsets_apply) {
      group_views();
      offset[c] = estimate_offset(c);
    }
    offset_known[c] = 1;
    return offset[c];
  };
  auto shifted = [](std::vector<Eigen::Vector3f> pts, const Eigen::Vector3f& d) {
    for (auto& x : pts) x += d;
    return pts;
  };
  // Associated pairs: the same object unmoved when their surfaces agree as registered, or else
  // once the surroundings' offset is undone. Pairs on every core (one-to-one: each writes its own
  // two clusters), the offsets only for the pairs that disagree as registered.
  std::vector<uint8_t> same_as_associated(nc, 0);
  std::vector<uint32_t> pairs, disagree;
  for (size_t a = 0; a < num_prior_clusters; ++a)
    if (r.clusters[a].associated >= 0) pairs.push_back(static_cast<uint32_t>(a));
  auto compare_pair = [&](size_t a, bool undo_offset) {
    const size_t b = static_cast<size_t>(r.clusters[a].associated);
    const KdTree3f ta(surface[a]);
    float overlap = 0, shift = -1;
    const bool same = same_object(lever[a], between_views, ta, surface[a],
                                  undo_offset ? shifted(surface[b], offset[a]) : surface[b],
                                  &overlap, &shift);
    if (undo_offset && !same) return;  // the report keeps the comparison as registered
    same_as_associated[a] = same_as_associated[b] = same;
    r.clusters[a].overlap = r.clusters[b].overlap = overlap;
    r.clusters[a].shift_m = r.clusters[b].shift_m = shift;
  };
  ParallelFor(pairs.size(), [&](size_t lo, size_t hi) {
    for (size_t k = lo; k < hi; ++k) compare_pair(pairs[k], false);
  }, p.num_threads, /*min_per_thread=*/1);
  for (uint32_t a : pairs)
    if (!same_as_associated[a]) disagree.push_back(a);
  if (offsets_apply && !disagree.empty()) {
    group_views();
    ParallelFor(disagree.size(), [&](size_t lo, size_t hi) {
      for (size_t k = lo; k < hi; ++k) {
        const uint32_t a = disagree[k];
        offset[a] = estimate_offset(a);
        offset_known[a] = 1;
        if (!offset[a].isZero()) compare_pair(a, true);
      }
    }, p.num_threads, /*min_per_thread=*/1);
  }
  r.time_clustering_s = Seconds(t0);

  // ---- 5. observations per cluster over the session's scans ----
  t0 = Clock::now();
  std::vector<std::vector<int>> hits(nc, std::vector<int>(num_scans, 0)), passes(nc, std::vector<int>(num_scans, 0));
  // Per prior cluster: the session clusters sharing one of its voxels (whose points are what the
  // session's scans hit at its place).
  std::vector<std::vector<int32_t>> overlapping(nc);
  if (has_scans && nc > 0) {
    // Voxel -> the (prior, session) cluster occupying it and its points there.
    struct Cell {
      int32_t cluster[2] = {-1, -1};     // [0] prior, [1] session
      std::vector<Eigen::Vector3f> pts[2];
    };
    VoxelMap cell_index;
    std::vector<Cell> cells;
    for (size_t c = 0; c < nc; ++c) {
      const int side = clusters[c].in_prior ? 0 : 1;
      const PointCloud& cloud = side == 0 ? prior : session;
      for (uint32_t i : clusters[c].points) {
        const VoxelKey k = ToVoxelKey(cloud.points[i], inv_voxel);
        const uint32_t id = cell_index.Insert(k, static_cast<uint32_t>(cells.size()));
        if (id == cells.size()) cells.emplace_back();
        if (cells[id].cluster[side] != static_cast<int32_t>(c)) cells[id].pts[side].clear();
        cells[id].cluster[side] = static_cast<int32_t>(c);
        cells[id].pts[side].push_back(cloud.points[i]);
      }
    }
    for (const Cell& cell : cells)
      if (cell.cluster[0] >= 0 && cell.cluster[1] >= 0) overlapping[cell.cluster[0]].push_back(cell.cluster[1]);
    for (auto& o : overlapping) {
      std::sort(o.begin(), o.end());
      o.erase(std::unique(o.begin(), o.end()), o.end());
    }
    for (size_t s = 0; s < num_scans; ++s)
      for (uint32_t i : points_of_scan[s]) {
        const uint32_t id = cell_index.Find(ToVoxelKey(session.points[i], inv_voxel));
        if (id == VoxelMap::kEmpty) continue;
        for (int side = 0; side < 2; ++side)
          if (cells[id].cluster[side] >= 0) ++hits[cells[id].cluster[side]][s];
      }
    // Coarse occupancy (4 voxels a side) so that rays far from every cluster skip the fine DDA.
    constexpr int kCoarse = 4;
    const float inv_coarse = inv_voxel / kCoarse;
    VoxelMap coarse;
    for (size_t c = 0; c < nc; ++c) {
      const PointCloud& cloud = clusters[c].in_prior ? prior : session;
      for (uint32_t i : clusters[c].points) coarse.Insert(ToVoxelKey(cloud.points[i], inv_coarse), 1);
    }
    // A ray passes a cluster when it goes within ray_clearance_m of one of its points before
    // its own end (per ray and cluster once): grazing rays through a surface voxel do not count.
    // Nor does a ray that ends on the cluster itself, its return within ray_clearance_m of one of
    // its points (the same tolerance that makes it pass a point): such a ray ran along the
    // object's surface and hit it further on. A long truck seen end-on from 25 m has its flank
    // skimmed by the rays that hit it half a metre further along (development seed 8, hdl64e,
    // session 1: 8,335 prior points, 2 hit scans and then 5 "passed" ones, removed as "left"
    // while parked throughout). Within voxel_m instead, the rays through the place of a car
    // re-parked along its bay that end on its new flank counted as ending on it (seed 11, vlp32c,
    // labelled, session 1: residue 0.017 -> 0.026).
    // The return is looked for in the voxels within ray_clearance_m of its own (the 27 around it
    // while ray_clearance_m <= voxel_m).
    const float clear_sq = p.ray_clearance_m * p.ray_clearance_m;
    const int reach = std::max(1, static_cast<int>(std::ceil(p.ray_clearance_m * inv_voxel)));
    auto ends_on = [&](const Eigen::Vector3f& q, int side, int32_t c) {
      const VoxelKey k = ToVoxelKey(q, inv_voxel);
      for (int dz = -reach; dz <= reach; ++dz)
        for (int dy = -reach; dy <= reach; ++dy)
          for (int dx = -reach; dx <= reach; ++dx) {
            const uint32_t id = cell_index.Find({k.x + dx, k.y + dy, k.z + dz});
            if (id == VoxelMap::kEmpty || cells[id].cluster[side] != c) continue;
            for (const Eigen::Vector3f& y : cells[id].pts[side])
              if ((y - q).squaredNorm() <= clear_sq) return true;
          }
      return false;
    };
    ParallelFor(num_scans, [&](size_t b, size_t e) {
      std::vector<uint32_t> mark(nc, std::numeric_limits<uint32_t>::max());
      for (size_t s = b; s < e; ++s) {
        const Eigen::Vector3f o = in.T_map_scan[s].translation().cast<float>();
        const auto& pts = points_of_scan[s];
        for (size_t k = 0; k < pts.size(); k += stride) {
          const uint32_t ray = pts[k];
          auto fine = [&](const VoxelKey& key, const Eigen::Vector3f& u, float t_end) {
            const uint32_t id = cell_index.Find(key);
            if (id == VoxelMap::kEmpty) return;
            for (int side = 0; side < 2; ++side) {
              const int32_t c = cells[id].cluster[side];
              if (c < 0 || mark[c] == ray) continue;
              for (const Eigen::Vector3f& x : cells[id].pts[side]) {
                const Eigen::Vector3f w = x - o;
                const float t = w.dot(u);
                if (t < t_end && (w - t * u).squaredNorm() <= clear_sq) {
                  mark[c] = ray;
                  if (!ends_on(session.points[ray], side, c)) ++passes[c][s];
                  break;
                }
              }
            }
          };
          ForEachRayVoxel(o, session.points[ray], p, inv_voxel, inv_coarse, coarse, fine);
        }
      }
    }, std::min<int>(p.num_threads > 0 ? p.num_threads : 64, static_cast<int>(std::max<size_t>(1, num_scans))), /*min_per_thread=*/1);
  }
  const double horizon_s = p.horizon_s >= 0 ? p.horizon_s : std::max(0.0, in.session_start_s - in.prior_time_s);
  const double query_s = session_end_s + horizon_s;
  for (size_t c = 0; c < nc; ++c) {
    ClusterReport& rep = r.clusters[c];
    // The feature is this cluster's surface at its place. Every earlier sighting at the place is
    // an observation of it: the same surface (z = 1, a false detection only if another object
    // took exactly its pose: same_object_p_false), another surface there (z = 0: the feature was
    // not there then), space seen empty (z = 0).
    auto session_level = [&](double t, uint8_t z) {
      Observation o;
      o.time_s = t;
      o.z = z;
      o.p_miss = p.session_p_miss;
      o.p_false = p.session_p_false;
      return o;
    };
    auto sighting = [&](double t, bool same) {
      if (!same) {
        Observation o = session_level(t, 0);
        o.p_miss = p.different_object_p_miss;
        return o;
      }
      Observation o = session_level(t, 1);
      o.p_false = p.same_object_p_false;
      return o;
    };
    std::vector<Observation> obs;
    // The latest past session that saw this feature's place hold its surface moved: a sighting
    // sharing surface with this view (agreement >= same_object_overlap) that the motion tests
    // put off it. The feature seen now cannot have lived through it (a survival model has no
    // return), so it appeared after it, and sightings before it are of an earlier stay: an
    // object that comes and goes goes. Needed where a re-parked car comes back to within
    // centimetres of an earlier spot, or a partial view of an earlier stay cannot tell a shift
    // along its flank (development seed 14, vlp32c, labelled, session 3, with the prior's
    // sightings recorded (UpdateHistory): a car re-parked by 0.3-0.45 m each epoch matched
    // epochs 0 and 1, its epoch 2 view lay 0.7 m off, and it was kept at posterior 0.79; the
    // session's residue 0.079 without this rule, 0.042 with it). A sighting sharing no surface
    // with this view is no such evidence (views of one object from two sides).
    double moved_before_s = -std::numeric_limits<double>::infinity();
    KdTree3f tree(surface[c]);
    if (p.use_history && in.history != nullptr) {
      // Earlier sightings of this object: their centroid inside this cluster's footprint, this
      // cluster's centroid inside theirs (a partial view's centroid is off the object's, either
      // way round), or the two centroids within history_radius_m. A session cluster is this
      // session's view; a prior cluster's view and a remembered one are both older.
      const double lever_m = rep.in_prior ? 0.0 : lever[c];
      const Eigen::AlignedBox2f box = BoxOf(surface[c]);
      const float reach = std::max({p.history_radius_m, 0.5f * box.diagonal().norm(),
                                    0.5f * p.max_object_length_m});
      auto near = [&](const HistoryEntry& e) {
        const Eigen::Vector2f q = e.centroid_m.head<2>();
        if ((q - rep.centroid_m.head<2>()).norm() <= p.history_radius_m || box.contains(q)) return true;
        return !e.shape_m.empty() && BoxOf(e.shape_m).contains(rep.centroid_m.head<2>());
      };
      // Per past session one observation: the same surface if any sighting of it agrees, else
      // "not there" (another object, or the space seen empty). A sighting that shares no surface
      // with this view is compared again with the object as known so far: this view plus the
      // sightings that matched it, and their footprint (two partial views of one object from
      // opposite ends overlap a fuller one, not each other).
      const std::vector<HistoryEntry> entries = in.history->Entries(rep.centroid_m, reach, in.session_start_s - 1.0);
      struct Past {
        double time_s = 0.0;
        int z = -1;
        bool shapeless = false;
        bool moved = false;  // a sighting shared enough surface with this view and lay off it
        std::vector<const HistoryEntry*> unmatched;  // present, with a surface, not matching
      };
      std::vector<Past> past;
      std::vector<Eigen::Vector3f> known;  // this view + the sightings that matched it (once one did)
      for (size_t i = 0; i < entries.size();) {
        Past s;
        s.time_s = entries[i].time_s;
        size_t j = i;
        for (; j < entries.size() && entries[j].time_s == entries[i].time_s; ++j) {
          const HistoryEntry& e = entries[j];
          const bool is_near = near(e);
          if (is_near && !e.present) s.z = std::max(s.z, 0);
          if (!e.present) continue;
          if (e.shape_m.empty()) { s.shapeless |= is_near; continue; }
          float share = 0.0f;
          if (is_near && same_object(lever_m, between_views, tree, surface[c], e.shape_m, &share, nullptr)) {
            s.z = 1;
            if (known.empty()) known = surface[c];
            known.insert(known.end(), e.shape_m.begin(), e.shape_m.end());
            continue;
          }
          if (is_near) s.z = std::max(s.z, 0);
          if (is_near && share >= between_views.min_share) s.moved = true;
          s.unmatched.push_back(&e);
        }
        past.push_back(std::move(s));
        i = j;
      }
      if (!known.empty()) {
        const KdTree3f known_tree(known);
        const Eigen::AlignedBox2f known_box = BoxOf(known);
        for (Past& s : past)
          for (const HistoryEntry* e : s.unmatched)
            if (s.z != 1 && known_box.contains(e->centroid_m.head<2>()) &&
                same_object(lever_m, between_views, known_tree, known, e->shape_m, nullptr, nullptr))
              s.z = 1;
      }
      for (const Past& s : past) {
        if (s.z == 0 && s.moved) moved_before_s = std::max(moved_before_s, s.time_s);
        // Without a remembered surface a sighting says only "an object was here".
        if (s.z == 1) obs.push_back(sighting(s.time_s, true));
        else if (s.shapeless) obs.push_back(session_level(s.time_s, 1));
        else if (s.z == 0) obs.push_back(sighting(s.time_s, false));
        if (s.z >= 0 || s.shapeless) ++rep.history_entries;
      }
    }
    const int other = rep.associated;
    if (rep.history_entries == 0) {
      // No history: what the prior map holds at the place (prior_time_s) is the only past.
      if (rep.in_prior) obs.push_back(session_level(in.prior_time_s, 1));
      else if (other >= 0) obs.push_back(sighting(in.prior_time_s, same_as_associated[c]));
    } else if (!rep.in_prior && other >= 0 && same_as_associated[c]) {
      // The associated prior cluster is the same surface unmoved: the prior's session saw this
      // object. Its whole cluster is better evidence than the history's <= 512-point sample of it
      // (a 19-point partial view of a trailer can miss the sample and match the full cluster),
      // so it decides the prior's session: that session's observation becomes a sighting.
      bool replaced = false;
      for (Observation& o : obs)
        if (std::abs(o.time_s - in.prior_time_s) < 1.0) {
          o = sighting(o.time_s, true);
          replaced = true;
        }
      if (!replaced) obs.push_back(sighting(in.prior_time_s, true));
    }
    // A session cluster whose surface the prior map already holds (kept as static before, e.g.
    // structure whose labels are confused in this session) was there at prior_time_s.
    if (!rep.in_prior && !(other >= 0 && same_as_associated[c]) && held_by_prior[c] &&
        std::none_of(obs.begin(), obs.end(), [](const Observation& o) { return o.z == 1; }))
      obs.push_back(sighting(in.prior_time_s, true));
    // This session's scans: per-scan verdicts (hit / seen through / none).
    int last_hit = -1;
    std::vector<int> verdict(num_scans, -1);
    for (size_t s = 0; s < num_scans; ++s) {
      const int h = hits[c][s], ps = passes[c][s];
      if (h >= p.min_hits && h >= p.hit_ratio * (h + ps)) {
        verdict[s] = 1;
        last_hit = static_cast<int>(s);
        ++rep.scan_hits;
      } else if (ps >= p.min_passes && h < p.hit_ratio * (h + ps)) {
        verdict[s] = 0;
        ++rep.scan_passes;
      } else {
        ++rep.scan_none;
      }
    }
    // This session's verdict on the feature. A session cluster is there now; a prior cluster
    // whose place holds a session cluster is there when the surfaces agree (else another object
    // took its place); otherwise the scans decide (hits in more scans than passes).
    std::stable_sort(obs.begin(), obs.end(), [](const Observation& a, const Observation& b) { return a.time_s < b.time_s; });
    obs.erase(obs.begin(), std::find_if(obs.begin(), obs.end(), [&](const Observation& o) {
                return o.time_s >= moved_before_s + 1.0;  // history and prior times agree to 1 s
              }));
    const bool seen_before = std::any_of(obs.begin(), obs.end(), [](const Observation& o) { return o.z == 1; });
    if (rep.in_prior && other >= 0) {
      obs.push_back(sighting(in.session_start_s, same_as_associated[c]));
    } else if (rep.in_prior && has_scans && rep.scan_hits >= rep.scan_passes && rep.scan_hits > 0 &&
               !overlapping[c].empty()) {
      // The scans hit its voxels, and what they hit there is a session object that no
      // association paired with it (a re-parked car's centroid moves with it; a row of cars
      // makes one larger cluster). Hits in its voxels say "a surface is here", not "this
      // surface": the session object's surface around it decides, as for an associated pair (a
      // car re-parked 0.5 m along its bay puts its flanks into the same voxels).
      const Eigen::AlignedBox2f box = BoxOf(surface[c]);
      const Eigen::Vector2f grow = Eigen::Vector2f::Constant(p.association_gate_m);
      const Eigen::AlignedBox2f near_box(box.min() - grow, box.max() + grow);
      std::vector<Eigen::Vector3f> there;
      for (int32_t b : overlapping[c])
        for (const Eigen::Vector3f& x : surface[static_cast<size_t>(b)])
          if (near_box.contains(x.head<2>())) there.push_back(x);
      bool same = same_object(lever[c], between_views, tree, surface[c], there, nullptr, nullptr);
      if (!same && !offset_at(c).isZero())
        same = same_object(lever[c], between_views, tree, surface[c], shifted(std::move(there), offset_at(c)),
                           nullptr, nullptr);
      obs.push_back(sighting(in.session_start_s, same));
    } else if (has_scans && rep.scan_hits + rep.scan_passes > 0 &&
               (rep.scan_hits > 0 || rep.scan_passes >= p.dynamic_min_pass_scans)) {
      // "Seen empty" takes passes in dynamic_min_pass_scans scans, as the in-session free space
      // does: one scan's few rays past a far object's edge are no verdict on it (development
      // seed 8, hdl64e, session 2: a truck seen unmoved twice, glimpsed from 60-78 m by one scan,
      // 2 hits and 3 passes, was removed as "not there").
      Observation o = session_level(in.session_start_s, rep.scan_hits >= rep.scan_passes ? 1 : 0);
      if (o.z && seen_before) o.p_false = p.same_object_p_false;  // the surface matched earlier sightings
      obs.push_back(o);
    } else if (!has_scans && !rep.in_prior) {
      // Single-file session: no scans to observe with; its map holds the cluster.
      Observation o = session_level(in.session_start_s, 1);
      if (seen_before) o.p_false = p.same_object_p_false;
      obs.push_back(o);
    }
    // Left during the session: every scan after the last hit that saw its space empty, when the
    // first of them shows rays that ended on it now going through: it passes the object with at
    // least half the rays the last hit scan had on it (hits + passes), or with more than twice
    // that scan's passes (the box world's car driving off: 395 hits + 31 passes, then 3 + 164).
    // An object that merely drops out of view behind another keeps being passed only by the few
    // rays that skimmed its edges before (district s3: a 9 k-point vehicle seen unmoved in two
    // sessions, 31 hits + 18 passes, then 0 + 11, 10, 9 ..., was removed as "left").
    int trailing = 0, first_empty = -1;
    for (size_t s = static_cast<size_t>(last_hit + 1); last_hit >= 0 && s < num_scans; ++s)
      if (verdict[s] == 0) {
        ++trailing;
        if (first_empty < 0) first_empty = static_cast<int>(s);
      }
    const bool left = first_empty >= 0 && trailing >= p.min_trailing_passes &&
                      (passes[c][first_empty] >= 0.5 * (hits[c][last_hit] + passes[c][last_hit]) ||
                       passes[c][first_empty] > 2 * passes[c][last_hit]);
    // It was there at its last hit scan (the session-level verdict above may have said "not
    // there", hits in fewer scans than passes, and such a leading zero is dropped below).
    if (left) obs.push_back({scan_time(static_cast<size_t>(last_hit)), 1});
    // Each later scan that saw its space empty: rays now pass where it stood, which an object
    // still there does not allow (occlusion gives no passes), as reliable as a session verdict.
    for (size_t s = static_cast<size_t>(last_hit + 1); left && s < num_scans; ++s)
      if (verdict[s] == 0) {
        Observation o = session_level(scan_time(s), 0);
        o.p_false = -1.0;  // the model's
        obs.push_back(o);
      }
    std::stable_sort(obs.begin(), obs.end(), [](const Observation& a, const Observation& b) { return a.time_s < b.time_s; });
    // The feature appears at its first sighting; earlier "not there" evidence is about before it.
    size_t first = 0;
    while (first < obs.size() && obs[first].z == 0) ++first;
    obs.erase(obs.begin(), obs.begin() + static_cast<std::ptrdiff_t>(first));
    // A cluster whose majority class is not a candidate class was selected for its uncertain
    // labels: its class says little, use the model for uncertain clusters.
    // So was a cluster found by its shape alone (no labels): a generic movable object. One
    // seen to leave during the session has shown a hazard of seconds, whatever its class says
    // (a car's days would make the departure near impossible and outweigh what was seen, above
    // all at a map's first session, where no time has passed since the prior): the model of a
    // moving object.
    const ClassPersistence model =
        left ? p.class_model(semantic::kMovingCar)
        : !clusters[c].geometric &&
                (IsCandidateClass(rep.semantic_class, p) || rep.semantic_class == semantic::kUnlabeled)
            ? p.class_model(rep.semantic_class)
            : p.uncertain_model;
    const double own_time = rep.in_prior ? in.prior_time_s : in.session_start_s;
    const double appear = obs.empty() ? own_time : obs.front().time_s;
    rep.posterior = SurvivalPosterior(obs, appear, query_s, model);
    rep.observations = std::move(obs);
  }
  r.time_observations_s = Seconds(t0);

  // ---- 6. factor graph (eq. 15-17) and MPE ----
  t0 = Clock::now();
  std::vector<double> posterior(nc);
  std::vector<int32_t> partner(nc, -1);
  for (size_t c = 0; c < nc; ++c) {
    posterior[c] = r.clusters[c].posterior;
    // Coupled only where the identity test found the same object (DecodeClusterStates).
    // Development seed 3, vlp32c, unlabelled, session 2: a prior cluster holding two cars that
    // stood in one bay in epochs 0 and 1 (posterior 0.31, epoch 2 showing another object there)
    // was kept through its association with that other object (posterior 0.80); parked + moving
    // residue 0.127 coupled, 0.052 not.
    if (c < num_prior_clusters && same_as_associated[c]) partner[c] = r.clusters[c].associated;
  }
  MAPKEEP_ASSIGN_OR_RETURN(MaxProductResult mpe, DecodeClusterStates(posterior, partner, p));
  r.inference_exact = mpe.exact;
  for (size_t c = 0; c < nc; ++c) {
    r.clusters[c].mpe_state = mpe.assignment[c];
    if (mpe.assignment[c] == 1) continue;
    auto& keep = clusters[c].in_prior ? r.prior_keep : r.session_keep;
    auto& reason = clusters[c].in_prior ? r.prior_reason : r.session_reason;
    for (uint32_t i : clusters[c].points) {
      keep[i] = 0;
      reason[i] = static_cast<uint8_t>(RemovalReason::kQuasiStatic);
    }
    (clusters[c].in_prior ? r.prior_quasi_static_points : r.session_quasi_static_points) += clusters[c].points.size();
  }
  // Confidently movable session points in no cluster: a moving object's smear (see params),
  // unless the lifelong map (prior) or a remembered surface holds the spot (a parked car seen
  // before from afar: a few returns that never made a cluster) or a kept cluster is near.
  if (p.remove_isolated_movable && !session_smooth.empty() && !session.confidence.empty()) {
    constexpr float kHeld = 0.15f, kShapeHeld = 0.2f, kShapeReach = 3.0f;
    std::vector<uint32_t> isolated;
    for (uint32_t i : session_cand)
      if (r.session_cluster[i] < 0 && r.session_keep[i] && session.confidence[i] >= p.low_confidence &&
          IsCandidateClass(session_smooth[i], p))
        isolated.push_back(i);
    // Any prior point within kHeld of q, read from the prior's 1 m cells (held_by_prior's): a
    // KD-tree of the whole prior for these few queries took longer than all of them.
    const VoxelGrouping* pg = isolated.empty() || prior.empty() ? nullptr : &cells_of(prior_cells, prior);
    auto held_by_prior_point = [&](const Eigen::Vector3f& q) {
      return pg != nullptr &&
             for_each_in_cells(*pg, ToVoxelKey(q - Eigen::Vector3f::Constant(kHeld), 1.0f / kCell_m),
                               ToVoxelKey(q + Eigen::Vector3f::Constant(kHeld), 1.0f / kCell_m), [&](uint32_t i) {
                                 return (prior.points[i] - q).squaredNorm() < kHeld * kHeld;  // (as AnyWithin)
                               });
    };
    auto on_remembered_surface = [&](const Eigen::Vector3f& q) {
      if (!p.use_history || in.history == nullptr) return false;
      for (const HistoryEntry& e : in.history->Entries(q, kShapeReach, in.session_start_s - 1.0)) {
        if (!e.present) continue;
        for (const Eigen::Vector3f& x : e.shape_m)
          if ((x - q).squaredNorm() <= kShapeHeld * kShapeHeld) return true;
      }
      return false;
    };
    // ... or a session cluster kept as static lies within a car's length: the sparse far side
    // of an object that is staying.
    constexpr float kKeptReach = 2.0f;
    std::vector<Eigen::Vector3f> kept_pts;
    for (size_t c = num_prior_clusters; c < nc && !isolated.empty(); ++c)
      if (r.clusters[c].mpe_state == 1)
        for (uint32_t i : clusters[c].points) kept_pts.push_back(session.points[i]);
    const KdTree3f kept_tree(kept_pts);
    // ... or, in a map's first session (no prior map, no history: nothing else can vouch for
    // a sparse return), another scan of the session hit the same spot (a candidate point of
    // another scan within the clustering radius): a static object is hit from every scan that
    // sees it, at the same place. Far objects are sparse for the sensor, not for moving: their
    // points are spaced by the beam and azimuth steps at their range (a VLP-32C's 0.8 deg at
    // 40 m: 0.56 m, above DBSCAN's eps), so they never make a cluster (town seed 12: the prior
    // session's cleaning dropped 108 of a never-moving container's 116 points as isolated, and
    // the next session, with nothing of it in the prior, took the container for new). Not
    // with a prior: the prior and the history vouch for such returns there (above), and objects
    // moving back and forth on a lane pass one spot in several scans (campus s1 5 %: DA
    // 0.9931 -> 0.9874 when applied to every session).
    const bool first_session = prior.empty() && (!p.use_history || in.history == nullptr || in.history->num_entries() == 0);
    std::vector<Eigen::Vector3f> cand_pts;
    std::vector<uint32_t> cand_scan;
    if (has_scans && first_session)
      for (uint32_t i : session_cand) {
        cand_pts.push_back(session.points[i]);
        cand_scan.push_back(session.scan_index[i]);
      }
    const KdTree3f cand_tree(cand_pts);
    auto hit_by_another_scan = [&](uint32_t i, std::vector<std::pair<uint32_t, float>>& near) {
      if (!has_scans || !first_session) return false;
      near.clear();
      cand_tree.Radius(session.points[i], p.dbscan.eps_m, near);
      for (const auto& [j, d2] : near)
        if (cand_scan[j] != session.scan_index[i]) return true;
      return false;
    };
    std::vector<uint8_t> remove(isolated.size(), 0);
    ParallelFor(isolated.size(), [&](size_t b, size_t e) {
      std::vector<std::pair<uint32_t, float>> near;
      for (size_t k = b; k < e; ++k) {
        const Eigen::Vector3f& q = session.points[isolated[k]];
        remove[k] = !held_by_prior_point(q) && !on_remembered_surface(q) &&
                    !kept_tree.AnyWithin(q, kKeptReach) && !hit_by_another_scan(isolated[k], near);
      }
    }, p.num_threads);
    for (size_t k = 0; k < isolated.size(); ++k) {
      if (!remove[k]) continue;
      r.session_keep[isolated[k]] = 0;
      r.session_reason[isolated[k]] = static_cast<uint8_t>(RemovalReason::kIsolatedMovable);
      ++r.num_isolated_movable;
    }
  }
  // Free-space verdicts on a staying object: a session cluster kept as static was hit through the
  // session, so the voxels of its surface that rays grazed more often than they hit it (edges,
  // roofs seen at a shallow angle) are the same object, not something that moved. Points flagged
  // by free space are restored where they connect (steps <= restore_dynamic_radius_m through
  // flagged points) to a kept cluster inside its footprint (ObjectFootprint: the oriented
  // rectangle of its points, grown by half that radius; a car driving past a parked one comes
  // within the radius but stays outside it) and its height range, unless their label is a moving
  // class or another candidate class (a walker brushing past a parked car).
  if (p.restore_dynamic_radius_m > 0 && r.num_dynamic_free_space > 0) {
    const float rad = p.restore_dynamic_radius_m;
    std::vector<uint32_t> flagged;
    for (size_t i = 0; i < session.size(); ++i)
      if (r.session_reason[i] == static_cast<uint8_t>(RemovalReason::kDynamicFreeSpace)) flagged.push_back(static_cast<uint32_t>(i));
    for (size_t c = num_prior_clusters; c < nc; ++c) {
      if (r.clusters[c].mpe_state != 1) continue;
      std::vector<Eigen::Vector3f> members;
      float z_lo = std::numeric_limits<float>::max(), z_hi = -z_lo;
      for (uint32_t i : clusters[c].points) {
        members.push_back(session.points[i]);
        z_lo = std::min(z_lo, session.points[i].z());
        z_hi = std::max(z_hi, session.points[i].z());
      }
      const ObjectFootprint foot(members, 0.5f * rad);
      std::vector<uint32_t> inside;
      for (uint32_t i : flagged) {
        const Eigen::Vector3f& q = session.points[i];
        if (r.session_keep[i] || q.z() < z_lo - rad || q.z() > z_hi + rad || !foot.Contains(q)) continue;
        if (session.has_label()) {
          const uint16_t l = session.label[i];
          if (semantic::IsMovingClass(l) || (IsCandidateClass(l, p) && l != clusters[c].semantic_class)) continue;
        }
        inside.push_back(i);
      }
      if (inside.empty()) continue;
      // Breadth-first from the flagged points next to the cluster, through the flagged points.
      std::vector<Eigen::Vector3f> inside_pts;
      for (uint32_t i : inside) inside_pts.push_back(session.points[i]);
      const KdTree3f cluster_tree(members), inside_tree(inside_pts);
      std::vector<uint8_t> taken(inside.size(), 0);
      std::vector<uint32_t> queue;
      for (size_t k = 0; k < inside.size(); ++k)
        if (cluster_tree.AnyWithin(inside_pts[k], rad)) {
          taken[k] = 1;
          queue.push_back(static_cast<uint32_t>(k));
        }
      std::vector<std::pair<uint32_t, float>> near;
      for (size_t head = 0; head < queue.size(); ++head) {
        near.clear();
        inside_tree.Radius(inside_pts[queue[head]], rad, near);
        for (const auto& [k, d2] : near)
          if (!taken[k]) {
            taken[k] = 1;
            queue.push_back(k);
          }
      }
      for (uint32_t k : queue) {
        r.session_keep[inside[k]] = 1;
        r.session_reason[inside[k]] = static_cast<uint8_t>(RemovalReason::kKept);
      }
      r.num_dynamic_free_space -= queue.size();
      r.num_restored_dynamic += queue.size();
    }
  }
  r.time_inference_s = Seconds(t0);
  r.static_prior = prior.Filter(r.prior_keep);
  r.static_session = session.Filter(r.session_keep);
  if (!prior.has_label() && !r.prior_labels.empty()) r.static_prior.label.clear();
  return r;
}

namespace {

// PCA of the points `near` (indices into pts, as KdTree3f::Radius returns them): eigenvalues
// ascending, eigenvector 0 the normal; their mean in *mean when given.
Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> NeighbourhoodPca(const std::vector<Eigen::Vector3f>& pts,
                                                               const std::vector<std::pair<uint32_t, float>>& near,
                                                               Eigen::Vector3d* mean_out) {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& [j, d2] : near) mean += pts[j].cast<double>();
  mean /= static_cast<double>(near.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& [j, d2] : near) {
    const Eigen::Vector3d x = pts[j].cast<double>() - mean;
    cov += x * x.transpose();
  }
  if (mean_out) *mean_out = mean;
  return Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(cov);
}

// The plane through pts' points within radius_m of q (tree over pts; `near` is scratch): its
// unit normal and a point on it. False where there is none: fewer than 3 neighbours, or
// neighbours on one scan line (a plane needs two spread directions).
bool LocalPlane(const std::vector<Eigen::Vector3f>& pts, const KdTree3f& tree, const Eigen::Vector3f& q,
                float radius_m, std::vector<std::pair<uint32_t, float>>& near, Eigen::Vector3d* normal,
                Eigen::Vector3d* point) {
  near.clear();
  tree.Radius(q, radius_m, near);
  if (near.size() < 3) return false;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig = NeighbourhoodPca(pts, near, point);
  if (eig.eigenvalues()(1) <= 0.05 * eig.eigenvalues()(2)) return false;
  *normal = eig.eigenvectors().col(0);
  return true;
}

// The translation (each axis within +-max_offset_m) that best puts `moved` on the planes of
// `fixed` (LocalPlane within plane_radius_m, as SurfaceAgreement fits them): Gauss-Newton on the
// point-to-plane residuals, directions no plane constrains left at 0.
Eigen::Vector3f RegistrationOffset(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                                   const KdTree3f& fixed_tree, float plane_radius_m, float max_offset_m) {
  const std::vector<Eigen::Vector3f> pts = EvenlyThinned(moved, 1024);
  // A direction is moved only when at least kMinPlanes points constrain it (H's eigenvalue is
  // their count, the normals being unit): its offset is then a mean of that many residuals, the
  // range noise (0.02 m) averaged to a few millimetres; a facade's three points among a
  // thousand on the ground would otherwise set the horizontal offset alone.
  constexpr double kMinPlanes = 10.0;
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  std::vector<std::pair<uint32_t, float>> near;
  for (int it = 0; it < 5; ++it) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    Eigen::Vector3d n, mean;
    for (const Eigen::Vector3f& q0 : pts) {
      const Eigen::Vector3f q = q0 + t.cast<float>();
      if (!LocalPlane(fixed, fixed_tree, q, plane_radius_m, near, &n, &mean)) continue;
      const double r = n.dot(q.cast<double>() - mean);
      if (std::abs(r) > 2.0 * max_offset_m) continue;  // another surface, not this one offset
      H += n * n.transpose();
      g += n * r;
    }
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(H);
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();
    for (int k = 0; k < 3; ++k) {
      const double l = eig.eigenvalues()(k);
      if (l >= kMinPlanes) delta -= eig.eigenvectors().col(k) * (eig.eigenvectors().col(k).dot(g) / l);
    }
    t = (t + delta).cwiseMax(-max_offset_m).cwiseMin(max_offset_m);
    if (delta.norm() < 1e-4) break;
  }
  return t.cast<float>();
}

}  // namespace

double SurfaceAgreement(const std::vector<Eigen::Vector3f>& a, const std::vector<Eigen::Vector3f>& b,
                        const KdTree3f& b_tree, float distance_m, float plane_radius_m) {
  if (a.empty() || b.empty()) return 0.0;
  std::vector<std::pair<uint32_t, float>> near;
  size_t on = 0;
  Eigen::Vector3d n, mean;
  for (const Eigen::Vector3f& q : a) {
    if (plane_radius_m > 0 && LocalPlane(b, b_tree, q, plane_radius_m, near, &n, &mean)) {
      on += std::abs(n.dot(q.cast<double>() - mean)) <= distance_m;
      continue;
    }
    uint32_t j;
    float d2;
    on += b_tree.NearestWithin(q, distance_m * distance_m, &j, &d2);
  }
  return static_cast<double>(on) / static_cast<double>(a.size());
}

double SurfaceDisplacement(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                           float max_correspondence_m, int iterations, const KdTree3f* fixed_tree) {
  if (moved.empty() || fixed.empty()) return 0.0;
  const std::vector<Eigen::Vector3f> pts = EvenlyThinned(moved, 256);  // the motion needs no more
  std::optional<KdTree3f> own_tree;
  const KdTree3f& tree = fixed_tree ? *fixed_tree : own_tree.emplace(fixed);
  const float max_sq = max_correspondence_m * max_correspondence_m;
  Eigen::Matrix2d R = Eigen::Matrix2d::Identity();
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
  std::vector<std::pair<Eigen::Vector2d, Eigen::Vector2d>> pairs;
  for (int it = 0; it < iterations; ++it) {
    pairs.clear();
    for (const Eigen::Vector3f& q : pts) {
      const Eigen::Vector2d xy = R * q.head<2>().cast<double>() + t;
      const Eigen::Vector3f cur(static_cast<float>(xy.x()), static_cast<float>(xy.y()), q.z());
      uint32_t j;
      float d2;
      if (tree.NearestWithin(cur, max_sq, &j, &d2)) pairs.emplace_back(q.head<2>().cast<double>(), fixed[j].head<2>().cast<double>());
    }
    if (pairs.size() < 3) break;
    Eigen::Vector2d ma = Eigen::Vector2d::Zero(), mb = Eigen::Vector2d::Zero();
    for (const auto& [a, b] : pairs) { ma += a; mb += b; }
    ma /= static_cast<double>(pairs.size());
    mb /= static_cast<double>(pairs.size());
    double sxx = 0, sxy = 0;  // 2-D Procrustes: yaw = atan2(sum cross, sum dot)
    for (const auto& [a, b] : pairs) {
      const Eigen::Vector2d da = a - ma, db = b - mb;
      sxx += da.dot(db);
      sxy += da.x() * db.y() - da.y() * db.x();
    }
    const double yaw = std::atan2(sxy, sxx);
    Eigen::Matrix2d Rn;
    Rn << std::cos(yaw), -std::sin(yaw), std::sin(yaw), std::cos(yaw);
    const Eigen::Vector2d tn = mb - Rn * ma;
    const bool done = (tn - t).norm() < 1e-4 && (Rn - R).norm() < 1e-5;
    R = Rn;
    t = tn;
    if (done) break;
  }
  double sum = 0;
  for (const Eigen::Vector3f& q : pts) {
    const Eigen::Vector2d a = q.head<2>().cast<double>();
    sum += (R * a + t - a).squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(pts.size()));
}

SurfaceMotion EstimateSurfaceMotion(const std::vector<Eigen::Vector3f>& moved, const std::vector<Eigen::Vector3f>& fixed,
                                    float max_correspondence_m, int iterations, double noise_floor_m,
                                    const KdTree3f* fixed_tree, double registration_sigma_m) {
  SurfaceMotion m;
  if (moved.empty() || fixed.empty()) return m;
  constexpr float kNormalRadius = 0.3f, kHuber = 0.05f;
  const std::vector<Eigen::Vector3f> pts = EvenlyThinned(moved, 512);  // the motion needs no more
  // Horizontal normals of fixed's vertical planes (zero: no plane there, or a horizontal one:
  // roofs and hoods say nothing about motion on the ground).
  std::optional<KdTree3f> own_tree;
  const KdTree3f& tree = fixed_tree ? *fixed_tree : own_tree.emplace(fixed);
  std::vector<Eigen::Vector2d> normal(fixed.size(), Eigen::Vector2d::Zero());
  std::vector<uint8_t> normal_done(fixed.size(), 0);
  std::vector<std::pair<uint32_t, float>> near;
  auto normal_of = [&](uint32_t j) -> Eigen::Vector2d {
    if (normal_done[j]) return normal[j];
    normal_done[j] = 1;
    near.clear();
    tree.Radius(fixed[j], kNormalRadius, near);
    if (near.size() < 5) return normal[j];
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig = NeighbourhoodPca(fixed, near, nullptr);
    const Eigen::Vector3d ev = eig.eigenvalues();
    const Eigen::Vector3d n = eig.eigenvectors().col(0);
    if (ev(1) > 0.05 * ev(2) && ev(0) < 0.16 * ev(1) && n.head<2>().norm() > 0.7)
      normal[j] = n.head<2>().normalized();
    return normal[j];
  };
  // Point-to-plane Gauss-Newton on (yaw about moved's centroid, tx, ty), from the identity.
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  for (const Eigen::Vector3f& q : pts) c += q.head<2>().cast<double>();
  c /= static_cast<double>(pts.size());
  double yaw = 0;
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
  auto apply = [&](const Eigen::Vector3f& q, double a, const Eigen::Vector2d& tt) -> Eigen::Vector2d {
    const Eigen::Vector2d d = q.head<2>().cast<double>() - c;
    return Eigen::Vector2d(std::cos(a) * d.x() - std::sin(a) * d.y(), std::sin(a) * d.x() + std::cos(a) * d.y()) + c + tt;
  };
  const float max_sq = max_correspondence_m * max_correspondence_m;
  Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
  double sum_w = 0, sum_wr2 = 0;
  for (int it = 0; it < iterations; ++it) {
    Eigen::Matrix3d Hi = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    double sw = 0, swr2 = 0;
    size_t used = 0;
    for (const Eigen::Vector3f& q : pts) {
      const Eigen::Vector2d xy = apply(q, yaw, t);
      uint32_t j;
      float d2;
      if (!tree.NearestWithin(Eigen::Vector3f(static_cast<float>(xy.x()), static_cast<float>(xy.y()), q.z()), max_sq, &j, &d2)) continue;
      const Eigen::Vector2d n = normal_of(j);
      if (n.isZero()) continue;
      const double r = n.dot(xy - fixed[j].head<2>().cast<double>());
      const Eigen::Vector2d arm = xy - c - t;  // d(xy)/d(yaw) = perp(arm)
      const Eigen::Vector3d J(n.y() * arm.x() - n.x() * arm.y(), n.x(), n.y());
      const double w = std::abs(r) <= kHuber ? 1.0 : kHuber / std::abs(r);
      Hi += w * J * J.transpose();
      g += w * J * r;
      sw += w;
      swr2 += w * r * r;
      ++used;
    }
    if (used < SurfaceMotion::kMinConstraints) {
      if (it == 0) return SurfaceMotion{0.0, 0.0, used};  // no planes to measure with
      break;  // the motion left the planes: keep the last estimate
    }
    H = Hi;
    sum_w = sw;
    sum_wr2 = swr2;
    m.constraints = used;
    // Pseudo-inverse: a direction no plane constrains (one face seen) stays where it is.
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(H);
    const double top = eig.eigenvalues()(2);
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();
    for (int k = 0; k < 3; ++k) {
      const double l = eig.eigenvalues()(k);
      if (l > 1e-3 * top) delta -= eig.eigenvectors().col(k) * (eig.eigenvectors().col(k).dot(g) / l);
    }
    yaw += delta(0);
    t += delta.tail<2>();
    if (delta.tail<2>().norm() < 1e-5 && std::abs(delta(0)) < 1e-6) break;
  }
  double sum = 0;
  for (const Eigen::Vector3f& q : pts) sum += (apply(q, yaw, t) - q.head<2>().cast<double>()).squaredNorm();
  m.shift_m = std::sqrt(sum / static_cast<double>(pts.size()));
  // Squared Mahalanobis norm of the motion in the constrained directions V (eigenvectors of H
  // with eigenvalues L) under the covariance sigma^2 H^-1 of the estimate plus the frames'
  // registration offset R = diag(0, r^2, r^2): y^T (sigma^2 L^-1 + V^T R V)^-1 y, y = V^T x.
  const double sigma2 = std::max(noise_floor_m * noise_floor_m, sum_wr2 / std::max(1.0, sum_w - 3.0));
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(H);
  const Eigen::Vector3d x(yaw, t.x(), t.y());
  int dirs[3];  // the constrained directions
  int nd = 0;
  for (int k = 0; k < 3; ++k)
    if (eig.eigenvalues()(k) > 1e-3 * eig.eigenvalues()(2)) dirs[nd++] = k;
  if (nd > 0) {
    // At most 3 x 3: stack storage (this runs for every pair of views compared).
    using MatN = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, 3, 3>;
    using Mat3N = Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, 3>;
    using VecN = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 3, 1>;
    Mat3N V(3, nd);
    VecN inv_l(nd);
    for (int j = 0; j < nd; ++j) {
      V.col(j) = eig.eigenvectors().col(dirs[j]);
      inv_l(j) = 1.0 / eig.eigenvalues()(dirs[j]);
    }
    const Eigen::Vector3d r_diag(0.0, registration_sigma_m * registration_sigma_m,
                                 registration_sigma_m * registration_sigma_m);
    const MatN C = MatN((sigma2 * inv_l).asDiagonal()) + V.transpose() * r_diag.asDiagonal() * V;
    const VecN y = V.transpose() * x;
    m.significance = y.dot(C.ldlt().solve(y));
  }
  return m;
}

double HeadingLeverSigma(const PersistenceInput& in, const Eigen::Vector2f& pivot_xy, const Eigen::Vector3f& where) {
  if (in.T_map_scan.empty()) return 0.0;
  return static_cast<double>((where.head<2>() - pivot_xy).norm()) * in.registration_sigma_deg * M_PI / 180.0;
}

bool SameObjectUnmoved(const std::vector<Eigen::Vector3f>& mine, const KdTree3f& mine_tree,
                       const std::vector<Eigen::Vector3f>& other, const AgreementTest& t,
                       const PersistenceParams& p, double registration_sigma_m, float* overlap, float* shift,
                       double lever_sigma_m) {
  if (mine.empty() || other.empty()) {
    if (overlap) *overlap = 0.0f;
    return false;
  }
  const KdTree3f other_tree(other);
  // Surface agreement: the larger of the two one-sided shares of points on the other set's
  // surface (two sightings from different viewpoints see different parts of one object; one
  // view's surface lies on the other's where they overlap).
  const double a = std::max(SurfaceAgreement(other, mine, mine_tree, t.distance_m, t.plane_radius_m),
                            SurfaceAgreement(mine, other, other_tree, t.distance_m, t.plane_radius_m));
  if (overlap) *overlap = static_cast<float>(a);
  if (a < t.min_share) return false;
  // Neither has to move to lie on the other (the smaller of the two ICP displacements: a
  // partial view can drag one direction).
  const double d = std::min(SurfaceDisplacement(other, mine, 0.5f, 20, &mine_tree),
                            SurfaceDisplacement(mine, other, 0.5f, 20, &other_tree));
  if (shift) *shift = static_cast<float>(d);
  // The ICP also sees the offset between the two views' frames: each session is registered with
  // its own error, and an unmoved object's views are that error apart (as the plane motion
  // below counts it). The offset's norm, its axes N(0, sigma^2), is Rayleigh: it exceeds
  // sqrt(-2 ln 0.001) = 3.72 sigma with probability 0.001, the 0.999 of shift_significance_chi2.
  // That allowance and the ICP's own tolerance (max_object_shift_m, measured with exact frames)
  // are independent, so they add in quadrature; with exact frames (sigma 0) the test is as
  // before. Only where the plane motion below, which counts the registration, has the density
  // to see a motion: it then decides. Development seed 1, hdl64e, labelled, session 3
  // (registered 0.050 m / 0.088 deg off): a long-parked van (truth object 188) seen from far in
  // sessions 1 and 2 and from close in 3 lay 0.11 m from both earlier views (true poses:
  // 0.002 m), ICP 0.086 / 0.108 m against max_object_shift_m 0.1, and its close view, 5,839
  // points, went as "another object".
  constexpr double kRayleigh999 = 3.72;  // sqrt(-2 ln 0.001), rounded as measured
  const double registration_allowance_m = kRayleigh999 * registration_sigma_m;
  if (d >= std::hypot(p.max_object_shift_m, registration_allowance_m)) return false;
  // Moved a little (re-parked a few cm off, or another object of nearly the same shape in the
  // same spot): where one view has enough points on the other's vertical planes, the
  // point-to-plane motion tells it; of two such directions the one with the smaller shift (a
  // partial view drags the other).
  const SurfaceMotion m1 = EstimateSurfaceMotion(other, mine, 0.4f, 20, 0.02, &mine_tree, registration_sigma_m),
                      m2 = EstimateSurfaceMotion(mine, other, 0.4f, 20, 0.02, &other_tree, registration_sigma_m);
  // Dense on both sides: the planes a view is moved onto are fitted to the other view, and a
  // sparse partial view's planes (a few scan lines of a far trailer) give a dense view's
  // points many constraints and a significant false motion (town seed 12: a trailer's
  // 1 058-point prior view against its 78-point session view, 0.08 m "moved").
  const size_t dense = static_cast<size_t>(p.min_shift_constraints);
  const bool dense1 = m1.constraints >= dense && mine.size() >= dense,
             dense2 = m2.constraints >= dense && other.size() >= dense;
  // Sparse on both sides: no plane motion to tell registration from motion, and the ICP's
  // shift stands alone, held to max_object_shift_m (development seed 1, vlp32c, unlabelled:
  // with the allowance for sparse views as well, the parked residue of sessions 2 and 3 rose
  // 0.135 -> 0.142 and 0.364 -> 0.368, nothing else changed), in quadrature with the heading
  // error's lever arm alone (and within the limit above): where the session was, its
  // registration is as good as the limit was set with; far from it, where sparse views come
  // from, the views drift apart (development seed
  // 9, hdl64e, labelled, session 2: a long-parked truck 78 m from the scans, 31 points, offset
  // 0.105 m by the registration, ICP 0.117 m, went as "another object").
  if (!dense1 && !dense2) return d < std::hypot(p.max_object_shift_m, kRayleigh999 * lever_sigma_m);
  // A motion must be seen both ways: of the two estimates the one with the smaller shift
  // decides, the other one too when it has an estimate at all but fewer constraints (its
  // significance is then lower). Either direction can claim a false motion on a partial view:
  // moved onto the other's planes, a few scan lines slide along what constrains them badly
  // (SurfaceMotionTest.AMotionMustBeSeenBothWays); and with "dense" alone a count crossing
  // min_shift_constraints flips the verdict (held-out town 103, vlp32c, s3: a long-parked
  // car's 2,169-point prior view against 179 session points, 98 constraints and 0.039 m one
  // way, 101 and 0.150 m the other).
  auto usable = [](const SurfaceMotion& e) { return e.constraints >= SurfaceMotion::kMinConstraints; };
  const SurfaceMotion& m = !usable(m2) ? m1 : !usable(m1) ? m2 : m1.shift_m <= m2.shift_m ? m1 : m2;
  if (shift) *shift = static_cast<float>(std::max(d, m.shift_m));
  // Both estimates must see a motion: the plane fit refines a small one that the point-to-point
  // ICP sees short (campus s7: ICP 0.067 m for a 0.07 m re-park), but on curved surfaces (a
  // bin's cylinder, 0.3 m radius, the planes' own scale) it claims motions alone (town seed 11,
  // hdl64e: an unmoved bin seen twice, ICP 0.022 m, planes 0.078 m at significance 20).
  return !(m.shift_m >= p.min_object_shift_m && d >= p.min_object_shift_m &&
           m.significance > p.shift_significance_chi2);
}

Result<MaxProductResult> DecodeClusterStates(const std::vector<double>& posterior, const std::vector<int32_t>& same_as,
                                             const PersistenceParams& p) {
  if (same_as.size() != posterior.size())
    return Status::InvalidArgument("DecodeClusterStates: " + std::to_string(posterior.size()) + " posteriors but " +
                                   std::to_string(same_as.size()) + " partner entries");
  FactorGraph graph;
  for (size_t c = 0; c < posterior.size(); ++c) {
    graph.AddVariable(2);
    const double q = std::clamp(posterior[c], 1e-9, 1.0 - 1e-9);
    MAPKEEP_RETURN_IF_ERROR(graph.AddFactor({static_cast<int>(c)}, {1.0 - q, q}).status());
  }
  for (size_t c = 0; c < same_as.size(); ++c) {
    const int32_t b = same_as[c];
    if (b < 0) continue;
    if (static_cast<size_t>(b) >= posterior.size() || static_cast<size_t>(b) == c)
      return Status::InvalidArgument("DecodeClusterStates: cluster " + std::to_string(c) + " paired with " +
                                     std::to_string(b) + " of " + std::to_string(posterior.size()));
    if (static_cast<size_t>(b) < c && same_as[static_cast<size_t>(b)] == static_cast<int32_t>(c)) continue;  // once a pair
    MAPKEEP_RETURN_IF_ERROR(
        graph.AddFactor({static_cast<int>(c), static_cast<int>(b)}, {p.beta, p.gamma, p.gamma, p.beta}).status());
  }
  return RunMaxProduct(graph, p.inference);
}

void UpdateHistory(const PersistenceInput& in, const PersistenceResult& r, PersistenceHistory& history) {
  std::vector<std::vector<Eigen::Vector3f>> members(r.clusters.size());
  for (size_t i = 0; i < r.session_cluster.size(); ++i)
    if (r.session_cluster[i] >= 0) members[r.session_cluster[i]].push_back(in.session_map->points[i]);
  // Without an input history (or an empty one) nothing has recorded the prior's own sightings (a
  // prior given as a session directory or a map file): its objects were there at prior_time_s.
  // Without them an object seen unmoved in the prior and in this session enters the next session
  // seen once (development seed 7, hdl64e, unlabelled, sessions 2 and 3: a persistent vehicle
  // kept 0.95).
  const bool record_prior = (in.history == nullptr || in.history->num_entries() == 0) && in.prior_map != nullptr &&
                            in.prior_time_s < in.session_start_s;
  if (record_prior)
    for (size_t i = 0; i < r.prior_cluster.size(); ++i)
      if (r.prior_cluster[i] >= 0) members[r.prior_cluster[i]].push_back(in.prior_map->points[i]);
  auto shape_of = [](std::vector<Eigen::Vector3f>&& points) {
    // The cluster's points on 0.1 m voxels, evenly thinned to the cap.
    PointCloud cloud;
    cloud.points = std::move(points);
    return EvenlyThinned(VoxelDownsample(cloud, kShapeVoxel).points, HistoryEntry::kMaxShapePoints);
  };
  for (const ClusterReport& c : r.clusters) {
    HistoryEntry e;
    e.centroid_m = c.centroid_m;
    e.semantic_class = c.semantic_class;
    if (!c.in_prior) {
      e.time_s = in.session_start_s;
      e.present = 1;
      e.shape_m = shape_of(std::move(members[c.id]));
      history.Add(e);
      continue;
    }
    if (record_prior) {
      HistoryEntry seen = e;
      seen.time_s = in.prior_time_s;
      seen.present = 1;
      seen.shape_m = shape_of(std::move(members[c.id]));
      history.Add(seen);
    }
    if (c.associated < 0 && c.scan_passes > c.scan_hits) {
      e.time_s = in.session_start_s;  // the session saw its space empty
      e.present = 0;
      history.Add(e);
    }
  }
}

}  // namespace mapkeep::persistence
