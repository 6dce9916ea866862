#include "core/place/locate.h"

#include <algorithm>
#include <chrono>
#include <numeric>
#include <unordered_map>

#include "core/common/voxel_hash.h"

namespace mapkeep::place {

namespace {
double Seconds(std::chrono::steady_clock::time_point a) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - a).count();
}

// Structure in bird's-eye view: 2-D cells holding points between 0.7 m and 3 m above the
// local ground (lowest point of the surrounding 2 m cell). Walls, poles, trunks, parked
// things; not the ground, which matches anywhere.
std::vector<Eigen::Vector2f> StructureCells(const std::vector<Eigen::Vector3f>& pts, float cell_m) {
  const float g = 2.0f;
  std::unordered_map<int64_t, float> ground;
  auto key = [](float x, float y, float c) {
    return (static_cast<int64_t>(std::floor(x / c)) << 32) ^ (static_cast<int64_t>(std::floor(y / c)) & 0xffffffffLL);
  };
  ground.reserve(pts.size() / 8 + 16);
  for (const auto& p : pts) {
    auto [it, fresh] = ground.try_emplace(key(p.x(), p.y(), g), p.z());
    if (!fresh) it->second = std::min(it->second, p.z());
  }
  std::unordered_map<int64_t, Eigen::Vector2f> cells;
  for (const auto& p : pts) {
    const float h = p.z() - ground[key(p.x(), p.y(), g)];
    if (h < 0.7f || h > 3.0f) continue;
    const int64_t k = key(p.x(), p.y(), cell_m);
    cells.try_emplace(k, Eigen::Vector2f((std::floor(p.x() / cell_m) + 0.5f) * cell_m,
                                         (std::floor(p.y() / cell_m) + 0.5f) * cell_m));
  }
  std::vector<Eigen::Vector2f> out;
  out.reserve(cells.size());
  for (const auto& [k, c] : cells) out.push_back(c);
  std::sort(out.begin(), out.end(), [](const Eigen::Vector2f& a, const Eigen::Vector2f& b) {
    return a.x() < b.x() || (a.x() == b.x() && a.y() < b.y());
  });
  return out;
}

// Dense occupancy of the map's structure cells, dilated by one cell (tolerance of the search).
struct StructureGrid {
  float cell = 0.5f, x0 = 0, y0 = 0;
  int nx = 0, ny = 0;
  std::vector<uint8_t> occ;
  StructureGrid(const std::vector<Eigen::Vector2f>& cells, float cell_m) : cell(cell_m) {
    if (cells.empty()) return;
    Eigen::AlignedBox2f b;
    for (const auto& c : cells) b.extend(c);
    x0 = b.min().x() - 2 * cell;
    y0 = b.min().y() - 2 * cell;
    nx = static_cast<int>((b.max().x() - x0) / cell) + 3;
    ny = static_cast<int>((b.max().y() - y0) / cell) + 3;
    occ.assign(static_cast<size_t>(nx) * ny, 0);
    for (const auto& c : cells) {
      const int ix = static_cast<int>((c.x() - x0) / cell), iy = static_cast<int>((c.y() - y0) / cell);
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int x = ix + dx, y = iy + dy;
          if (x >= 0 && y >= 0 && x < nx && y < ny) {
            uint8_t& o = occ[static_cast<size_t>(y) * nx + x];
            o = std::max<uint8_t>(o, (dx == 0 && dy == 0) ? 2 : 1);
          }
        }
    }
  }
  /// 2 on a structure cell, 1 next to one, 0 elsewhere.
  int at(float x, float y) const {
    const int ix = static_cast<int>(std::floor((x - x0) / cell)), iy = static_cast<int>(std::floor((y - y0) / cell));
    return (ix >= 0 && iy >= 0 && ix < nx && iy < ny) ? occ[static_cast<size_t>(iy) * nx + ix] : 0;
  }
};

// Correlative search around a candidate: x, y within +-range (step) and yaw within +-yaw_range
// (yaw_step) about `pivot` (map frame); returns the best pose and the share of the session's
// structure cells that land on (or next to) map structure there.
Eigen::Isometry3d SearchAround(const StructureGrid& grid, const std::vector<Eigen::Vector2f>& ses_cells,
                               const Eigen::Isometry3d& T0, const Eigen::Vector2d& pivot, double range,
                               double step, double yaw_range, double yaw_step, double* best_share) {
  // Session cells in the map frame at T0, relative to the pivot.
  std::vector<Eigen::Vector2f> rel(ses_cells.size());
  const Eigen::Matrix2d R0 = T0.linear().topLeftCorner<2, 2>();
  const Eigen::Vector2d t0 = T0.translation().head<2>();
  for (size_t i = 0; i < ses_cells.size(); ++i)
    rel[i] = (R0 * ses_cells[i].cast<double>() + t0 - pivot).cast<float>();
  const int nxy = static_cast<int>(std::round(range / step)), nyaw = static_cast<int>(std::round(yaw_range / yaw_step));
  int best = -1, best_count = 0;
  double best_dx = 0, best_dy = 0, best_yaw = 0;
  std::vector<Eigen::Vector2f> rot(rel.size());
  for (int a = -nyaw; a <= nyaw; ++a) {
    const float yaw = static_cast<float>(a * yaw_step);
    const float c = std::cos(yaw), s = std::sin(yaw);
    for (size_t i = 0; i < rel.size(); ++i)
      rot[i] = Eigen::Vector2f(c * rel[i].x() - s * rel[i].y() + static_cast<float>(pivot.x()),
                               s * rel[i].x() + c * rel[i].y() + static_cast<float>(pivot.y()));
    for (int iy = -nxy; iy <= nxy; ++iy)
      for (int ix = -nxy; ix <= nxy; ++ix) {
        const float dx = static_cast<float>(ix * step), dy = static_cast<float>(iy * step);
        // Score: exact hits count twice, hits next to structure once (peaks stay sharp while
        // the neighbours give the search its tolerance).
        int hits = 0, count = 0;
        for (const auto& p : rot) {
          const int v = grid.at(p.x() + dx, p.y() + dy);
          hits += v;
          count += v > 0;
        }
        // Ties: the smallest correction wins (iteration order is not centred).
        if (hits > best || (hits == best && std::abs(ix) + std::abs(iy) + std::abs(a) <
                                                std::abs(best_dx / step) + std::abs(best_dy / step) + std::abs(best_yaw / yaw_step))) {
          best = hits;
          best_count = count;
          best_dx = dx;
          best_dy = dy;
          best_yaw = yaw;
        }
      }
  }
  if (best_share) *best_share = rel.empty() ? 0.0 : static_cast<double>(best_count) / rel.size();
  // T = Trans(pivot + d) * Rz(yaw) * Trans(-pivot) * T0
  Eigen::Isometry3d D = Eigen::Isometry3d::Identity();
  D.linear() = Eigen::AngleAxisd(best_yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const Eigen::Vector3d pv(pivot.x(), pivot.y(), 0.0);
  D.translation() = pv + Eigen::Vector3d(best_dx, best_dy, 0.0) - D.linear() * pv;
  return D * T0;
}
std::vector<Eigen::Vector2f> SessionCells(const PointCloud& session, const LocateVerifyParams& params) {
  const auto all = StructureCells(session.points, params.screen_cell_m);
  std::vector<Eigen::Vector2f> cells;
  const size_t stride = std::max<size_t>(1, all.size() / std::max(1, params.screen_max_cells));
  for (size_t i = 0; i < all.size(); i += stride) cells.push_back(all[i]);
  return cells;
}

Eigen::Isometry3d Screen(const StructureGrid& grid, const std::vector<Eigen::Vector2f>& ses_cells,
                         const Eigen::Isometry3d& T_map_session, const Eigen::Vector2d& pivot_session,
                         const LocateVerifyParams& params, double* share) {
  *share = 0;
  if (grid.occ.empty() || ses_cells.empty()) return T_map_session;
  const Eigen::Vector3d pv = T_map_session * Eigen::Vector3d(pivot_session.x(), pivot_session.y(), 0.0);
  return SearchAround(grid, ses_cells, T_map_session, pv.head<2>(), params.screen_range_m, params.screen_step_m,
                      params.screen_yaw_range_deg * M_PI / 180.0, params.screen_yaw_step_deg * M_PI / 180.0,
                      share);
}

}  // namespace

Eigen::Isometry3d ScreenCandidate(const PointCloud& map_crop, const PointCloud& session,
                                  const Eigen::Isometry3d& T_map_session,
                                  const Eigen::Vector2d& pivot_session,
                                  const LocateVerifyParams& params, double* share) {
  double s = 0;
  const StructureGrid grid(StructureCells(map_crop.points, params.screen_cell_m), params.screen_cell_m);
  const Eigen::Isometry3d T = Screen(grid, SessionCells(session, params), T_map_session, pivot_session, params, &s);
  if (share) *share = s;
  return T;
}

PointCloud CropMapAround(const PointCloud& map, const Eigen::AlignedBox3f& session_box,
                         const Eigen::Isometry3d& T_map_session, float margin_m) {
  Eigen::AlignedBox2f box;
  const Eigen::Isometry3f T = T_map_session.cast<float>();
  for (int k = 0; k < 8; ++k)
    box.extend((T * session_box.corner(static_cast<Eigen::AlignedBox3f::CornerType>(k))).head<2>());
  box.min().array() -= margin_m;
  box.max().array() += margin_m;
  PointCloud out;
  for (const auto& p : map.points)
    if (box.contains(p.head<2>())) out.points.push_back(p);
  return out;
}

Result<LocateResult> LocateAndVerify(const PointCloud& map, const PlaceDatabase& db,
                                     const std::vector<PointCloud>& scans_sensor,
                                     const std::vector<Eigen::Isometry3d>& T_session_scan,
                                     const LocateVerifyParams& params) {
  if (scans_sensor.size() != T_session_scan.size())
    return Status::InvalidArgument("locate: " + std::to_string(scans_sensor.size()) + " scans but " +
                                   std::to_string(T_session_scan.size()) + " poses");
  if (scans_sensor.empty()) return Status::InvalidArgument("locate: the session has no scans");
  if (db.places().empty())
    return Status::FailedPrecondition("locate: the place database of the map is empty");
  LocateResult out;
  auto t0 = std::chrono::steady_clock::now();
  const auto keyframes = BuildKeyframes(scans_sensor, T_session_scan, params.keyframes);
  out.keyframes = keyframes.size();
  if (keyframes.empty()) return Status::InvalidArgument("locate: the session yields no keyframe");
  const auto candidates = LocateSession(db, keyframes, params.locate);
  out.place_time_s = Seconds(t0);
  for (const auto& c : candidates) {
    VerifiedCandidate v;
    v.candidate = c;
    out.candidates.push_back(std::move(v));
  }

  t0 = std::chrono::steady_clock::now();
  const size_t n_screen = std::min(out.candidates.size(), static_cast<size_t>(std::max(0, params.max_verified)));
  if (n_screen == 0) return out;
  PointCloud session;
  for (size_t i = 0; i < scans_sensor.size(); ++i) {
    PointCloud s;
    s.points = scans_sensor[i].points;
    TransformInPlace(s, T_session_scan[i]);
    session.Append(s);
  }
  session = VoxelDownsample(session, params.session_voxel_m);
  const Eigen::AlignedBox3f session_box = session.Bounds();

  // Screening: a correlative search of the session's structure cells over the map's around
  // every candidate (cheap); only plausible ones go on to GICP.
  const auto ses_cells = SessionCells(session, params);
  Eigen::Vector2d pivot_session = Eigen::Vector2d::Zero();
  for (const auto& kf : keyframes) pivot_session += kf.T_session_robot.translation().head<2>();
  pivot_session /= static_cast<double>(keyframes.size());
  // The map's structure cells once (a grid over the whole map), then every candidate is only
  // the search.
  const StructureGrid map_grid(StructureCells(map.points, params.screen_cell_m), params.screen_cell_m);
  std::vector<size_t> screened;
  for (size_t c = 0; c < n_screen; ++c) {
    VerifiedCandidate& v = out.candidates[c];
    v.tried = true;
    double share = 0;
    v.alignment.T_map_session = Screen(map_grid, ses_cells, v.candidate.T_map_session, pivot_session, params, &share);
    v.screen_score = share;
    if (share >= params.screen_min_share) screened.push_back(c);
    else
      v.alignment.rejection_reason = "screening: " + std::to_string(static_cast<int>(std::lround(100 * share))) +
                                     "% of the session's structure on the map's (below " +
                                     std::to_string(static_cast<int>(std::lround(100 * params.screen_min_share))) + "%)";
  }
  std::stable_sort(screened.begin(), screened.end(), [&](size_t a, size_t b) {
    return out.candidates[a].screen_score > out.candidates[b].screen_score;
  });

  // Refinement: the whole fine schedule from the screened pose; the gate decides.
  align::AlignParams ap = params.align;
  ap.use_guess = true;
  ap.coarse_if_guess_fails = false;
  if (!params.refine_schedule_m.empty()) ap.fine.voxel_schedule_m = params.refine_schedule_m;
  for (size_t k = 0; k < screened.size() && static_cast<int>(k) < params.max_refined; ++k) {
    VerifiedCandidate& v = out.candidates[screened[k]];
    const Eigen::Isometry3d start = v.alignment.T_map_session;
    const PointCloud crop = CropMapAround(map, session_box, start, params.crop_margin_m);
    auto r = align::AlignSession(crop, session, ap, start);
    if (!r.ok()) return r.status();
    v.alignment = *r;
    v.refined = true;
    if (r->accepted) {
      out.accepted_index = static_cast<int>(screened[k]);
      break;
    }
  }
  if (out.accepted() && !params.polish_schedule_m.empty()) {
    // The refinement stops at 0.25 m voxels; the finest stage from the accepted pose removes
    // its last decimetres. The polished pose replaces the refined one only if it passes the
    // gate too (otherwise the refined, accepted one stays).
    VerifiedCandidate& v = out.candidates[out.accepted_index];
    align::AlignParams pp = ap;
    pp.fine.voxel_schedule_m = params.polish_schedule_m;
    const PointCloud crop = CropMapAround(map, session_box, v.alignment.T_map_session, params.crop_margin_m);
    auto r = align::AlignSession(crop, session, pp, v.alignment.T_map_session);
    if (!r.ok()) return r.status();
    if (r->accepted) {
      v.alignment = *r;
      v.polished = true;
    }
  }
  out.verify_time_s = Seconds(t0);
  return out;
}

}  // namespace mapkeep::place

