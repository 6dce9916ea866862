#include "core/change/voxel_change.h"

#include <cmath>

#include "core/common/kdtree.h"
#include "core/common/parallel.h"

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
  if (!(p.min_observed_fraction >= 0.0f && p.min_observed_fraction <= 1.0f))
    return Status::InvalidArgument("change: min_observed_fraction must lie in [0, 1]");
  return Status::Ok();
}

// One direction of VI.B: A[v] for the voxels of `query` that are in the overlap, against all
// voxels of `reference`.
void CompareGrids(const SemanticVoxelGrid& query, const std::vector<uint8_t>& in_overlap,
                  const SemanticVoxelGrid& reference, const VoxelChangeParams& p,
                  std::vector<uint8_t>& A) {
  A.assign(query.size(), 0);
  if (query.size() == 0) return;
  if (reference.size() == 0) {
    for (size_t v = 0; v < query.size(); ++v) A[v] = in_overlap[v];
    return;
  }
  KdTree3f tree(reference.centroids);
  const float tau_d2 = p.tau_d_m * p.tau_d_m;
  const float absent2 = p.absent_distance_m * p.absent_distance_m;
  ParallelFor(
      query.size(),
      [&](size_t b, size_t e) {
        for (size_t v = b; v < e; ++v) {
          if (!in_overlap[v]) continue;
          uint32_t r = 0;
          float d2 = 0;
          tree.Nearest(query.centroids[v], &r, &d2);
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
          const bool label_change = p.use_labels && lq != 0 && lr != 0 && lq != lr;
          if (normal_change || label_change) A[v] = 1;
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

}  // namespace

Result<VoxelChangeResult> DetectVoxelChanges(const PointCloud& prior_static_map,
                                             const PointCloud& session_static_map,
                                             const ObservedRegion& session_observed,
                                             const ObservedRegion& prior_observed,
                                             const VoxelChangeParams& params) {
  MAPKEEP_RETURN_IF_ERROR(CheckParams(params));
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
  CompareGrids(r.prior_grid, r.prior_in_overlap, r.session_grid, params, r.A_prior);
  CompareGrids(r.session_grid, r.session_in_overlap, r.prior_grid, params, r.A_session);
  Classify(r.prior_in_overlap, r.A_prior, ChangeClass::kPreviouslyExplored, ChangeClass::kObsolete,
           r.prior_class, r.prior_voxel_counts);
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
  if (changes.prior_grid.groups.order.size() != prior_static_map.size() ||
      changes.session_grid.groups.order.size() != session_static_map.size())
    return Status::InvalidArgument("map update: the change result was computed on other clouds (" +
                                   std::to_string(changes.prior_grid.groups.order.size()) + "/" +
                                   std::to_string(changes.session_grid.groups.order.size()) +
                                   " points, given " + std::to_string(prior_static_map.size()) +
                                   "/" + std::to_string(session_static_map.size()) + ")");
  const auto kCo = static_cast<uint8_t>(ChangeClass::kCoExisting);
  const auto& pg = changes.prior_grid;
  const auto& sg = changes.session_grid;
  // keep flags per voxel: which side keeps a co-existing key held by both.
  std::vector<uint8_t> keep_prior_voxel(pg.size(), 1), keep_session_voxel(sg.size(), 1);
  for (size_t v = 0; v < pg.size(); ++v)
    if (changes.prior_class[v] == static_cast<uint8_t>(ChangeClass::kObsolete)) keep_prior_voxel[v] = 0;
  MapUpdate out;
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
    if (prior_wins) {
      keep_session_voxel[s] = 0;
      out.session_points_dropped_coexisting += sg.count(s);
    } else {
      keep_prior_voxel[v] = 0;
      out.prior_points_dropped_coexisting += pg.count(v);
    }
  }
  const std::vector<uint8_t> prior_pt_class = PointClasses(pg, changes.prior_class, prior_static_map.size());
  const std::vector<uint8_t> session_pt_class = PointClasses(sg, changes.session_class, session_static_map.size());
  std::vector<uint8_t> prior_keep = PointClasses(pg, keep_prior_voxel, prior_static_map.size());
  std::vector<uint8_t> session_keep = PointClasses(sg, keep_session_voxel, session_static_map.size());

  auto with_change = [](PointCloud c, const std::vector<uint8_t>& cls, const std::vector<uint8_t>& keep) {
    c.change = cls;
    return c.Filter(keep);
  };
  // Lifelong map: prior (minus obsolete and ceded co-existing voxels) + session (minus ceded).
  out.lifelong_map = with_change(prior_static_map, prior_pt_class, prior_keep);
  out.lifelong_map.Append(with_change(session_static_map, session_pt_class, session_keep));
  // Delta map: obsolete prior points (+ emerging session points).
  std::vector<uint8_t> prior_delta(prior_static_map.size()), session_delta(session_static_map.size(), 0);
  for (size_t i = 0; i < prior_delta.size(); ++i)
    prior_delta[i] = prior_pt_class[i] == static_cast<uint8_t>(ChangeClass::kObsolete);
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
