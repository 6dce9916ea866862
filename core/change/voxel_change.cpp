#include "core/change/voxel_change.h"

#include <algorithm>
#include <bitset>
#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>

#include "core/common/kdtree.h"
#include "core/common/parallel.h"
#include "core/common/semantic.h"

namespace mapkeep::change {

const char* CoexistPolicyName(CoexistPolicy p) {
  switch (p) {
    case CoexistPolicy::kKeepPrior: return "keep_prior";
    case CoexistPolicy::kKeepSession: return "keep_session";
    case CoexistPolicy::kMergeByDensity: return "merge_by_density";
  }
  return "?";
}

Result<CoexistPolicy> ParseCoexistPolicy(const std::string& name) {
  if (name == "keep_prior") return CoexistPolicy::kKeepPrior;
  if (name == "keep_session") return CoexistPolicy::kKeepSession;
  if (name == "merge_by_density") return CoexistPolicy::kMergeByDensity;
  return Status::InvalidArgument("unknown co-existing policy '" + name +
                                 "' (expected keep_prior, keep_session or merge_by_density)");
}

namespace {

Status CheckParams(const VoxelChangeParams& p) {
  if (!(p.voxel_size_m > 0.0f)) return Status::InvalidArgument("change: voxel_size_m must be > 0");
  if (!(p.tau_d_m >= 0.0f)) return Status::InvalidArgument("change: tau_d_m must be >= 0");
  if (!(p.absent_distance_m >= p.tau_d_m))
    return Status::InvalidArgument("change: absent_distance_m must be >= tau_d_m");
  if (!(p.tau_normal_cos >= 0.0f && p.tau_normal_cos <= 1.0f))
    return Status::InvalidArgument("change: tau_normal_cos must lie in [0, 1]");
  if (p.merge_subdivisions < 1 || p.merge_subdivisions > 8)
    return Status::InvalidArgument("change: merge_subdivisions must lie in [1, 8]");
  if (p.min_through < 1) return Status::InvalidArgument("change: min_through must be >= 1");
  if (!(p.through_over_hit >= 0.0f)) return Status::InvalidArgument("change: through_over_hit must be >= 0");
  if (p.completion_min_obsolete < 1) return Status::InvalidArgument("change: completion_min_obsolete must be >= 1");
  if (!(p.completion_max_unchanged >= 0.0f))
    return Status::InvalidArgument("change: completion_max_unchanged must be >= 0");
  if (!(p.min_observed_fraction >= 0.0f && p.min_observed_fraction <= 1.0f))
    return Status::InvalidArgument("change: min_observed_fraction must lie in [0, 1]");
  return Status::Ok();
}

// One direction of VI.B: A[v] for the voxels of `query` that are in the overlap, against all
// voxels of `reference`.
// With all_voxels, A is computed for every voxel of `query` (the overlap only gates classes).
// With `band`, the voxels left unchanged for want of evidence: a reference voxel between tau_d
// and absent_distance_m, no normal or label change (another surface near, not this one).
void CompareGrids(const SemanticVoxelGrid& query, const std::vector<uint8_t>& in_overlap,
                  const SemanticVoxelGrid& reference, const VoxelChangeParams& p,
                  std::vector<uint8_t>& A, bool all_voxels = false, std::vector<uint8_t>* band = nullptr) {
  A.assign(query.size(), 0);
  if (band) band->assign(query.size(), 0);
  if (query.size() == 0) return;
  if (reference.size() == 0) {
    for (size_t v = 0; v < query.size(); ++v) A[v] = all_voxels ? 1 : in_overlap[v];
    return;
  }
  KdTree3f tree(reference.centroids);
  const float tau_d2 = p.tau_d_m * p.tau_d_m;
  const float absent2 = p.absent_distance_m * p.absent_distance_m;
  ParallelFor(
      query.size(),
      [&](size_t b, size_t e) {
        for (size_t v = b; v < e; ++v) {
          if (!all_voxels && !in_overlap[v]) continue;
          uint32_t r = 0;
          float d2 = 0;
          // Nothing within the larger of the two distances: farther than both (below).
          if (!tree.NearestWithin(query.centroids[v], std::max(tau_d2, absent2), &r, &d2))
            d2 = std::numeric_limits<float>::infinity();
          if (d2 <= tau_d2) continue;
          if (d2 > absent2) {
            A[v] = 1;
            continue;
          }
          const Eigen::Vector3f& nq = query.normals[v];
          const Eigen::Vector3f& nr = reference.normals[r];
          const bool normals_defined = !nq.isZero() && !nr.isZero();
          const bool normal_change = normals_defined && std::abs(nq.dot(nr)) < p.tau_normal_cos;
          const uint16_t lq = query.labels[v], lr = reference.labels[r];
          const bool same_ground = p.ground_labels_equal && semantic::IsGroundClass(lq) && semantic::IsGroundClass(lr);
          const bool label_change = p.use_labels && lq != 0 && lr != 0 && lq != lr && !same_ground;
          if (normal_change || label_change) A[v] = 1;
          else if (band) (*band)[v] = 1;
        }
      },
      p.num_threads);
}

void Classify(const std::vector<uint8_t>& in_overlap, const std::vector<uint8_t>& A,
              ChangeClass outside, ChangeClass changed, std::vector<uint8_t>& cls,
              ClassCounts& counts) {
  cls.resize(A.size());
  counts.fill(0);
  for (size_t v = 0; v < A.size(); ++v) {
    const ChangeClass c = !in_overlap[v] ? outside : (A[v] ? changed : ChangeClass::kCoExisting);
    cls[v] = static_cast<uint8_t>(c);
    ++counts[static_cast<size_t>(c)];
  }
}

// Step 5's per-point rule inside an obsolete voxel: a point goes unless it was seen as a surface
// at least as often as seen through.
bool RemovedBySight(const SightTally& t) { return t.through > t.hit || t.hit == 0; }

// Step 6 (object completion, see the header).
void CompleteObjects(const PointCloud& prior, const ScanViews& views, const VoxelChangeParams& p,
                     VoxelChangeResult& r) {
  const SemanticVoxelGrid& g = r.prior_grid;
  auto eligible_label = [](uint16_t l) {
    return !(l != 0 && (semantic::IsGroundClass(l) || semantic::IsMovableClass(l) || l == semantic::kVegetation));
  };
  auto eligible = [&](size_t v) { return eligible_label(g.labels[v]); };
  const bool point_labels = prior.label.size() == prior.size();
  std::vector<uint8_t> visited(g.size(), 0), touched(g.size(), 0);
  std::vector<uint32_t> members, stack;
  std::vector<uint32_t> touched_list;
  for (size_t seed = 0; seed < g.size(); ++seed) {
    if (r.prior_sight[seed] != 1 || visited[seed] || !eligible(seed)) continue;
    members.clear();
    touched_list.clear();
    stack.assign(1, static_cast<uint32_t>(seed));
    visited[seed] = 1;
    size_t obsolete = 0, unchanged = 0;
    while (!stack.empty()) {
      const uint32_t v = stack.back();
      stack.pop_back();
      members.push_back(v);
      const VoxelKey& k = g.key(v);
      for (int dx = -1; dx <= 1; ++dx)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dz = -1; dz <= 1; ++dz) {
            if (dx == 0 && dy == 0 && dz == 0) continue;
            const uint32_t u = g.groups.index.Find(VoxelKey{k.x + dx, k.y + dy, k.z + dz});
            if (u == VoxelMap::kEmpty || !eligible(u)) continue;
            if (r.prior_sight[u] == 1) {
              if (!visited[u]) {
                visited[u] = 1;
                stack.push_back(u);
              }
              continue;
            }
            if (touched[u]) continue;  // each neighbour counted once per component
            touched[u] = 1;
            touched_list.push_back(u);
            (r.prior_sight[u] == 2 ? obsolete : unchanged) += 1;
          }
    }
    for (uint32_t u : touched_list) touched[u] = 0;
    if (obsolete < static_cast<size_t>(p.completion_min_obsolete) ||
        static_cast<float>(unchanged) > p.completion_max_unchanged * static_cast<float>(obsolete))
      continue;
    for (uint32_t v : members) {
      r.prior_sight[v] = 3;
      r.A_prior[v] = 1;
      r.prior_in_overlap[v] = 1;
      ++r.voxels_completed;
      for (uint32_t k = g.groups.offsets[v]; k < g.groups.offsets[v + 1]; ++k) {
        const uint32_t i = g.groups.order[k];
        // The voxel's vote made it eligible; its ground (or canopy, or car) points stay all the
        // same: the terrain at a demolished wall's foot shares the wall's voxels.
        if (point_labels && !eligible_label(prior.label[i])) continue;
        r.prior_point_removed[i] = RemovedBySight(views.Look(prior.points[i], g.normals[v]));
      }
    }
    ++r.objects_completed;
  }
}

// Ground-like voxels among those flagged in `want`: flat (normal within 45 deg of vertical, or
// none; a wall's foot is not ground) and within kGroundBand of the ground near it, the lowest
// voxel of the columns within kGroundRadius (a roof is the lowest voxel of its own column: the
// ground under a shed or a car is hidden).
constexpr float kGroundBand = 0.5f;
std::vector<uint8_t> GroundLikeVoxels(const SemanticVoxelGrid& g, const std::vector<uint8_t>& want) {
  VoxelMap column_min(g.size() / 4 + 16);
  std::vector<float> col_min_z;
  for (size_t v = 0; v < g.size(); ++v) {
    const VoxelKey k = g.key(v);
    const uint32_t id = column_min.Insert({k.x, k.y, 0}, static_cast<uint32_t>(col_min_z.size()));
    if (id == col_min_z.size()) col_min_z.push_back(g.centroids[v].z());
    col_min_z[id] = std::min(col_min_z[id], g.centroids[v].z());
  }
  // 2 m: half the width of the widest thing a sensor on the street sees the roof of (a van, a
  // container, a shed), so its roof's neighbourhood reaches the ground beside it.
  constexpr float kGroundRadius = 2.0f;
  const int ground_cells = static_cast<int>(std::ceil(kGroundRadius / g.voxel_size_m));
  std::vector<uint8_t> out(g.size(), 0);
  for (size_t v = 0; v < g.size(); ++v) {
    if (!want[v]) continue;
    const Eigen::Vector3f& n = g.normals[v];
    if (!(n.isZero() || std::abs(n.z()) >= 0.7f)) continue;
    const VoxelKey k = g.key(v);
    float ground = std::numeric_limits<float>::infinity();
    for (int dy = -ground_cells; dy <= ground_cells; ++dy)
      for (int dx = -ground_cells; dx <= ground_cells; ++dx) {
        const uint32_t c = column_min.Find({k.x + dx, k.y + dy, 0});
        if (c != VoxelMap::kEmpty) ground = std::min(ground, col_min_z[c]);
      }
    out[v] = g.centroids[v].z() <= ground + kGroundBand;
  }
  return out;
}

// Connected sets among the voxels `cand` of g (cand_index: key -> position in cand), voxels
// within `reach` voxels of each other linked (1: 26-connected): the set id of each, ids
// 0..*num_sets-1 in the order of their first voxel in cand.
std::vector<int32_t> ConnectedSets(const SemanticVoxelGrid& g, const std::vector<uint32_t>& cand,
                                   const VoxelMap& cand_index, size_t* num_sets, int reach = 1) {
  std::vector<int32_t> set_of(cand.size(), -1);
  std::vector<uint32_t> stack;
  int32_t count = 0;
  for (size_t s0 = 0; s0 < cand.size(); ++s0) {
    if (set_of[s0] >= 0) continue;
    const int32_t id = count++;
    set_of[s0] = id;
    stack.assign(1, static_cast<uint32_t>(s0));
    while (!stack.empty()) {
      const VoxelKey key = g.key(cand[stack.back()]);
      stack.pop_back();
      for (int dz = -reach; dz <= reach; ++dz)
        for (int dy = -reach; dy <= reach; ++dy)
          for (int dx = -reach; dx <= reach; ++dx) {
            const uint32_t n = cand_index.Find({key.x + dx, key.y + dy, key.z + dz});
            if (n == VoxelMap::kEmpty || set_of[n] >= 0) continue;
            set_of[n] = id;
            stack.push_back(n);
          }
    }
  }
  *num_sets = static_cast<size_t>(count);
  return set_of;
}

// Connected sets (within two voxels) of obsolete prior voxels and their xy extent: what a removal
// exposes is the ground it stood on, inside that extent (a house's floor behind its front
// wall), not the ground far behind a pole or a canopy voxel gone. A set that rises above the
// sensor (TallSets) may have been seen by one face only (a house from its street): its floor
// then reaches behind that face further than the face's own extent, and FootprintCovers takes
// it as deep as the seen face is long (the square is the one assumption needing no size of
// its own; a deeper floor stays newly explored beyond it).
struct ObsoleteSets {
  std::vector<int32_t> set_of;  // per prior voxel, -1 = not obsolete
  std::vector<Eigen::AlignedBox2f> box;
  // Per set: highest voxel centroid, and the oriented extent of its voxels in xy (major axis,
  // [min, max] along it and along the minor axis, relative to the centre).
  std::vector<float> top_z;
  std::vector<Eigen::Vector2f> centre, major;
  std::vector<Eigen::Vector4f> extent;  // major min, major max, minor min, minor max
  // Inside the set's footprint taken as deep as the seen face is long: within its major
  // extent, and along the minor axis until the footprint is that deep, past what was seen of it
  // (a set seen at a corner shows its depth), on the side `side` (+1: towards +minor, -1:
  // towards -minor, 0: either).
  bool FootprintCovers(size_t set, const Eigen::Vector3f& p, float grow_m, int side) const {
    const Eigen::Vector2f d = p.head<2>() - centre[set];
    const float a = d.dot(major[set]), b = d.dot(Minor(set));
    const Eigen::Vector4f& x = extent[set];
    const float more = std::max(0.0f, (x[1] - x[0]) - (x[3] - x[2]));
    const float lo = side > 0 ? x[2] : x[2] - more, hi = side < 0 ? x[3] : x[3] + more;
    return a >= x[0] - grow_m && a <= x[1] + grow_m && b >= lo - grow_m && b <= hi + grow_m;
  }
  Eigen::Vector2f Minor(size_t set) const { return {-major[set].y(), major[set].x()}; }
  // Within the set's extent along its axes (the walls' where they agree), grown by grow_m.
  bool Covers(size_t set, const Eigen::Vector3f& p, float grow_m) const {
    const Eigen::Vector2f c = p.head<2>();
    if (!((box[set].min().array() - grow_m <= c.array()).all() && (c.array() <= box[set].max().array() + grow_m).all()))
      return false;
    const Eigen::Vector2f d = c - centre[set];
    const float a = d.dot(major[set]), b = d.dot(Minor(set));
    const Eigen::Vector4f& x = extent[set];
    return a >= x[0] - grow_m && a <= x[1] + grow_m && b >= x[2] - grow_m && b <= x[3] + grow_m;
  }
  bool AnyCovers(const Eigen::Vector3f& p, float grow_m) const {
    for (size_t k = 0; k < box.size(); ++k)
      if (Covers(k, p, grow_m)) return true;
    return false;
  }
};

ObsoleteSets FindObsoleteSets(const VoxelChangeResult& r) {
  const SemanticVoxelGrid& pg = r.prior_grid;
  const auto obsolete = static_cast<uint8_t>(ChangeClass::kObsolete);
  ObsoleteSets out;
  out.set_of.assign(pg.size(), -1);
  std::vector<uint32_t> cand;
  VoxelMap cand_index(1024);
  for (size_t v = 0; v < pg.size(); ++v)
    if (r.prior_class[v] == obsolete) {
      cand_index.Insert(pg.key(v), static_cast<uint32_t>(cand.size()));
      cand.push_back(static_cast<uint32_t>(v));
    }
  // Two voxels: across a one-voxel gap. The faces of one house often meet at a corner whose
  // voxels the comparison keeps (a neighbour's wall, a tree, the ground share them); as two
  // sets each face's footprint is a guess, as one the corner spans its floor (development seed
  // 1, session 2: delta recall 0.69 -> 0.95).
  constexpr int kReach = 2;
  size_t num_sets = 0;
  const std::vector<int32_t> set_of_cand = ConnectedSets(pg, cand, cand_index, &num_sets, kReach);
  std::vector<std::vector<uint32_t>> members_of(num_sets);
  for (size_t k = 0; k < cand.size(); ++k) {
    out.set_of[cand[k]] = set_of_cand[k];
    members_of[static_cast<size_t>(set_of_cand[k])].push_back(cand[k]);
  }
  out.box.resize(num_sets);
  for (size_t id = 0; id < num_sets; ++id) {
    const std::vector<uint32_t>& members = members_of[id];
    for (uint32_t u : members) out.box[id].extend(pg.centroids[u].head<2>());
    Eigen::Vector2f c = Eigen::Vector2f::Zero();
    float top = -std::numeric_limits<float>::infinity();
    for (uint32_t u : members) {
      c += pg.centroids[u].head<2>();
      top = std::max(top, pg.centroids[u].z());
    }
    c /= static_cast<float>(members.size());
    Eigen::Matrix2f cov = Eigen::Matrix2f::Zero();
    for (uint32_t u : members) {
      const Eigen::Vector2f d = pg.centroids[u].head<2>() - c;
      cov += d * d.transpose();
    }
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2f> es(cov);
    Eigen::Vector2f ax = es.eigenvectors().col(1);
    // Walls meet at right angles: where the set's wall voxels agree on one direction modulo
    // 90 deg (their normals' azimuth x 4, averaged), its axes are the walls'. The centroids' major
    // axis runs along the diagonal of a corner seen from both streets, and an extent taken
    // along it spans ground the thing never stood on.
    double c4 = 0.0, s4 = 0.0, w4 = 0.0;
    for (uint32_t u : members) {
      const Eigen::Vector3f& n = pg.normals[u];
      if (n.isZero() || std::abs(n.z()) > 0.5f) continue;  // a wall: normal within 30 deg of level
      const double phi = 4.0 * std::atan2(n.y(), n.x()), w = pg.count(u);
      c4 += w * std::cos(phi);
      s4 += w * std::sin(phi);
      w4 += w;
    }
    if (w4 > 0 && std::hypot(c4, s4) > 0.5 * w4) {  // agreeing walls (random: ~0)
      const double theta = 0.25 * std::atan2(s4, c4);
      const Eigen::Vector2f a(static_cast<float>(std::cos(theta)), static_cast<float>(std::sin(theta)));
      const Eigen::Vector2f b(-a.y(), a.x());
      float spread_a = 0.0f, spread_b = 0.0f;  // the longer side is the major axis
      for (uint32_t u : members) {
        const Eigen::Vector2f d = pg.centroids[u].head<2>() - c;
        spread_a += d.dot(a) * d.dot(a);
        spread_b += d.dot(b) * d.dot(b);
      }
      ax = spread_a >= spread_b ? a : b;
    }
    const Eigen::Vector2f mi(-ax.y(), ax.x());
    const float h = 0.5f * pg.voxel_size_m;  // a voxel's own half width
    Eigen::Vector4f ext(std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity(),
                        std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity());
    for (uint32_t u : members) {
      const Eigen::Vector2f d = pg.centroids[u].head<2>() - c;
      ext[0] = std::min(ext[0], d.dot(ax) - h);
      ext[1] = std::max(ext[1], d.dot(ax) + h);
      ext[2] = std::min(ext[2], d.dot(mi) - h);
      ext[3] = std::max(ext[3], d.dot(mi) + h);
    }
    out.top_z.push_back(top);
    out.centre.push_back(c);
    out.major.push_back(ax);
    out.extent.push_back(ext);
  }
  return out;
}

// Per obsolete set: does it rise above the sensor (its highest voxel above the origin of the
// scan nearest to it)? Only such a thing hides everything behind it from a sensor; what stands
// lower casts a shadow of finite length, and other sensor positions see the ground beyond it.
// `origin_tree` is over `origins`.
std::vector<uint8_t> TallSets(const ObsoleteSets& sets, const std::vector<Eigen::Vector3f>& origins,
                              const KdTree3f& origin_tree) {
  std::vector<uint8_t> tall(sets.box.size(), 0);
  if (origins.empty()) return tall;
  for (size_t k = 0; k < tall.size(); ++k) {
    uint32_t j = 0;
    float d2 = 0;
    const Eigen::Vector3f c(sets.centre[k].x(), sets.centre[k].y(), sets.top_z[k]);
    tall[k] = origin_tree.Nearest(c, &j, &d2) && sets.top_z[k] > origins[j].z();
  }
  return tall;
}

// Step 7: session voxels the comparison calls new become newly explored unless, for one voxel
// of their 26-connected set, the prior holds surface just behind it along the sight line from
// the nearest scan (VoxelChangeParams::emerging_behind_m). Returns the voxels moved.
size_t RequirePriorBehind(const PointCloud& prior, const ScanViews& views, const VoxelChangeParams& p,
                          const std::vector<uint8_t>& A_all, VoxelChangeResult& r) {
  const SemanticVoxelGrid& g = r.session_grid;
  // New ground is emerging only where the prior saw something standing on it (a column of the
  // prior reaching more than kGroundBand above it: a demolished house, a container taken away)
  // or where it lies in a removal's footprint, also outside the prior's footprint (A_all: the
  // comparison's verdict everywhere; the prior's map holds the removed walls, not the floor
  // behind them). Otherwise it is ground the prior's rays never reached, and it does not link
  // the things standing on it.
  const std::vector<uint8_t> ground_like = GroundLikeVoxels(g, A_all);
  const ObsoleteSets sets = FindObsoleteSets(r);
  const std::vector<Eigen::Vector3f> origins = views.Origins();
  const KdTree3f origin_tree(origins);
  const std::vector<uint8_t> tall = TallSets(sets, origins, origin_tree);
  // Which side of a tall set its floor lies on: the side where the prior holds less surface
  // within the footprint's depth (the prior saw the face from the other side, whose ground it
  // holds). With both sides, the unseen ground in front of a face seen from afar became
  // "emerging" too (development seed 3 hdl64e session 2: delta precision 0.41 -> 0.20); a side
  // chosen by the session's nearest scan lost recall where the session passed behind.
  std::vector<uint32_t> tall_ids;  // usually a handful: exposed() below tries each
  std::vector<int> floor_side(tall.size(), 0);
  for (size_t k = 0; k < tall.size(); ++k) {
    if (!tall[k]) continue;
    tall_ids.push_back(static_cast<uint32_t>(k));
    const Eigen::Vector4f& x = sets.extent[k];
    const float len = x[1] - x[0];
    size_t plus = 0, minus = 0;
    for (const Eigen::Vector3f& q : r.prior_grid.centroids) {
      const Eigen::Vector2f d = q.head<2>() - sets.centre[k];
      const float a = d.dot(sets.major[k]), b = d.dot(sets.Minor(k));
      if (a < x[0] || a > x[1]) continue;
      plus += b > x[3] && b <= x[3] + len;
      minus += b < x[2] && b >= x[2] - len;
    }
    floor_side[k] = plus < minus ? 1 : plus > minus ? -1 : 0;
  }
  auto exposed = [&](const Eigen::Vector3f& c) {
    if (sets.AnyCovers(c, g.voxel_size_m)) return true;
    for (uint32_t k : tall_ids)
      if (sets.FootprintCovers(k, c, g.voxel_size_m, floor_side[k])) return true;
    return false;
  };
  const float inv_voxel = 1.0f / g.voxel_size_m;
  VoxelMap prior_column(prior.size() / 8 + 16);
  std::vector<float> prior_col_max_z;
  for (const auto& q : prior.points) {
    const VoxelKey k = ToVoxelKey(q, inv_voxel);
    const uint32_t id = prior_column.Insert({k.x, k.y, 0}, static_cast<uint32_t>(prior_col_max_z.size()));
    if (id == prior_col_max_z.size()) prior_col_max_z.push_back(q.z());
    prior_col_max_z[id] = std::max(prior_col_max_z[id], q.z());
  }
  size_t moved = 0;
  std::vector<uint32_t> cand;
  VoxelMap cand_index(1024);
  for (size_t v = 0; v < g.size(); ++v) {
    if (!r.session_in_overlap[v] && A_all[v] && ground_like[v] && exposed(g.centroids[v])) {
      r.session_in_overlap[v] = 1;  // the floor of a removal, where the prior saw its walls
      r.A_session[v] = 1;
      ++r.emerging_exposed;
      continue;
    }
    if (!r.session_in_overlap[v] || !r.A_session[v]) continue;
    const VoxelKey k = g.key(v);
    const float z = g.centroids[v].z();
    if (ground_like[v]) {
      const uint32_t pc = prior_column.Find({k.x, k.y, 0});
      // ... or where it lies within a removal's extent (a demolished house's floor, whose
      // roof the prior never saw: its column held nothing).
      if ((pc == VoxelMap::kEmpty || prior_col_max_z[pc] <= z + kGroundBand) && !exposed(g.centroids[v])) {
        r.session_in_overlap[v] = 0;  // newly explored ground
        ++moved;
      }
      continue;
    }
    cand_index.Insert(k, static_cast<uint32_t>(cand.size()));
    cand.push_back(static_cast<uint32_t>(v));
  }
  if (cand.empty()) return moved;
  constexpr float kCell = 0.25f, kStep = 0.1f;  // prior occupancy; 3x3x3 cells ~ 0.4 m of the line
  const float inv = 1.0f / kCell;
  VoxelMap occupied(prior.size() / 4 + 16);
  for (const auto& q : prior.points) occupied.Insert(ToVoxelKey(q, inv), 0);
  std::vector<uint8_t> behind(cand.size(), 0);
  ParallelFor(cand.size(), [&](size_t b, size_t e) {
    for (size_t k = b; k < e; ++k) {
      const Eigen::Vector3f c = g.centroids[cand[k]];
      const size_t want = static_cast<size_t>(std::clamp(p.emerging_origins, 1, 64));
      uint32_t near[64];
      float near_d2[64];
      const size_t found = origin_tree.Knn(c, want, near, near_d2);
      for (size_t n = 0; n < found; ++n) {
        const uint32_t j = near[n];
        const float dist = (c - origins[j]).norm();
        if (!(dist > 0)) continue;
        const Eigen::Vector3f u = (c - origins[j]) / dist;
        // Behind it (what it now hides) or just in front of it (what stood before it and is
        // gone: boards taken off a facade, a house demolished before what it hid).
        for (float t = -p.emerging_behind_m; t <= p.emerging_behind_m && !behind[k]; t += kStep) {
          if (std::abs(t) < 0.5f * g.voxel_size_m + kCell || t < 1.0f - dist) continue;
          const VoxelKey key = ToVoxelKey(c + t * u, inv);
          for (int dz = -1; dz <= 1 && !behind[k]; ++dz)
            for (int dy = -1; dy <= 1 && !behind[k]; ++dy)
              for (int dx = -1; dx <= 1 && !behind[k]; ++dx)
                if (occupied.Find({key.x + dx, key.y + dy, key.z + dz}) != VoxelMap::kEmpty) behind[k] = 1;
        }
        if (behind[k]) break;
      }
    }
  }, p.num_threads);
  // Connected sets: one voxel with the prior behind it makes the whole set emerging.
  size_t num_sets = 0;
  const std::vector<int32_t> set_of = ConnectedSets(g, cand, cand_index, &num_sets);
  std::vector<uint8_t> set_behind(num_sets, 0);
  for (size_t k = 0; k < cand.size(); ++k) set_behind[set_of[k]] |= behind[k];
  for (size_t k = 0; k < cand.size(); ++k)
    if (!set_behind[set_of[k]]) {
      r.session_in_overlap[cand[k]] = 0;  // newly explored
      ++moved;
    }
  return moved;
}

// A prior beam that passed within through_radius_m of a session point p says p's space was free
// only where the session's surface at p also spans the point c where the beam crossed p's plane:
// a beam passing a thing's edge (a facade's corner, a wall's top) comes that close to the points
// along the edge without meeting the surface there. The surface spans c when a session point of
// p's plane (within 2 x through_radius_m of it: range noise and the voxel normal's fit) lies
// beyond c seen from p, at least half a through radius on and within 60 deg of the direction
// p -> c, in the voxels around c. A beam that crossed the plane within half a through radius of
// p went through p itself. No normal: no plane to cross, the beam counts.
bool SurfaceSpansCrossing(const SemanticVoxelGrid& g, const PointCloud& session, const Eigen::Vector3f& p,
                          const Eigen::Vector3f& n, const SightBeam& beam, float through_radius_m) {
  if (n.isZero() || through_radius_m <= 0 || g.voxel_size_m <= 0) return true;
  const float dn = beam.dir.dot(n);
  if (std::abs(dn) < 1e-3f) return false;  // along the plane: crosses it nowhere near p
  const Eigen::Vector3f c = beam.origin + (n.dot(p - beam.origin) / dn) * beam.dir;
  Eigen::Vector3f u = c - p;
  u -= n * n.dot(u);
  const float length = u.norm();
  const float near_m = 0.5f * through_radius_m, plane_m = 2.0f * through_radius_m;
  if (length < near_m) return true;
  u /= length;
  const float tan60 = 1.7320508f;
  const VoxelKey k = ToVoxelKey(c, 1.0f / g.voxel_size_m);
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const uint32_t id = g.groups.index.Find({k.x + dx, k.y + dy, k.z + dz});
        if (id == VoxelMap::kEmpty) continue;
        for (uint32_t j = g.groups.offsets[id]; j < g.groups.offsets[id + 1]; ++j) {
          const Eigen::Vector3f& q = session.points[g.groups.order[j]];
          if (std::abs(n.dot(q - p)) > plane_m) continue;
          Eigen::Vector3f w = q - c;
          w -= n * n.dot(w);
          const float along = w.dot(u);
          if (along < near_m) continue;
          if ((w - along * u).norm() <= tan60 * along) return true;
        }
      }
  return false;
}

// Step 7 with the prior's own sight lines (a prior that is a session of scans): a session voxel
// the comparison calls new is emerging only where the prior's beams reached its space — one went
// through it (free space then) or ended in it (another surface then) — or where what hid it from
// the prior is obsolete now (ground that a demolished house or a container taken away exposes:
// the prior's return in front of it lies in an obsolete prior voxel). Anything else is surface
// the prior never reached: newly explored (issue 21). Returns the voxels moved.
size_t RequirePriorSight(const PointCloud& session, const ScanViews& prior_views, const VoxelChangeParams& params,
                         const std::vector<uint8_t>& A_all, VoxelChangeResult& r) {
  const int num_threads = params.num_threads;
  const SemanticVoxelGrid& g = r.session_grid;
  const SemanticVoxelGrid& pg = r.prior_grid;
  const float inv_prior = pg.voxel_size_m > 0 ? 1.0f / pg.voxel_size_m : 0.0f;
  const auto obsolete = static_cast<uint8_t>(ChangeClass::kObsolete);
  // want: new voxels in the prior's footprint, to confirm; outside: new ground beyond it, which
  // only a removal in front of it (exposed) makes emerging, as its floor.
  std::vector<uint8_t> want(g.size(), 0), outside(g.size(), 0);
  for (size_t v = 0; v < g.size(); ++v) {
    want[v] = r.session_in_overlap[v] && r.A_session[v];
    outside[v] = !r.session_in_overlap[v] && A_all[v];
  }
  const std::vector<uint8_t> ground_like = GroundLikeVoxels(g, A_all);
  std::vector<uint8_t> exposed_outside(g.size(), 0);
  const ObsoleteSets sets = FindObsoleteSets(r);
  const float reach_m = pg.voxel_size_m;  // the extent grown by a voxel: the walls' own voxels
  const std::vector<Eigen::Vector3f> prior_origins = prior_views.Origins();
  const std::vector<uint8_t> tall = TallSets(sets, prior_origins, KdTree3f(prior_origins));
  std::vector<uint8_t> first_reached(g.size(), 0), seen_free(g.size(), 0), hidden(g.size(), 0), by_object(g.size(), 0);
  std::vector<uint8_t> asked(g.size(), 0);  // the voxels the loop below looks at
  for (size_t v = 0; v < g.size(); ++v) asked[v] = want[v] || (outside[v] && ground_like[v]);
  const std::vector<Eigen::Vector3f> sight_n =
      SightNormals(g, session, params.min_points_for_normal, num_threads, &asked);
  const float through_radius_m = prior_views.params().through_radius_m;
  ParallelFor(g.size(), [&](size_t b, size_t e) {
    std::vector<Eigen::Vector3f> occluders;
    std::vector<SightBeam> beams;
    for (size_t v = b; v < e; ++v) {
      if (!asked[v]) continue;
      occluders.clear();
      // Was the space free? Asked at each of the voxel's points: a beam must pass within
      // through_radius_m of the point asked, and beam rows leave most pixels of a range image
      // empty, so the centroid alone misses the beams that crossed a container's face. Grazing
      // beams (below ScanViewParams::min_incidence_deg to the voxel's surface) say nothing, for
      // every surface: a beam running along a facade the prior never reached passes within
      // through_radius_m of its new face (development seeds 1-5, sessions 2 / 3: delta
      // precision 0.637 -> 0.669 / 0.662 -> 0.706, recall unchanged; session 1 0.674 -> 0.667,
      // F1 better in 10 of 20, worse in 9). The beams that skim a new
      // container's top no longer count; the ones through its faces do, and the object rule
      // below takes the top with them. The surface's normal is its neighbourhood's where the
      // voxel holds too few points for its own (SightNormals: a far facade's voxels hold one or
      // two returns, and without a normal no beam is grazing).
      const Eigen::Vector3f& n = sight_n[v];
      bool reached = false;
      uint32_t occluded = 0;
      for (uint32_t k = g.groups.offsets[v]; k < g.groups.offsets[v + 1] && !reached; ++k) {
        const Eigen::Vector3f& p = session.points[g.groups.order[k]];
        beams.clear();
        const SightTally t = prior_views.Look(p, n, &occluders, want[v] ? &beams : nullptr);
        for (size_t j = 0; j < beams.size() && !reached; ++j)
          reached = SurfaceSpansCrossing(g, session, p, n, beams[j], through_radius_m);
        occluded += t.occluded;
      }
      if (reached) seen_free[v] = 1;
      else if (occluded > 0) hidden[v] = 1;  // a prior beam toward it stopped in front of it
      // Exposed: ground only, within the removed set's extent (or footprint, for a set above
      // the sensor). The ground a removed house or container stood on is new surface; a facade
      // behind boards taken off, or a wall behind a container taken away, stood there before,
      // hidden: surface first reached.
      // The occluding return is where the pixel's nearest return fell: within a voxel of it.
      for (size_t o = 0; o < occluders.size() && !reached && inv_prior > 0 && ground_like[v]; ++o) {
        const VoxelKey k = ToVoxelKey(occluders[o], inv_prior);
        for (int dz = -1; dz <= 1 && !reached; ++dz)
          for (int dy = -1; dy <= 1 && !reached; ++dy)
            for (int dx = -1; dx <= 1 && !reached; ++dx) {
              const uint32_t id = pg.groups.index.Find({k.x + dx, k.y + dy, k.z + dz});
              if (id == VoxelMap::kEmpty || r.prior_class[id] != obsolete) continue;
              const size_t set = static_cast<size_t>(sets.set_of[id]);
              reached = sets.Covers(set, g.centroids[v], reach_m) ||
                        (tall[set] && sets.FootprintCovers(set, g.centroids[v], reach_m, 0));
            }
      }
      // The floor of a removal also where what hid it from the prior was not the removed thing
      // (a car parked in front then, gone from the static prior): new ground within a removed
      // set's extent, as the map rule has it (RequirePriorBehind). Dev seeds 1-5: delta recall
      // better in 37 of 60 sessions, worse in none; precision 0.005 lower on average.
      if (!reached && ground_like[v]) reached = sets.AnyCovers(g.centroids[v], reach_m);
      if (outside[v]) {
        exposed_outside[v] = reached;
        continue;
      }
      first_reached[v] = !reached;
    }
  }, num_threads, 64);
  {
    // The unit that appears is the object: a connected set of new voxels standing above the
    // ground (26-connected; new ground does not link what stands on it) is emerging when a
    // prior beam went through the space of one of them. Beam rows far apart pass within
    // through_radius_m of few of a new shed's points, most of its voxels none. A voxel toward
    // which a prior beam stopped in front of it (hidden) stays out: a facade first reached
    // that touches something the prior's beams crossed (development seeds 1-5: with it taken
    // too, delta F1 worse in 15 of 20 first sessions; without the set rule, dev seed 3's new
    // shed was 30% reported, with it 59%).
    VoxelMap index(1024);
    std::vector<uint32_t> cand;
    for (size_t v = 0; v < g.size(); ++v)
      if (want[v] && !ground_like[v]) {
        index.Insert(g.key(v), static_cast<uint32_t>(cand.size()));
        cand.push_back(static_cast<uint32_t>(v));
      }
    size_t num_sets = 0;
    const std::vector<int32_t> set_of = ConnectedSets(g, cand, index, &num_sets);
    std::vector<uint8_t> any_free(num_sets, 0);
    for (size_t k = 0; k < cand.size(); ++k) any_free[set_of[k]] |= seen_free[cand[k]];
    for (size_t k = 0; k < cand.size(); ++k) {
      const uint32_t v = cand[k];
      if (any_free[set_of[k]] && !seen_free[v] && first_reached[v] && !hidden[v]) {
        first_reached[v] = 0;
        by_object[v] = 1;
      }
    }
  }
  size_t moved = 0;
  for (size_t v = 0; v < g.size(); ++v) {
    if (exposed_outside[v]) {
      r.session_in_overlap[v] = 1;  // the floor of a removal the prior saw the face of
      r.A_session[v] = 1;
      ++r.emerging_exposed;
      continue;
    }
    if (first_reached[v]) {
      r.session_in_overlap[v] = 0;  // newly explored
      ++moved;
    } else if (want[v]) {
      ++(seen_free[v] ? r.emerging_seen_free : by_object[v] ? r.emerging_by_object : r.emerging_exposed);
    }
  }
  return moved;
}

}  // namespace

Result<VoxelChangeResult> DetectVoxelChanges(const PointCloud& prior_static_map,
                                             const PointCloud& session_static_map,
                                             const ObservedRegion& session_observed,
                                             const ObservedRegion& prior_observed,
                                             const VoxelChangeParams& params,
                                             const ScanViews* session_views,
                                             const ScanViews* prior_views,
                                             const std::vector<uint8_t>* prior_confirmed) {
  MAPKEEP_RETURN_IF_ERROR(CheckParams(params));
  if (prior_confirmed && prior_confirmed->size() != prior_static_map.size())
    return Status::InvalidArgument("change: " + std::to_string(prior_confirmed->size()) +
                                   " confirmed flags for a prior map of " + std::to_string(prior_static_map.size()) +
                                   " points");
  if (std::string err = prior_static_map.Validate(); !err.empty())
    return Status::InvalidArgument("change: prior map: " + err);
  if (std::string err = session_static_map.Validate(); !err.empty())
    return Status::InvalidArgument("change: session map: " + err);
  VoxelChangeResult r;
  const VoxelizeParams vp{params.voxel_size_m, params.min_points_for_normal, params.num_threads};
  r.prior_grid = Voxelize(prior_static_map, vp);
  r.session_grid = Voxelize(session_static_map, vp);

  // Overlap membership (step 2).
  r.prior_in_overlap.assign(r.prior_grid.size(), 0);
  r.session_in_overlap.assign(r.session_grid.size(), 0);
  auto overlap = [&](const SemanticVoxelGrid& g, const PointCloud& c, const ObservedRegion& region,
                     std::vector<uint8_t>& in) {
    if (region.kind() == ObservedRegion::Kind::kEverywhere) {
      std::fill(in.begin(), in.end(), 1);
      return;
    }
    ParallelFor(g.size(), [&](size_t b, size_t e) {
      for (size_t v = b; v < e; ++v) {
        uint32_t seen = 0;
        for (uint32_t k = g.groups.offsets[v]; k < g.groups.offsets[v + 1]; ++k)
          seen += region.Contains(c.points[g.groups.order[k]]);
        in[v] = seen >= params.min_observed_fraction * g.count(v) && seen > 0;
      }
    }, params.num_threads);
  };
  overlap(r.prior_grid, prior_static_map, session_observed, r.prior_in_overlap);
  overlap(r.session_grid, session_static_map, prior_observed, r.session_in_overlap);

  // Two-way comparison (step 3) and classes (step 4).
  const bool sight = session_views != nullptr && !session_views->empty();
  // Without labels a removed wall with a standing one parallel to it within absent_distance_m
  // (a demolished house beside another) has nothing to tell it changed: `band` marks such
  // voxels, and line of sight decides them below.
  std::vector<uint8_t> band;
  CompareGrids(r.prior_grid, r.prior_in_overlap, r.session_grid, params, r.A_prior, sight, sight ? &band : nullptr);
  const bool prior_sight = prior_views != nullptr && !prior_views->empty();
  // A outside the overlap too: step 7 looks there for the floor a removal exposed.
  std::vector<uint8_t> A_all;
  CompareGrids(r.session_grid, r.session_in_overlap, r.prior_grid, params, A_all, /*all_voxels=*/true);
  r.A_session = A_all;
  for (size_t v = 0; v < A_all.size(); ++v) r.A_session[v] &= r.session_in_overlap[v];
  if (sight) {
    // Step 5: changed prior voxels need sight lines through them.
    const SemanticVoxelGrid& g = r.prior_grid;
    r.prior_point_removed.assign(prior_static_map.size(), 0);
    std::vector<uint8_t> no_sight(g.size(), 0);
    ParallelFor(g.size(), [&](size_t b, size_t e) {
      std::vector<SightTally> tallies;
      for (size_t v = b; v < e; ++v) {
        if (!r.A_prior[v] && !band[v]) continue;
        const uint32_t k0 = g.groups.offsets[v], k1 = g.groups.offsets[v + 1];
        if (band[v] && prior_confirmed) {
          // An object persistence saw standing where it stood (the session's cluster took its
          // place) is not carved by the band rule: a few beams that pass its outline, or its
          // back the session did not see, say less than that match.
          uint32_t confirmed = 0;
          for (uint32_t k = k0; k < k1; ++k) confirmed += (*prior_confirmed)[g.groups.order[k]] != 0;
          if (2 * confirmed >= k1 - k0) continue;
        }
        tallies.resize(k1 - k0);
        size_t through = 0, hit = 0;
        for (uint32_t k = k0; k < k1; ++k) {
          tallies[k - k0] = session_views->Look(prior_static_map.points[g.groups.order[k]], g.normals[v]);
          through += tallies[k - k0].through;
          hit += tallies[k - k0].hit;
        }
        const bool seen_through =
            through >= static_cast<size_t>(params.min_through) && through >= params.through_over_hit * hit;
        if (band[v]) {
          // Another surface near it: unchanged unless the session's beams went through it.
          if (!seen_through) continue;
          r.A_prior[v] = 1;
          band[v] = 2;  // counted below (threads)
        } else if (!seen_through) {
          r.A_prior[v] = 0;
          no_sight[v] = 1;
          continue;
        }
        r.prior_in_overlap[v] = 1;  // seen through: observed
        for (uint32_t k = k0; k < k1; ++k) {
          // The voxel was seen through: its points go unless one of them was seen as a
          // surface at least as often as seen through (hit evidence keeps it). A point that was
          // only occluded goes with its voxel: a closer return in the same range-image pixel
          // (ground, a kerb) hides a single point long before it hides the voxel.
          r.prior_point_removed[g.groups.order[k]] = RemovedBySight(tallies[k - k0]);
        }
      }
    }, params.num_threads);
    for (uint8_t b : band) r.band_seen_through += b == 2;
    r.prior_sight.assign(g.size(), 0);
    for (size_t v = 0; v < g.size(); ++v) r.prior_sight[v] = no_sight[v] ? 1 : r.A_prior[v] ? 2 : 0;
    if (params.complete_objects) CompleteObjects(prior_static_map, *session_views, params, r);
    for (size_t v = 0; v < g.size(); ++v) {
      no_sight[v] = r.prior_sight[v] == 1;
      r.candidates_without_sight += no_sight[v];
    }
    Classify(r.prior_in_overlap, r.A_prior, ChangeClass::kPreviouslyExplored, ChangeClass::kObsolete,
             r.prior_class, r.prior_voxel_counts);
    // Changed without sight: the session could not tell, as if unobserved.
    for (size_t v = 0; v < g.size(); ++v)
      if (no_sight[v] && r.prior_class[v] == static_cast<uint8_t>(ChangeClass::kCoExisting)) {
        r.prior_class[v] = static_cast<uint8_t>(ChangeClass::kPreviouslyExplored);
        --r.prior_voxel_counts[static_cast<size_t>(ChangeClass::kCoExisting)];
        ++r.prior_voxel_counts[static_cast<size_t>(ChangeClass::kPreviouslyExplored)];
      }
  } else {
    Classify(r.prior_in_overlap, r.A_prior, ChangeClass::kPreviouslyExplored, ChangeClass::kObsolete,
             r.prior_class, r.prior_voxel_counts);
  }
  if (prior_sight)
    r.emerging_without_prior_behind = RequirePriorSight(session_static_map, *prior_views, params, A_all, r);
  else if (sight && params.emerging_behind_m > 0)
    r.emerging_without_prior_behind = RequirePriorBehind(prior_static_map, *session_views, params, A_all, r);
  Classify(r.session_in_overlap, r.A_session, ChangeClass::kNewlyExplored, ChangeClass::kEmerging,
           r.session_class, r.session_voxel_counts);
  return r;
}

std::vector<uint8_t> PointClasses(const SemanticVoxelGrid& grid,
                                  const std::vector<uint8_t>& voxel_classes, size_t num_points) {
  std::vector<uint8_t> out(num_points, 0);
  for (size_t v = 0; v < grid.size(); ++v)
    for (uint32_t k = grid.groups.offsets[v]; k < grid.groups.offsets[v + 1]; ++k)
      out[grid.groups.order[k]] = voxel_classes[v];
  return out;
}

Result<MapUpdate> UpdateMap(const PointCloud& prior_static_map,
                            const PointCloud& session_static_map,
                            const VoxelChangeResult& changes, const VoxelChangeParams& params) {
  MAPKEEP_RETURN_IF_ERROR(CheckParams(params));
  if (changes.prior_grid.groups.order.size() != prior_static_map.size() ||
      changes.session_grid.groups.order.size() != session_static_map.size() ||
      (!changes.prior_point_removed.empty() && changes.prior_point_removed.size() != prior_static_map.size()))
    return Status::InvalidArgument("map update: the change result was computed on other clouds (" +
                                   std::to_string(changes.prior_grid.groups.order.size()) + "/" +
                                   std::to_string(changes.session_grid.groups.order.size()) +
                                   " points, given " + std::to_string(prior_static_map.size()) +
                                   "/" + std::to_string(session_static_map.size()) + ")");
  const auto kCo = static_cast<uint8_t>(ChangeClass::kCoExisting);
  const auto kOb = static_cast<uint8_t>(ChangeClass::kObsolete);
  const auto& pg = changes.prior_grid;
  const auto& sg = changes.session_grid;
  std::vector<uint8_t> prior_pt_class = PointClasses(pg, changes.prior_class, prior_static_map.size());
  const std::vector<uint8_t> session_pt_class = PointClasses(sg, changes.session_class, session_static_map.size());
  // Per point keep flags: obsolete points out (per point with line of sight, else per voxel).
  std::vector<uint8_t> prior_keep(prior_static_map.size(), 1), session_keep(session_static_map.size(), 1);
  std::vector<uint8_t> prior_delta(prior_static_map.size(), 0);
  for (size_t i = 0; i < prior_keep.size(); ++i) {
    if (prior_pt_class[i] != kOb) continue;
    if (changes.prior_point_removed.empty() || changes.prior_point_removed[i]) {
      prior_keep[i] = 0;
      prior_delta[i] = 1;
    } else {
      prior_pt_class[i] = static_cast<uint8_t>(ChangeClass::kPreviouslyExplored);  // not seen through
    }
  }
  MapUpdate out;
  // Co-existing keys held by both: the policy's side, and for merge the other side's points in
  // sub-cells the winner leaves empty.
  const int sub = params.coexist == CoexistPolicy::kMergeByDensity ? params.merge_subdivisions : 1;
  const float vs = pg.voxel_size_m > 0 ? pg.voxel_size_m : params.voxel_size_m;
  auto sub_cell = [&](const Eigen::Vector3f& p, const VoxelKey& key) {
    auto c = [&](float x, int32_t k) { return std::clamp(static_cast<int>((x / vs - k) * sub), 0, sub - 1); };
    return (c(p.x(), key.x) * sub + c(p.y(), key.y)) * sub + c(p.z(), key.z);
  };
  std::bitset<512> winner_cells;
  for (size_t v = 0; v < pg.size(); ++v) {
    if (changes.prior_class[v] != kCo) continue;
    const uint32_t s = sg.groups.index.Find(pg.key(v));
    if (s == VoxelMap::kEmpty || changes.session_class[s] != kCo) continue;
    bool prior_wins = true;
    switch (params.coexist) {
      case CoexistPolicy::kKeepPrior: prior_wins = true; break;
      case CoexistPolicy::kKeepSession: prior_wins = false; break;
      case CoexistPolicy::kMergeByDensity: prior_wins = pg.count(v) >= sg.count(s); break;
    }
    const SemanticVoxelGrid& wg = prior_wins ? pg : sg;
    const SemanticVoxelGrid& lg = prior_wins ? sg : pg;
    const PointCloud& wc = prior_wins ? prior_static_map : session_static_map;
    const PointCloud& lc = prior_wins ? session_static_map : prior_static_map;
    const uint32_t wv = prior_wins ? static_cast<uint32_t>(v) : s, lv = prior_wins ? s : static_cast<uint32_t>(v);
    std::vector<uint8_t>& lkeep = prior_wins ? session_keep : prior_keep;
    size_t& dropped = prior_wins ? out.session_points_dropped_coexisting : out.prior_points_dropped_coexisting;
    const VoxelKey& key = pg.key(v);
    winner_cells.reset();
    if (sub > 1)
      for (uint32_t k = wg.groups.offsets[wv]; k < wg.groups.offsets[wv + 1]; ++k)
        winner_cells.set(sub_cell(wc.points[wg.groups.order[k]], key));
    for (uint32_t k = lg.groups.offsets[lv]; k < lg.groups.offsets[lv + 1]; ++k) {
      const uint32_t i = lg.groups.order[k];
      if (sub > 1 && !winner_cells.test(sub_cell(lc.points[i], key))) continue;  // fills a hole
      lkeep[i] = 0;
      ++dropped;
    }
  }
  // The kept points of c with their change classes (c itself is not copied: it is a whole map).
  auto with_change = [](const PointCloud& c, const std::vector<uint8_t>& cls, const std::vector<uint8_t>& keep) {
    PointCloud kept = c.Filter(keep);
    kept.change.resize(kept.size());
    for (size_t i = 0, k = 0; i < keep.size(); ++i)
      if (keep[i]) kept.change[k++] = cls[i];
    return kept;
  };
  // Lifelong map: prior (minus obsolete and ceded co-existing points) + session (minus ceded).
  out.lifelong_map = with_change(prior_static_map, prior_pt_class, prior_keep);
  {
    PointCloud session_part = with_change(session_static_map, session_pt_class, session_keep);
    out.lifelong_map.Reserve(out.lifelong_map.size() + session_part.size());
    out.lifelong_map.Append(session_part);
  }
  // Delta map: removed obsolete prior points (+ emerging session points).
  std::vector<uint8_t> session_delta(session_static_map.size(), 0);
  if (params.delta_includes_emerging)
    for (size_t i = 0; i < session_delta.size(); ++i)
      session_delta[i] = session_pt_class[i] == static_cast<uint8_t>(ChangeClass::kEmerging);
  out.delta_map = with_change(prior_static_map, prior_pt_class, prior_delta);
  out.delta_map.Append(with_change(session_static_map, session_pt_class, session_delta));
  for (uint8_t c : out.lifelong_map.change) ++out.lifelong_point_counts[c];
  for (uint8_t c : out.delta_map.change) ++out.delta_point_counts[c];
  return out;
}

}  // namespace mapkeep::change
