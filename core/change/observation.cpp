#include "core/change/observation.h"

#include <algorithm>
#include <limits>
#include <thread>

#include "core/common/parallel.h"

namespace mapkeep::change {

namespace {

// One thread's partial grid: key -> index into bits.
inline uint16_t SaturatingAdd(uint32_t a, uint32_t b) {
  return static_cast<uint16_t>(std::min<uint32_t>(65535, a + b));
}

struct PartialGrid {
  VoxelMap index;
  std::vector<VoxelKey> keys;
  std::vector<uint8_t> bits;
  std::vector<uint16_t> free_count, hit_count;
  std::vector<uint32_t> last_free_scan, last_hit_scan;  // scan + 1 that last counted (0 none)
  size_t rays = 0;
  size_t no_return_rays = 0;
  size_t traversed = 0;
  void Mark(const VoxelKey& key, uint8_t b, uint32_t scan) {
    const uint32_t next = static_cast<uint32_t>(keys.size());
    uint32_t i = index.Insert(key, next);
    if (i == next) {
      keys.push_back(key);
      bits.push_back(0);
      free_count.push_back(0);
      hit_count.push_back(0);
      last_free_scan.push_back(0);
      last_hit_scan.push_back(0);
    }
    bits[i] |= b;
    if (b == kObservedFree) {
      if (last_free_scan[i] != scan + 1 && free_count[i] < 65535) ++free_count[i];
      last_free_scan[i] = scan + 1;
    } else {
      if (last_hit_scan[i] != scan + 1 && hit_count[i] < 65535) ++hit_count[i];
      last_hit_scan[i] = scan + 1;
    }
  }
};

}  // namespace

size_t ObservationGrid::num_free() const {
  return static_cast<size_t>(std::count(state_.begin(), state_.end(), uint8_t{kObservedFree}));
}
size_t ObservationGrid::num_hit() const {
  return static_cast<size_t>(std::count_if(state_.begin(), state_.end(),
                                           [](uint8_t s) { return (s & kObservedHit) != 0; }));
}

namespace {

// Checks the arguments of CastRays / CastRaysAt and sorts the returns by scan (counting sort),
// so that each worker takes whole scans.
Status SortByScan(const std::vector<Eigen::Vector3f>& endpoints_map, const std::vector<uint32_t>& scan_index,
                  size_t num_scans, const RayCastParams& params, std::vector<uint32_t>& scan_offsets,
                  std::vector<uint32_t>& order) {
  if (params.voxel_size_m <= 0.0f)
    return Status::InvalidArgument("ray casting: voxel_size_m must be > 0");
  if (scan_index.size() != endpoints_map.size())
    return Status::InvalidArgument("ray casting: " + std::to_string(endpoints_map.size()) +
                                   " endpoints but " + std::to_string(scan_index.size()) +
                                   " scan indices");
  for (size_t i = 0; i < scan_index.size(); ++i)
    if (scan_index[i] >= num_scans)
      return Status::InvalidArgument("ray casting: point " + std::to_string(i) + " has scan index " +
                                     std::to_string(scan_index[i]) + " but only " +
                                     std::to_string(num_scans) + " scan origins are given");
  scan_offsets.assign(num_scans + 1, 0);
  for (uint32_t s : scan_index) ++scan_offsets[s + 1];
  for (size_t s = 0; s < num_scans; ++s) scan_offsets[s + 1] += scan_offsets[s];
  order.resize(endpoints_map.size());
  std::vector<uint32_t> cursor(scan_offsets.begin(), scan_offsets.end() - 1);
  for (size_t i = 0; i < scan_index.size(); ++i) order[cursor[scan_index[i]]++] = static_cast<uint32_t>(i);
  return Status::Ok();
}

// The rays of scan s: one per return (deduplicated per endpoint voxel) and the no-return rays
// (RayCastParams). walker.Return(o, p, end_key, t_stop) walks a return's ray (voxels entered
// before t_stop are free, end_key is the hit); walker.Free(o, q) walks a no-return ray.
template <typename Walker>
void CastScan(const std::vector<Eigen::Vector3f>& endpoints_map, const std::vector<uint32_t>& order,
              uint32_t b, uint32_t e, const Eigen::Vector3f& o, const RayCastParams& params, VoxelMap& seen,
              std::vector<uint8_t>& occupied, Walker& walker) {
  const float inv = 1.0f / params.voxel_size_m;
  const double min_r2 = double(params.min_range_m) * params.min_range_m;
  const double max_r2 = params.max_range_m > 0 ? double(params.max_range_m) * params.max_range_m : 1e300;
  if (params.dedupe_per_scan) {
    seen.Clear();
    seen.Reserve(e - b);
  }
  for (uint32_t k = b; k < e; ++k) {
    const Eigen::Vector3f& p = endpoints_map[order[k]];
    const double r2 = (p - o).cast<double>().squaredNorm();
    if (r2 < min_r2 || r2 > max_r2) continue;
    const VoxelKey end_key = ToVoxelKey(p, inv);
    if (params.dedupe_per_scan) {
      if (seen.Find(end_key) != VoxelMap::kEmpty) continue;
      seen.Insert(end_key, 1);
    }
    const double len_vox = std::sqrt(r2) * inv;
    const double t_stop = len_vox > 0 ? 1.0 - params.free_margin_voxels / len_vox : 0.0;
    walker.Return(o, p, end_key, t_stop);
  }
  if (!(params.cast_no_return_rays && params.no_return_bin_deg > 0 && params.no_return_range_m > 0)) return;
  // Direction bins of this scan's returns (map frame, about the origin).
  const double bin = params.no_return_bin_deg * M_PI / 180.0;
  const int n_az = std::max(1, static_cast<int>(std::ceil(2 * M_PI / bin)));
  const int n_el = std::max(1, static_cast<int>(std::ceil(M_PI / bin)));
  occupied.assign(static_cast<size_t>(n_az) * n_el, 0);
  int el_lo = n_el, el_hi = -1;
  double r_max = 0.0;
  for (uint32_t k = b; k < e; ++k) {
    const Eigen::Vector3d d = (endpoints_map[order[k]] - o).cast<double>();
    const double r = d.norm();
    if (r < 1e-6) continue;
    r_max = std::max(r_max, r);
    const int ia = std::clamp(static_cast<int>((std::atan2(d.y(), d.x()) + M_PI) / bin), 0, n_az - 1);
    const int ie = std::clamp(static_cast<int>((std::asin(std::clamp(d.z() / r, -1.0, 1.0)) + M_PI / 2) / bin), 0, n_el - 1);
    occupied[static_cast<size_t>(ie) * n_az + ia] = 1;
    el_lo = std::min(el_lo, ie);
    el_hi = std::max(el_hi, ie);
  }
  // Never longer than this scan's longest return (beyond it "no return" may mean "out of
  // range").
  float range = std::min(params.no_return_range_m, static_cast<float>(0.95 * r_max));
  if (params.max_range_m > 0) range = std::min(range, params.max_range_m);
  // Bins strictly inside the returns' elevation span (the edge bins are partly outside
  // the field of view) and wholly above the horizon: a downward beam without a return
  // more likely left the sensor's range or met an absorbing surface than open space.
  const int el_first_up = static_cast<int>(std::ceil((M_PI / 2) / bin));
  for (int ie = std::max(el_lo + 1, el_first_up); ie < el_hi; ++ie)
    for (int ia = 0; ia < n_az; ++ia) {
      if (occupied[static_cast<size_t>(ie) * n_az + ia]) continue;
      const double az = (ia + 0.5) * bin - M_PI, el = (ie + 0.5) * bin - M_PI / 2;
      const Eigen::Vector3f dir(static_cast<float>(std::cos(el) * std::cos(az)),
                                static_cast<float>(std::cos(el) * std::sin(az)),
                                static_cast<float>(std::sin(el)));
      walker.Free(o, Eigen::Vector3f(o + range * dir));
    }
}

// Casts every scan on `threads` threads (t = 0 on the caller's), each with the walker
// make_walker(t) and scans t, t + threads, ... (interleaved: balances near and far scans).
template <typename MakeWalker>
void CastScansOnThreads(size_t threads, const std::vector<Eigen::Vector3f>& endpoints_map,
                        const std::vector<uint32_t>& order, const std::vector<uint32_t>& scan_offsets,
                        const std::vector<Eigen::Vector3f>& origins_map, const RayCastParams& params,
                        MakeWalker&& make_walker) {
  const size_t num_scans = origins_map.size();
  auto work = [&](size_t t) {
    VoxelMap seen;
    std::vector<uint8_t> occupied;
    auto walker = make_walker(t);
    for (size_t s = t; s < num_scans; s += threads) {
      const uint32_t b = scan_offsets[s], e = scan_offsets[s + 1];
      if (b == e) continue;
      walker.scan = static_cast<uint32_t>(s);
      CastScan(endpoints_map, order, b, e, origins_map[s], params, seen, occupied, walker);
    }
  };
  std::vector<std::thread> pool;
  for (size_t t = 1; t < threads; ++t) pool.emplace_back(work, t);
  work(0);
  for (auto& th : pool) th.join();
}

size_t CastThreads(const RayCastParams& params, size_t num_scans) {
  size_t threads = params.num_threads > 0 ? static_cast<size_t>(params.num_threads)
                                          : std::max(1u, std::thread::hardware_concurrency());
  return std::max<size_t>(1, std::min(threads, num_scans));
}

}  // namespace

Result<ObservationGrid> CastRays(const std::vector<Eigen::Vector3f>& endpoints_map,
                                 const std::vector<uint32_t>& scan_index,
                                 const std::vector<Eigen::Vector3f>& origins_map,
                                 const RayCastParams& params) {
  const size_t num_scans = origins_map.size();
  std::vector<uint32_t> scan_offsets, order;
  MAPKEEP_RETURN_IF_ERROR(SortByScan(endpoints_map, scan_index, num_scans, params, scan_offsets, order));
  const float inv = 1.0f / params.voxel_size_m;
  const size_t threads = CastThreads(params, num_scans);
  std::vector<PartialGrid> parts(threads);
  struct Walker {
    PartialGrid& g;
    float inv;
    uint32_t scan = 0;
    void Return(const Eigen::Vector3f& o, const Eigen::Vector3f& p, const VoxelKey& end_key, double t_stop) {
      ++g.rays;
      TraverseVoxels(o, p, inv, [&](const VoxelKey& key, double t_enter) {
        ++g.traversed;
        if (key == end_key) return;
        if (t_enter < t_stop) g.Mark(key, kObservedFree, scan);
      });
      g.Mark(end_key, kObservedHit, scan);
    }
    void Free(const Eigen::Vector3f& o, const Eigen::Vector3f& q) {
      ++g.rays;
      ++g.no_return_rays;
      TraverseVoxels(o, q, inv, [&](const VoxelKey& key, double) {
        ++g.traversed;
        g.Mark(key, kObservedFree, scan);
      });
    }
  };
  CastScansOnThreads(threads, endpoints_map, order, scan_offsets, origins_map, params, [&](size_t t) {
    parts[t].index.Reserve(1 << 16);
    return Walker{parts[t], inv};
  });

  ObservationGrid grid;
  grid.voxel_size_m_ = params.voxel_size_m;
  size_t total = 0;
  for (const auto& p : parts) total += p.keys.size();
  grid.index_.Reserve(threads == 1 ? parts[0].keys.size() : total);
  if (threads == 1) {
    grid.index_ = std::move(parts[0].index);
    grid.keys_ = std::move(parts[0].keys);
    grid.state_ = std::move(parts[0].bits);
    grid.free_count_ = std::move(parts[0].free_count);
    grid.hit_count_ = std::move(parts[0].hit_count);
    grid.rays_cast_ = parts[0].rays;
    grid.no_return_rays_ = parts[0].no_return_rays;
    grid.voxels_traversed_ = parts[0].traversed;
    return grid;
  }
  grid.keys_.reserve(total);
  grid.state_.reserve(total);
  grid.free_count_.reserve(total);
  grid.hit_count_.reserve(total);
  for (const auto& p : parts) {
    grid.rays_cast_ += p.rays;
    grid.no_return_rays_ += p.no_return_rays;
    grid.voxels_traversed_ += p.traversed;
    for (size_t i = 0; i < p.keys.size(); ++i) {
      const uint32_t next = static_cast<uint32_t>(grid.keys_.size());
      const uint32_t j = grid.index_.Insert(p.keys[i], next);
      if (j == next) {
        grid.keys_.push_back(p.keys[i]);
        grid.state_.push_back(p.bits[i]);
        grid.free_count_.push_back(p.free_count[i]);
        grid.hit_count_.push_back(p.hit_count[i]);
      } else {
        grid.state_[j] |= p.bits[i];
        grid.free_count_[j] = SaturatingAdd(grid.free_count_[j], p.free_count[i]);
        grid.hit_count_[j] = SaturatingAdd(grid.hit_count_[j], p.hit_count[i]);
      }
    }
  }
  return grid;
}

namespace {

// Per-thread tallies over the query voxels of CastRaysAt (indexed like its query keys).
struct QueryTally {
  std::vector<uint8_t> bits;
  std::vector<uint16_t> free_count, hit_count;
  std::vector<uint32_t> last_free_scan, last_hit_scan;  // scan + 1 that last counted (0 none)
  size_t rays = 0, no_return_rays = 0, traversed = 0;
  explicit QueryTally(size_t n)
      : bits(n, 0), free_count(n, 0), hit_count(n, 0), last_free_scan(n, 0), last_hit_scan(n, 0) {}
  void Mark(uint32_t i, uint8_t b, uint32_t scan) {
    bits[i] |= b;
    uint32_t& last = b == kObservedFree ? last_free_scan[i] : last_hit_scan[i];
    uint16_t& count = b == kObservedFree ? free_count[i] : hit_count[i];
    if (last != scan + 1 && count < 65535) ++count;
    last = scan + 1;
  }
};

// Voxels of the segment pa -> pb (voxel units, double) in order, as TraverseVoxels, but only
// inside the blocks of kBlock^3 voxels that `blocks` holds: a coarse walk over blocks skips
// empty space (sky, air over roads) in one step per block, and inside a held block the fine
// walk starts from the exact voxel boundaries of the whole segment, so that the voxels and
// their entry parameters are those of the full walk. visit(key, t_enter).
constexpr int kBlockShift = 3;  // 8^3 voxels per block: 2 m blocks at 0.25 m voxels
template <typename Visit>
void TraverseHeldBlocks(const Eigen::Vector3d& pa, const Eigen::Vector3d& pb, const VoxelMap& blocks,
                        size_t& traversed, Visit&& visit) {
  constexpr double kB = 1 << kBlockShift;
  const Eigen::Vector3d d = pb - pa;
  const int32_t kend[3] = {static_cast<int32_t>(std::floor(pb.x())), static_cast<int32_t>(std::floor(pb.y())),
                           static_cast<int32_t>(std::floor(pb.z()))};
  int step[3];
  double t_delta[3];
  for (int i = 0; i < 3; ++i) {
    step[i] = d[i] > 0 ? 1 : (d[i] < 0 ? -1 : 0);
    t_delta[i] = d[i] != 0 ? 1.0 / std::abs(d[i]) : 1e300;
  }
  TraverseUnitVoxels(pa / kB, pb / kB, [&](const VoxelKey& bk, double tb) {
    ++traversed;
    if (blocks.Find(bk) == VoxelMap::kEmpty) return;
    const int32_t lo[3] = {bk.x << kBlockShift, bk.y << kBlockShift, bk.z << kBlockShift};
    int32_t k[3];
    double t_max[3];
    for (int i = 0; i < 3; ++i) {
      const double q = pa[i] + tb * d[i];
      k[i] = std::clamp(static_cast<int32_t>(std::floor(q)), lo[i], lo[i] + (1 << kBlockShift) - 1);
      t_max[i] = step[i] > 0 ? (k[i] + 1 - pa[i]) / d[i] : (step[i] < 0 ? (k[i] - pa[i]) / d[i] : 1e300);
    }
    double t_enter = tb;
    for (int guard = 0; guard < 3 * (1 << kBlockShift) + 3; ++guard) {
      ++traversed;
      visit(VoxelKey{k[0], k[1], k[2]}, t_enter);
      if (k[0] == kend[0] && k[1] == kend[1] && k[2] == kend[2]) return;
      const int axis = (t_max[0] < t_max[1]) ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
      t_enter = t_max[axis];
      if (t_enter > 1.0) return;
      k[axis] += step[axis];
      if (k[axis] < lo[axis] || k[axis] >= lo[axis] + (1 << kBlockShift)) return;  // left the block
      t_max[axis] += t_delta[axis];
    }
  });
}

}  // namespace

Result<ObservationGrid> CastRaysAt(const std::vector<Eigen::Vector3f>& endpoints_map,
                                   const std::vector<uint32_t>& scan_index,
                                   const std::vector<Eigen::Vector3f>& origins_map,
                                   const std::vector<Eigen::Vector3f>& query_points,
                                   const RayCastParams& params) {
  const size_t num_scans = origins_map.size();
  std::vector<uint32_t> scan_offsets, order;
  MAPKEEP_RETURN_IF_ERROR(SortByScan(endpoints_map, scan_index, num_scans, params, scan_offsets, order));
  const float inv = 1.0f / params.voxel_size_m;
  // The query voxels and the blocks that hold them.
  VoxelMap query(query_points.size() / 4 + 16), blocks;
  std::vector<VoxelKey> qkeys;
  for (const Eigen::Vector3f& p : query_points) {
    if (!p.allFinite()) continue;
    const VoxelKey k = ToVoxelKey(p, inv);
    if (query.Insert(k, static_cast<uint32_t>(qkeys.size())) == qkeys.size()) qkeys.push_back(k);
  }
  blocks.Reserve(qkeys.size() / 16 + 16);
  for (const VoxelKey& k : qkeys) blocks.Insert({k.x >> kBlockShift, k.y >> kBlockShift, k.z >> kBlockShift}, 1);

  const size_t threads = CastThreads(params, num_scans);
  std::vector<QueryTally> parts;
  parts.reserve(threads);
  for (size_t t = 0; t < threads; ++t) parts.emplace_back(qkeys.size());
  struct Walker {
    QueryTally& g;
    const VoxelMap& query;
    const VoxelMap& blocks;
    float inv;
    uint32_t scan = 0;
    void Return(const Eigen::Vector3f& o, const Eigen::Vector3f& p, const VoxelKey& end_key, double t_stop) {
      ++g.rays;
      TraverseHeldBlocks(o.cast<double>() * inv, p.cast<double>() * inv, blocks, g.traversed,
                         [&](const VoxelKey& key, double t_enter) {
                           if (key == end_key || !(t_enter < t_stop)) return;
                           const uint32_t i = query.Find(key);
                           if (i != VoxelMap::kEmpty) g.Mark(i, kObservedFree, scan);
                         });
      const uint32_t i = query.Find(end_key);
      if (i != VoxelMap::kEmpty) g.Mark(i, kObservedHit, scan);
    }
    void Free(const Eigen::Vector3f& o, const Eigen::Vector3f& q) {
      ++g.rays;
      ++g.no_return_rays;
      TraverseHeldBlocks(o.cast<double>() * inv, q.cast<double>() * inv, blocks, g.traversed,
                         [&](const VoxelKey& key, double) {
                           const uint32_t i = query.Find(key);
                           if (i != VoxelMap::kEmpty) g.Mark(i, kObservedFree, scan);
                         });
    }
  };
  CastScansOnThreads(threads, endpoints_map, order, scan_offsets, origins_map, params,
                     [&](size_t t) { return Walker{parts[t], query, blocks, inv}; });

  ObservationGrid grid;
  grid.voxel_size_m_ = params.voxel_size_m;
  QueryTally& all = parts[0];
  for (size_t t = 1; t < threads; ++t) {
    const QueryTally& p = parts[t];
    for (size_t i = 0; i < qkeys.size(); ++i) {
      all.bits[i] |= p.bits[i];
      all.free_count[i] = SaturatingAdd(all.free_count[i], p.free_count[i]);
      all.hit_count[i] = SaturatingAdd(all.hit_count[i], p.hit_count[i]);
    }
    all.rays += p.rays;
    all.no_return_rays += p.no_return_rays;
    all.traversed += p.traversed;
  }
  size_t observed = 0;
  for (uint8_t b : all.bits) observed += b != 0;
  grid.index_.Reserve(observed);
  grid.keys_.reserve(observed);
  grid.state_.reserve(observed);
  grid.free_count_.reserve(observed);
  grid.hit_count_.reserve(observed);
  for (size_t i = 0; i < qkeys.size(); ++i) {
    if (!all.bits[i]) continue;
    grid.index_.Insert(qkeys[i], static_cast<uint32_t>(grid.keys_.size()));
    grid.keys_.push_back(qkeys[i]);
    grid.state_.push_back(all.bits[i]);
    grid.free_count_.push_back(all.free_count[i]);
    grid.hit_count_.push_back(all.hit_count[i]);
  }
  grid.rays_cast_ = all.rays;
  grid.no_return_rays_ = all.no_return_rays;
  grid.voxels_traversed_ = all.traversed;
  return grid;
}

namespace {
inline int AzPixel(double az, double inv_pix, int n_az) {
  int i = static_cast<int>(std::floor((az + M_PI) * inv_pix));
  if (i >= n_az) i -= n_az;
  return std::clamp(i, 0, n_az - 1);
}
inline int ElPixel(double el, double inv_pix) { return static_cast<int>(std::floor((el + M_PI / 2) * inv_pix)); }
// Where in its pixel an angle falls, x 255.
inline uint8_t SubPixel(double angle_from_origin, double inv_pix) {
  const double f = angle_from_origin * inv_pix;
  return static_cast<uint8_t>(std::clamp((f - std::floor(f)) * 255.0 + 0.5, 0.0, 255.0));
}
}  // namespace

Result<ScanViews> BuildScanViews(const std::vector<Eigen::Vector3f>& endpoints_map,
                                 const std::vector<uint32_t>& scan_index,
                                 const std::vector<Eigen::Vector3f>& origins_map,
                                 const ScanViewParams& params) {
  if (!(params.pixel_deg > 0.0f && params.pixel_deg <= 10.0f))
    return Status::InvalidArgument("scan views: pixel_deg must lie in (0, 10]");
  if (scan_index.size() != endpoints_map.size())
    return Status::InvalidArgument("scan views: " + std::to_string(endpoints_map.size()) + " endpoints but " +
                                   std::to_string(scan_index.size()) + " scan indices");
  const size_t num_scans = origins_map.size();
  for (size_t i = 0; i < scan_index.size(); ++i)
    if (scan_index[i] >= num_scans)
      return Status::InvalidArgument("scan views: point " + std::to_string(i) + " has scan index " +
                                     std::to_string(scan_index[i]) + " but only " + std::to_string(num_scans) +
                                     " scan origins are given");
  ScanViews sv;
  sv.params_ = params;
  const double pix = params.pixel_deg * M_PI / 180.0;
  sv.inv_pixel_rad_ = static_cast<float>(1.0 / pix);
  sv.n_az_ = std::max(1, static_cast<int>(std::ceil(2 * M_PI / pix)));
  sv.views_.resize(num_scans);
  std::vector<uint32_t> offsets(num_scans + 1, 0), order(endpoints_map.size());
  for (uint32_t s : scan_index) ++offsets[s + 1];
  for (size_t s = 0; s < num_scans; ++s) offsets[s + 1] += offsets[s];
  {
    std::vector<uint32_t> cursor(offsets.begin(), offsets.end() - 1);
    for (size_t i = 0; i < scan_index.size(); ++i) order[cursor[scan_index[i]]++] = static_cast<uint32_t>(i);
  }
  const double min_r = params.min_range_m, max_r = params.max_range_m > 0 ? params.max_range_m : 1e30;
  const double inv_pix = 1.0 / pix;
  ParallelFor(num_scans, [&](size_t b, size_t e) {
    for (size_t s = b; s < e; ++s) {
      ScanViews::View& v = sv.views_[s];
      v.origin = origins_map[s];
      int lo = std::numeric_limits<int>::max(), hi = std::numeric_limits<int>::min();
      for (uint32_t k = offsets[s]; k < offsets[s + 1]; ++k) {
        const Eigen::Vector3d d = (endpoints_map[order[k]] - v.origin).cast<double>();
        const double r = d.norm();
        if (r < min_r || r > max_r) continue;
        const int ie = ElPixel(std::asin(std::clamp(d.z() / r, -1.0, 1.0)), inv_pix);
        lo = std::min(lo, ie), hi = std::max(hi, ie);
      }
      if (hi < lo) continue;
      v.el_lo = lo;
      v.n_el = hi - lo + 1;
      v.range.assign(static_cast<size_t>(v.n_el) * sv.n_az_, 0.0f);
      if (params.through_radius_m > 0) v.sub.assign(v.range.size(), {0, 0});
      for (uint32_t k = offsets[s]; k < offsets[s + 1]; ++k) {
        const Eigen::Vector3d d = (endpoints_map[order[k]] - v.origin).cast<double>();
        const double r = d.norm();
        if (r < min_r || r > max_r) continue;
        const double el = std::asin(std::clamp(d.z() / r, -1.0, 1.0)), az = std::atan2(d.y(), d.x());
        const int ie = ElPixel(el, inv_pix) - lo;
        const size_t cell_index = static_cast<size_t>(ie) * sv.n_az_ + AzPixel(az, inv_pix, sv.n_az_);
        float& cell = v.range[cell_index];
        if (cell == 0.0f || r < cell) {
          cell = static_cast<float>(r);
          if (!v.sub.empty()) v.sub[cell_index] = {SubPixel(az + M_PI, inv_pix), SubPixel(el + M_PI / 2, inv_pix)};
        }
        v.max_range = std::max(v.max_range, static_cast<float>(r));
      }
      if (params.no_return_through && params.no_return_range_m > 0 && params.no_return_bin_deg > 0) {
        // Coarse direction bins with any return; empty ones above the horizon, strictly inside
        // the elevation span, are open space up to no_return_range (see ScanViewParams).
        const double bin = params.no_return_bin_deg * M_PI / 180.0;
        const int nb_az = std::max(1, static_cast<int>(std::ceil(2 * M_PI / bin)));
        const int nb_el = std::max(1, static_cast<int>(std::ceil(M_PI / bin)));
        std::vector<uint8_t> occ(static_cast<size_t>(nb_az) * nb_el, 0);
        int b_lo = nb_el, b_hi = -1;
        for (uint32_t k = offsets[s]; k < offsets[s + 1]; ++k) {
          const Eigen::Vector3d d = (endpoints_map[order[k]] - v.origin).cast<double>();
          const double r = d.norm();
          if (r < min_r || r > max_r) continue;
          const int ia = std::clamp(static_cast<int>((std::atan2(d.y(), d.x()) + M_PI) / bin), 0, nb_az - 1);
          const int ib = std::clamp(static_cast<int>((std::asin(std::clamp(d.z() / r, -1.0, 1.0)) + M_PI / 2) / bin), 0, nb_el - 1);
          occ[static_cast<size_t>(ib) * nb_az + ia] = 1;
          b_lo = std::min(b_lo, ib), b_hi = std::max(b_hi, ib);
        }
        if (params.no_return_guard_bins > 0) {
          // A bin next to one with returns is no evidence: a surface can reach into it between
          // two beam rows (the top edge of a car or a wall below the next row up).
          const int g = params.no_return_guard_bins;
          std::vector<uint8_t> grown(occ.size(), 0);
          for (int ib = 0; ib < nb_el; ++ib)
            for (int ia = 0; ia < nb_az; ++ia) {
              if (!occ[static_cast<size_t>(ib) * nb_az + ia]) continue;
              for (int db = -g; db <= g; ++db) {
                const int jb = ib + db;
                if (jb < 0 || jb >= nb_el) continue;
                for (int da = -g; da <= g; ++da)
                  grown[static_cast<size_t>(jb) * nb_az + ((ia + da) % nb_az + nb_az) % nb_az] = 1;
              }
            }
          occ.swap(grown);
        }
        v.no_return_range = std::min(params.no_return_range_m, 0.95f * v.max_range);
        if (params.max_range_m > 0) v.no_return_range = std::min(v.no_return_range, params.max_range_m);
        const int first_up = static_cast<int>(std::ceil((M_PI / 2) / bin));
        for (int ie = 0; ie < v.n_el; ++ie) {
          const double el_lo = (lo + ie) * pix - M_PI / 2, el_hi = el_lo + pix;
          const int ib_lo = static_cast<int>((el_lo + M_PI / 2) / bin), ib_hi = static_cast<int>((el_hi + M_PI / 2) / bin - 1e-9);
          if (ib_lo < std::max(b_lo + 1, first_up) || ib_hi >= b_hi) continue;
          for (int ia = 0; ia < sv.n_az_; ++ia) {
            float& cell = v.range[static_cast<size_t>(ie) * sv.n_az_ + ia];
            if (cell != 0.0f) continue;
            const double az_lo = ia * pix - M_PI, az_hi = az_lo + pix;
            const int ja = std::clamp(static_cast<int>((az_lo + M_PI) / bin), 0, nb_az - 1);
            const int jb = std::clamp(static_cast<int>((az_hi + M_PI) / bin - 1e-9), 0, nb_az - 1);
            bool empty = true;
            for (int ib = ib_lo; ib <= ib_hi && empty; ++ib)
              for (int j = ja; j <= jb && empty; ++j) empty = !occ[static_cast<size_t>(ib) * nb_az + j];
            if (empty && v.no_return_range > 0) cell = -v.no_return_range;  // negative: no-return ray
          }
        }
      }
    }
  }, params.num_threads, /*min_per_thread=*/1);
  return sv;
}

SightTally ScanViews::Look(const Eigen::Vector3f& p, const Eigen::Vector3f& n,
                           std::vector<Eigen::Vector3f>* occluders, std::vector<SightBeam>* through_beams) const {
  SightTally t;
  const double radius = params_.through_radius_m;  // views read back may be asked without it
  const double pix_rad = 1.0 / inv_pixel_rad_;
  const double sin_min = std::sin(params_.min_incidence_deg * M_PI / 180.0);
  const bool has_n = !n.isZero();
  for (const View& v : views_) {
    if (v.n_el == 0) continue;
    const Eigen::Vector3d d = (p - v.origin).cast<double>();
    const double r = d.norm();
    if (r < params_.min_range_m || r > v.max_range) continue;
    const double el = std::asin(std::clamp(d.z() / r, -1.0, 1.0)), az = std::atan2(d.y(), d.x());
    const int ie = ElPixel(el, inv_pixel_rad_) - v.el_lo;
    if (ie < 0 || ie >= v.n_el) continue;
    const int ia = AzPixel(az, inv_pixel_rad_, n_az_);
    const size_t cell = static_cast<size_t>(ie) * n_az_ + ia;
    float R = v.range[cell];
    if (R == 0.0f) continue;
    const bool no_return = R < 0.0f;  // open space up to -R, no surface seen
    R = std::abs(R);
    if (no_return && r > R) continue;  // beyond the range vouched for: no evidence
    double spread = pix_rad / 0.3;
    if (has_n) {
      const double sin_a = std::abs(d.dot(n.cast<double>())) / r;
      if (sin_a < sin_min) {
        // Grazing: no evidence either way about p; but a return well in front of it (beyond
        // the margin of a line without a normal) still names what hid p from this scan.
        if (occluders && !no_return && R < r - (params_.range_margin_m + r * spread))
          occluders->push_back(v.origin + (d * (R / r)).cast<float>());
        continue;
      }
      spread = pix_rad * std::sqrt(std::max(0.0, 1.0 - sin_a * sin_a)) / sin_a;
    }
    const double margin = params_.range_margin_m + r * spread;
    if (no_return) {
      if (R > r + margin) {
        if (t.through < 65535) ++t.through;
        if (through_beams) through_beams->push_back({v.origin, (d / r).cast<float>()});
      }
      continue;
    }
    if (R > r + margin) {
      Eigen::Vector3d b = d / r;
      if (!v.sub.empty()) {
        // The beam of this pixel's nearest return, and how far from p it passes.
        const double b_el = ((ie + v.el_lo) + v.sub[cell][1] / 255.0) * pix_rad - M_PI / 2;
        const double b_az = (ia + v.sub[cell][0] / 255.0) * pix_rad - M_PI;
        b = Eigen::Vector3d(std::cos(b_el) * std::cos(b_az), std::cos(b_el) * std::sin(b_az), std::sin(b_el));
        if (radius > 0 && d.cross(b).squaredNorm() > radius * radius) continue;
      }
      if (t.through < 65535) ++t.through;
      if (through_beams) through_beams->push_back({v.origin, b.cast<float>()});
    } else if (R >= r - margin) {
      if (t.hit < 65535) ++t.hit;
    } else {
      if (t.occluded < 65535) ++t.occluded;
      if (occluders) occluders->push_back(v.origin + (d * (R / r)).cast<float>());
    }
  }
  return t;
}

size_t ScanViews::memory_bytes() const {
  size_t b = 0;
  for (const View& v : views_) b += v.range.size() * sizeof(float) + v.sub.size() * sizeof(v.sub[0]) + sizeof(View);
  return b;
}

Status ScanViews::Append(ScanViews other) {
  if (other.views_.empty()) return Status::Ok();
  if (views_.empty()) {
    *this = std::move(other);
    return Status::Ok();
  }
  if (other.n_az_ != n_az_ || other.params_.pixel_deg != params_.pixel_deg)
    return Status::InvalidArgument("scan views: cannot join views of " + std::to_string(other.params_.pixel_deg) +
                                   " deg pixels to views of " + std::to_string(params_.pixel_deg) + " deg pixels");
  views_.reserve(views_.size() + other.views_.size());
  for (View& v : other.views_) views_.push_back(std::move(v));
  return Status::Ok();
}

Footprint2D::Footprint2D(const std::vector<Eigen::Vector3f>& points, float cell_size_m,
                         int dilate_cells)
    : cell_size_m_(cell_size_m) {
  const float inv = 1.0f / cell_size_m;
  VoxelMap base(points.size() / 8 + 16);
  std::vector<VoxelKey> keys;
  for (const auto& p : points) {
    const VoxelKey k{static_cast<int32_t>(std::floor(p.x() * inv)),
                     static_cast<int32_t>(std::floor(p.y() * inv)), 0};
    if (base.Insert(k, 1) == 1 && base.size() > keys.size()) keys.push_back(k);
  }
  const int r = std::max(0, dilate_cells);
  cells_.Reserve(keys.size() * (2 * r + 1) * (2 * r + 1) / 2 + 16);
  for (const auto& k : keys)
    for (int dx = -r; dx <= r; ++dx)
      for (int dy = -r; dy <= r; ++dy) cells_.Insert(VoxelKey{k.x + dx, k.y + dy, 0}, 1);
}

bool Footprint2D::Contains(const Eigen::Vector3f& p) const {
  const float inv = 1.0f / cell_size_m_;
  return cells_.Find(VoxelKey{static_cast<int32_t>(std::floor(p.x() * inv)),
                              static_cast<int32_t>(std::floor(p.y() * inv)), 0}) != VoxelMap::kEmpty;
}

ObservedRegion ObservedRegion::Everywhere() { return ObservedRegion(); }
ObservedRegion ObservedRegion::FromRays(ObservationGrid grid) {
  ObservedRegion r;
  r.kind_ = Kind::kRays;
  r.rays_ = std::move(grid);
  return r;
}
ObservedRegion ObservedRegion::FromFootprint(Footprint2D footprint) {
  ObservedRegion r;
  r.kind_ = Kind::kFootprint;
  r.footprint_ = std::move(footprint);
  return r;
}
const char* ObservedRegion::KindName() const {
  switch (kind_) {
    case Kind::kEverywhere: return "everywhere";
    case Kind::kRays: return "rays";
    case Kind::kFootprint: return "footprint";
  }
  return "?";
}
bool ObservedRegion::Contains(const Eigen::Vector3f& p) const {
  switch (kind_) {
    case Kind::kEverywhere: return true;
    case Kind::kRays: return rays_.StateAt(p) != 0;
    case Kind::kFootprint: return footprint_.Contains(p);
  }
  return false;
}

}  // namespace mapkeep::change
