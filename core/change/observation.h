#pragma once
// What a session could observe: the voxels its rays traversed (observed free) or ended in
// (observed occupied), found by a 3-D DDA traversal (Amanatides & Woo) from each scan origin
// to each return. The change detector only calls a prior voxel obsolete when the session
// observed that voxel, so that what the session did not see is never erased.
//
// When a map has no rays (a single map file without scan origins) its observed region falls
// back to a 2-D footprint: the xy columns that hold points, dilated by a few cells. That says
// "this area was mapped" without line of sight; ObservedRegion documents which one it is.
//
// Thread safety: all queries are const and may run from many threads.

#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/status.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::change {

struct RayCastParams {
  float voxel_size_m = 0.25f;  // observation voxel (finer than the change voxels)
  float min_range_m = 0.3f;    // shorter rays are skipped (self-hits, noise)
  float max_range_m = 0.0f;    // longer rays are skipped; 0 = no limit
  /// The voxels within this many voxel lengths before a return are not marked free: at
  /// grazing incidence the discretised ray clips the surface's own voxels just before the hit.
  float free_margin_voxels = 1.2f;
  /// One ray per (scan, endpoint voxel): dense near-range returns add nothing but cost.
  bool dedupe_per_scan = true;
  /// No-return rays: a LiDAR reports nothing where a beam found no surface (sky, open space),
  /// yet that beam saw the space free. Per scan, the upward directions (map-frame azimuth x
  /// elevation bins of no_return_bin_deg, wholly above the horizon) below the scan's highest
  /// return elevation that hold no return are cast as free rays of min(no_return_range_m,
  /// 0.95 x the scan's longest return) without a hit. Bins are coarse so
  /// that random dropout never empties one; absorbing surfaces can still make a bin empty.
  /// no_return_range_m is the distance to which the sensor is trusted to return from any
  /// surface: 80 m (automotive 32-128 beam LiDARs reach 80-120 m at 10% reflectivity). At 30 m
  /// a demolished building 30-80 m from the session was never seen through (campus residue
  /// 0.82 vs 0.20 at 78 m, BENCHMARK.md); for a short-range or low-power sensor, or sites with
  /// large dark or glass facades, lower it (config "rays"/"views" no_return_range_m).
  bool cast_no_return_rays = true;
  float no_return_range_m = 80.0f;
  float no_return_bin_deg = 2.0f;
  int num_threads = 0;         // 0 = hardware concurrency
};

enum ObservationBits : uint8_t { kObservedFree = 1, kObservedHit = 2 };

/// Voxel key -> ObservationBits of the voxels some ray traversed or ended in, with per-voxel
/// counts of the scans whose rays traversed it (free) and ended in it (hit), saturating at
/// 65535. Each scan counts at most once per voxel, so the counts compare scans, not beams.
class ObservationGrid {
 public:
  ObservationGrid() = default;
  float voxel_size_m() const { return voxel_size_m_; }
  size_t size() const { return state_.size(); }
  /// ObservationBits (0 = never observed).
  uint8_t State(const VoxelKey& key) const {
    const uint32_t i = index_.Find(key);
    return i == VoxelMap::kEmpty ? uint8_t{0} : state_[i];
  }
  uint8_t StateAt(const Eigen::Vector3f& p) const { return State(ToVoxelKey(p, 1.0f / voxel_size_m_)); }
  /// Scans whose rays traversed / ended in the voxel of p (0 when never observed).
  uint16_t FreeCountAt(const Eigen::Vector3f& p) const {
    const uint32_t i = index_.Find(ToVoxelKey(p, 1.0f / voxel_size_m_));
    return i == VoxelMap::kEmpty ? uint16_t{0} : free_count_[i];
  }
  uint16_t HitCountAt(const Eigen::Vector3f& p) const {
    const uint32_t i = index_.Find(ToVoxelKey(p, 1.0f / voxel_size_m_));
    return i == VoxelMap::kEmpty ? uint16_t{0} : hit_count_[i];
  }
  size_t num_free() const;  // voxels with kObservedFree and not kObservedHit
  size_t num_hit() const;   // voxels with kObservedHit
  size_t rays_cast() const { return rays_cast_; }
  size_t no_return_rays() const { return no_return_rays_; }
  size_t voxels_traversed() const { return voxels_traversed_; }
  const std::vector<VoxelKey>& keys() const { return keys_; }
  const std::vector<uint8_t>& states() const { return state_; }

 private:
  friend Result<ObservationGrid> CastRays(const std::vector<Eigen::Vector3f>&,
                                          const std::vector<uint32_t>&,
                                          const std::vector<Eigen::Vector3f>&,
                                          const RayCastParams&);
  friend Result<ObservationGrid> CastRaysAt(const std::vector<Eigen::Vector3f>&,
                                            const std::vector<uint32_t>&,
                                            const std::vector<Eigen::Vector3f>&,
                                            const std::vector<Eigen::Vector3f>&,
                                            const RayCastParams&);
  float voxel_size_m_ = 0.5f;
  VoxelMap index_;
  std::vector<VoxelKey> keys_;
  std::vector<uint8_t> state_;
  std::vector<uint16_t> free_count_, hit_count_;
  size_t rays_cast_ = 0;
  size_t no_return_rays_ = 0;
  size_t voxels_traversed_ = 0;
};

/// Casts a ray from origins_map[scan_index[i]] to endpoints_map[i] for every return i (map
/// frame). Fails when sizes disagree or a scan index has no origin.
Result<ObservationGrid> CastRays(const std::vector<Eigen::Vector3f>& endpoints_map,
                                 const std::vector<uint32_t>& scan_index,
                                 const std::vector<Eigen::Vector3f>& origins_map,
                                 const RayCastParams& params = {});

/// CastRays for the voxels that hold one of `query_points` only: the grid holds those of them
/// that some ray observed, with the same bits and counts as CastRays gives them, and nothing
/// else (a point elsewhere reads as never observed). What the pipeline asks of the session's
/// observed region is asked at the prior map's points, so this is all it needs; the rays skip
/// every 2 m block without a query voxel in one step (sky, the air over the road), which makes
/// the cost follow the map's surface near the session rather than the rays' length.
/// voxels_traversed() counts block steps and the voxel steps inside held blocks.
Result<ObservationGrid> CastRaysAt(const std::vector<Eigen::Vector3f>& endpoints_map,
                                   const std::vector<uint32_t>& scan_index,
                                   const std::vector<Eigen::Vector3f>& origins_map,
                                   const std::vector<Eigen::Vector3f>& query_points,
                                   const RayCastParams& params = {});

/// Calls visit(key, t_enter) for each voxel the segment a -> b traverses, in order, including
/// a's and b's voxels; t_enter in [0,1] is where the segment enters the voxel. Exposed for tests.
template <typename Visit>
void TraverseVoxels(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float inv_voxel_size,
                    Visit&& visit);
/// The same walk for a segment given in voxel units (voxels of size 1).
template <typename Visit>
void TraverseUnitVoxels(const Eigen::Vector3d& pa, const Eigen::Vector3d& pb, Visit&& visit);

/// xy columns (cell_size_m) holding points, dilated by `dilate_cells`.
class Footprint2D {
 public:
  Footprint2D() = default;
  Footprint2D(const std::vector<Eigen::Vector3f>& points, float cell_size_m, int dilate_cells);
  bool Contains(const Eigen::Vector3f& p) const;
  size_t num_cells() const { return cells_.size(); }
  float cell_size_m() const { return cell_size_m_; }

 private:
  float cell_size_m_ = 1.0f;
  VoxelMap cells_;
};

/// The region a map could have observed: rays when available, else a footprint, else
/// everywhere (for tests and for callers that vouch for full coverage).
class ObservedRegion {
 public:
  enum class Kind { kEverywhere, kRays, kFootprint };
  static ObservedRegion Everywhere();
  static ObservedRegion FromRays(ObservationGrid grid);
  static ObservedRegion FromFootprint(Footprint2D footprint);
  Kind kind() const { return kind_; }
  const char* KindName() const;
  bool Contains(const Eigen::Vector3f& p) const;
  const ObservationGrid& rays() const { return rays_; }
  const Footprint2D& footprint() const { return footprint_; }

 private:
  Kind kind_ = Kind::kEverywhere;
  ObservationGrid rays_;
  Footprint2D footprint_;
};

/// Line of sight per scan: each scan's returns as a range image about its origin (map-frame
/// azimuth x elevation pixels of pixel_deg, the nearest return per pixel). Look(p, n) asks every
/// scan whether its beam through p's pixel
///   went on past p   (range > |p - o| + margin)  -> `through`: the space at p was seen empty;
///   stopped at p     (|range - |p - o|| <= margin) -> `hit`: a surface is there;
///   stopped before p (range < |p - o| - margin)  -> `occluded`: no evidence about p;
/// and counts nothing for a pixel without a return, for p outside the scan's elevation span or
/// beyond its longest return, and for grazing sight lines (angle between the line and the plane
/// of normal n below min_incidence_deg): along a grazing line one pixel spans metres of range, so
/// neither "through" nor "hit" can be told (a far ground return seen past near ground). The
/// margin grows with the range spread one pixel covers on a plane of normal n:
///   margin = range_margin_m + |p - o| * pixel_rad / tan(incidence)   (pixel_rad / 0.3 without n).
/// This is the evidence that makes a prior point obsolete (voxel_change.h): a session only
/// erases what one of its beams saw through. A pixel is an angle, so far from the sensor the
/// beam of p's pixel can pass well away from p (0.4 deg is 0.28 m at 40 m): with
/// through_radius_m > 0 a beam counts as `through` only when it passes within that distance of p
/// (the pixel keeps where in it its nearest return fell; no-return pixels, which stand for a
/// whole empty direction bin, are not limited).
/// No returns: a pixel without a return whose coarse direction bin (no_return_bin_deg, as in
/// RayCastParams) holds no return of the scan either, wholly above the horizon and strictly
/// inside the scan's elevation span, is a beam that found no surface (sky over a demolished
/// building): it counts as a return at min(no_return_range_m, 0.95 x the scan's longest return).
/// Bins within no_return_guard_bins of a bin with a return do not count: with beam rows further
/// apart than a bin, a surface (a car's top, a wall) can reach into an empty bin between two
/// rows, and the no-return rule would call a point of it seen through that no beam came near.
struct ScanViewParams {
  float pixel_deg = 0.4f;
  bool no_return_through = true;
  float no_return_range_m = 80.0f;  // as RayCastParams::no_return_range_m
  float no_return_bin_deg = 2.0f;
  int no_return_guard_bins = 1;
  float min_range_m = 0.3f;
  float max_range_m = 0.0f;        // 0 = no limit
  float range_margin_m = 0.25f;
  float min_incidence_deg = 12.0f;
  /// 0 = anywhere in p's pixel. 0.1 m: on five block worlds no prior point that no beam came
  /// within 0.2 m of is erased (0.2 m: 0.9998-1.0000 of them kept), removed structure's residue
  /// <= 0.012 (BENCHMARK.md, "Sight lines that pass near the point").
  float through_radius_m = 0.1f;
  int num_threads = 0;             // 0 = hardware concurrency
};

struct SightTally {
  uint16_t through = 0, hit = 0, occluded = 0;  // scans
};

/// A beam Look counted `through`: its scan's origin and unit direction (map frame). The
/// direction is the one of the pixel's nearest return, or the line to the point asked where the
/// pixel keeps none (no-return pixels, views without sub-pixel positions).
struct SightBeam {
  Eigen::Vector3f origin, dir;
};

class ScanViews {
 public:
  ScanViews() = default;
  size_t num_scans() const { return views_.size(); }
  bool empty() const { return views_.empty(); }
  const ScanViewParams& params() const { return params_; }
  /// Tally over all scans for point p with surface normal n (zero = unknown). With
  /// `occluders`, the return in front of p of every scan that counted `occluded` is appended
  /// (map frame: the scan's origin plus that pixel's range along the line to p). With
  /// `through_beams`, every beam counted `through` is appended.
  SightTally Look(const Eigen::Vector3f& p, const Eigen::Vector3f& n,
                  std::vector<Eigen::Vector3f>* occluders = nullptr,
                  std::vector<SightBeam>* through_beams = nullptr) const;
  size_t memory_bytes() const;
  /// Adds the views of `other` (more scans in the same map frame, e.g. another session's): Look
  /// then tallies over both sets. An empty side takes the other's parameters; otherwise fails
  /// when the pixel sizes differ (the range images would not share pixels).
  Status Append(ScanViews other);
  /// Append keeping one view per `spacing_m` of sensor travel (a store of what a map's sessions
  /// saw must not grow with their scan rate): a view of `newer` within spacing_m of one already
  /// taken from `newer` is skipped, and a view held before within spacing_m of a taken one is
  /// dropped (the newer look from the same spot replaces it). spacing_m <= 0: Append.
  Status AppendThinned(ScanViews newer, float spacing_m);
  /// The views whose reach (origin +- longest return, xy) meets `box`: the ones that can say
  /// anything about a point in it.
  ScanViews Within(const Eigen::AlignedBox2d& box) const;
  /// Binary form for a store attachment, little-endian:
  ///   "MKSV" | u32 format=1 | f32 pixel_deg | u32 n_az | u8 has_sub | u64 num_views |
  ///   per view: f32 origin x y z | i32 el_lo | u32 n_el | f32 max_range | f32 no_return_range |
  ///             u32 num_pixels | per pixel with a return, in pixel order: varint gap to the
  ///             previous one | u16 range in cm (0xFFFF = a no-return pixel) | has_sub: u8 az, el |
  ///   u64 FNV-1a 64 of everything before it.
  /// Ranges are kept to 1 cm (Look's margins are 0.25 m and more); ranges beyond 655 m are
  /// clamped.
  std::vector<uint8_t> Serialize() const;
  /// Serialize's bytes back. The pixel size is the stored one; what Look decides with (margins,
  /// incidence, through radius, range limits) comes from `params`. Corruption names what is
  /// wrong (magic, checksum, a count beyond the data, a pixel outside its image).
  /// With `within`, only the views that can see that region are decoded (Within's rule); the
  /// others are checked, not held.
  static Result<ScanViews> Deserialize(const uint8_t* data, size_t size, const ScanViewParams& params = {},
                                       const Eigen::AlignedBox2d* within = nullptr);
  /// Serialised `base` (empty = none yet) joined with `newer` as AppendThinned joins them, without
  /// decoding the stored views: what a store does when it adds a session's views to its
  /// attachment. Fails on damaged `base` or views that cannot be joined (pixel sizes differ).
  static Result<std::vector<uint8_t>> AppendSerialized(const uint8_t* base, size_t size, ScanViews newer,
                                                       float spacing_m);
  /// The sensor origin of each scan (map frame).
  std::vector<Eigen::Vector3f> Origins() const {
    std::vector<Eigen::Vector3f> out;
    out.reserve(views_.size());
    for (const View& v : views_) out.push_back(v.origin);
    return out;
  }

 private:
  bool HasSubPixels() const;
  void SerializeViews(std::vector<uint8_t>& out, bool has_sub) const;
  friend Result<ScanViews> BuildScanViews(const std::vector<Eigen::Vector3f>&, const std::vector<uint32_t>&,
                                          const std::vector<Eigen::Vector3f>&, const ScanViewParams&);
  struct View {
    Eigen::Vector3f origin = Eigen::Vector3f::Zero();
    int el_lo = 0, n_el = 0;       // elevation pixels held: [el_lo, el_lo + n_el)
    float max_range = 0.0f;        // longest return
    float no_return_range = 0.0f;  // range given to genuine no-return pixels (0 = none)
    std::vector<float> range;      // n_el x n_az, 0 = no return
    /// Per pixel, where its nearest return fell in it: azimuth and elevation fractions x 255.
    std::vector<std::array<uint8_t, 2>> sub;
  };
  ScanViewParams params_;
  float inv_pixel_rad_ = 1.0f;
  int n_az_ = 1;
  std::vector<View> views_;
};

/// Range images of every scan (same arguments as CastRays). Fails when sizes disagree.
Result<ScanViews> BuildScanViews(const std::vector<Eigen::Vector3f>& endpoints_map,
                                 const std::vector<uint32_t>& scan_index,
                                 const std::vector<Eigen::Vector3f>& origins_map,
                                 const ScanViewParams& params = {});

// ---------------------------------------------------------------------------------------------
template <typename Visit>
void TraverseVoxels(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float inv_voxel_size,
                    Visit&& visit) {
  TraverseUnitVoxels(a.cast<double>() * inv_voxel_size, b.cast<double>() * inv_voxel_size, visit);
}

template <typename Visit>
void TraverseUnitVoxels(const Eigen::Vector3d& pa, const Eigen::Vector3d& pb, Visit&& visit) {
  const Eigen::Vector3d d = pb - pa;
  int32_t k[3] = {static_cast<int32_t>(std::floor(pa.x())), static_cast<int32_t>(std::floor(pa.y())),
                  static_cast<int32_t>(std::floor(pa.z()))};
  const int32_t kend[3] = {static_cast<int32_t>(std::floor(pb.x())),
                           static_cast<int32_t>(std::floor(pb.y())),
                           static_cast<int32_t>(std::floor(pb.z()))};
  int step[3];
  double t_max[3], t_delta[3];
  constexpr double kInf = 1e300;
  int64_t remaining = 1;
  for (int i = 0; i < 3; ++i) {
    remaining += std::abs(static_cast<int64_t>(kend[i]) - k[i]);
    if (d[i] > 0) {
      step[i] = 1;
      t_delta[i] = 1.0 / d[i];
      t_max[i] = (std::floor(pa[i]) + 1.0 - pa[i]) / d[i];
    } else if (d[i] < 0) {
      step[i] = -1;
      t_delta[i] = -1.0 / d[i];
      t_max[i] = (pa[i] - std::floor(pa[i])) / -d[i];
    } else {
      step[i] = 0;
      t_delta[i] = kInf;
      t_max[i] = kInf;
    }
  }
  double t_enter = 0.0;
  // `remaining` bounds the walk (|dx|+|dy|+|dz|+1 voxels) even under rounding.
  for (; remaining > 0; --remaining) {
    visit(VoxelKey{k[0], k[1], k[2]}, t_enter);
    if (k[0] == kend[0] && k[1] == kend[1] && k[2] == kend[2]) break;
    const int axis = (t_max[0] < t_max[1]) ? (t_max[0] < t_max[2] ? 0 : 2) : (t_max[1] < t_max[2] ? 1 : 2);
    t_enter = t_max[axis];
    k[axis] += step[axis];
    t_max[axis] += t_delta[axis];
  }
}

}  // namespace mapkeep::change
