#include "core/place/place_db.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <atomic>
#include <numeric>

#include "core/common/bytes.h"
#include "core/common/parallel.h"
#include "core/common/voxel_hash.h"

namespace mapkeep::place {

namespace {

constexpr uint32_t kDbMagic = 0x42445050u;  // "PPDB"
constexpr uint32_t kDbVersion = 1;

template <typename T>
bool Get(const std::vector<uint8_t>& in, size_t& off, T& v) {
  if (off > in.size() || in.size() - off < sizeof(T)) return false;
  std::memcpy(&v, in.data() + off, sizeof(T));
  off += sizeof(T);
  return true;
}

// Points bucketed into square 2-D tiles for window queries.
struct TileIndex {
  double x0, y0, tile;
  int nx, ny;
  std::vector<uint32_t> offsets, order;

  TileIndex(const std::vector<Eigen::Vector3f>& pts, double x0_, double y0_, double x1, double y1, double tile_)
      : x0(x0_), y0(y0_), tile(tile_) {
    nx = std::max(1, static_cast<int>(std::ceil((x1 - x0) / tile)));
    ny = std::max(1, static_cast<int>(std::ceil((y1 - y0) / tile)));
    std::vector<uint32_t> cell(pts.size());
    offsets.assign(static_cast<size_t>(nx) * ny + 1, 0);
    for (size_t i = 0; i < pts.size(); ++i) {
      const int cx = std::clamp(static_cast<int>((pts[i].x() - x0) / tile), 0, nx - 1);
      const int cy = std::clamp(static_cast<int>((pts[i].y() - y0) / tile), 0, ny - 1);
      cell[i] = static_cast<uint32_t>(cy * nx + cx);
      ++offsets[cell[i] + 1];
    }
    for (size_t c = 1; c < offsets.size(); ++c) offsets[c] += offsets[c - 1];
    std::vector<uint32_t> cur(offsets.begin(), offsets.end() - 1);
    order.resize(pts.size());
    for (size_t i = 0; i < pts.size(); ++i) order[cur[cell[i]]++] = static_cast<uint32_t>(i);
  }

  template <typename Fn>
  void ForEachIn(double qx0, double qy0, double qx1, double qy1, Fn&& fn) const {
    const int cx0 = std::clamp(static_cast<int>(std::floor((qx0 - x0) / tile)), 0, nx - 1);
    const int cx1 = std::clamp(static_cast<int>(std::floor((qx1 - x0) / tile)), 0, nx - 1);
    const int cy0 = std::clamp(static_cast<int>(std::floor((qy0 - y0) / tile)), 0, ny - 1);
    const int cy1 = std::clamp(static_cast<int>(std::floor((qy1 - y0) / tile)), 0, ny - 1);
    for (int cy = cy0; cy <= cy1; ++cy)
      for (int cx = cx0; cx <= cx1; ++cx) {
        const size_t c = static_cast<size_t>(cy) * nx + cx;
        for (uint32_t k = offsets[c]; k < offsets[c + 1]; ++k) fn(order[k]);
      }
  }
};

}  // namespace

PlaceDatabase PlaceDatabase::Build(const PointCloud& map, const PlaceDbParams& params,
                                   const std::function<void(double)>& progress) {
  PlaceDatabase db;
  db.params_ = params;
  if (map.empty()) return db;
  // Work on the map at leaf resolution: the BEV only sees occupied leaves anyway.
  const PointCloud leaves = VoxelDownsample(map, params.dom.leaf_size_m);
  const auto& pts = leaves.points;
  Eigen::AlignedBox3f box = leaves.Bounds();
  const double bx0 = box.min().x(), by0 = box.min().y(), bx1 = box.max().x(), by1 = box.max().y();

  // 2-D ground / clearance analysis.
  const double gc = params.ground_cell_m;
  const int gx = std::max(1, static_cast<int>(std::ceil((bx1 - bx0) / gc)) + 1);
  const int gy = std::max(1, static_cast<int>(std::ceil((by1 - by0) / gc)) + 1);
  std::vector<float> ground(static_cast<size_t>(gx) * gy, std::numeric_limits<float>::infinity());
  auto gcell = [&](double x, double y) -> long {
    const int cx = static_cast<int>((x - bx0) / gc), cy = static_cast<int>((y - by0) / gc);
    if (cx < 0 || cy < 0 || cx >= gx || cy >= gy) return -1;
    return static_cast<long>(cy) * gx + cx;
  };
  for (const auto& p : pts) {
    const long c = gcell(p.x(), p.y());
    if (c >= 0) ground[c] = std::min(ground[c], p.z());
  }
  std::vector<uint8_t> blocked(ground.size(), 0);
  for (const auto& p : pts) {
    const long c = gcell(p.x(), p.y());
    if (c < 0) continue;
    const float h = p.z() - ground[c];
    if (h >= params.clearance_min_m && h <= params.clearance_max_m) blocked[c] = 1;
  }
  // The robot has a body: a place also needs its 8 neighbour cells clear.
  std::vector<uint8_t> near_blocked(blocked.size(), 0);
  for (int cy = 0; cy < gy; ++cy)
    for (int cx = 0; cx < gx; ++cx) {
      uint8_t b = 0;
      for (int dy = -1; dy <= 1 && !b; ++dy)
        for (int dx = -1; dx <= 1 && !b; ++dx) {
          const int x = cx + dx, y = cy + dy;
          if (x >= 0 && y >= 0 && x < gx && y < gy) b = blocked[static_cast<size_t>(y) * gx + x];
        }
      near_blocked[static_cast<size_t>(cy) * gx + cx] = b;
    }
  blocked.swap(near_blocked);

  // Candidate places on the grid.
  std::vector<Place> candidates;
  const double g = params.grid_spacing_m;
  for (double y = by0 + g * 0.5; y <= by1; y += g)
    for (double x = bx0 + g * 0.5; x <= bx1; x += g) {
      const long c = gcell(x, y);
      if (c < 0 || !std::isfinite(ground[c]) || blocked[c]) continue;
      Place pl;
      pl.ground_z = ground[c];
      pl.position_map = Eigen::Vector3d(x, y, ground[c] + params.sensor_height_m);
      candidates.push_back(pl);
    }

  const TileIndex tiles(pts, bx0, by0, bx1 + 1e-3, by1 + 1e-3, 10.0);
  const double half = params.dom.half_extent_m * 1.42;
  std::vector<uint8_t> keep(candidates.size(), 0);
  std::atomic<size_t> done{0};
  ParallelFor(candidates.size(), [&](size_t b, size_t e) {
    std::vector<Eigen::Vector3f> window;
    for (size_t i = b; i < e; ++i) {
      Place& pl = candidates[i];
      window.clear();
      tiles.ForEachIn(pl.position_map.x() - half, pl.position_map.y() - half, pl.position_map.x() + half,
                      pl.position_map.y() + half, [&](uint32_t k) { window.push_back(pts[k]); });
      if (static_cast<int>(window.size()) >= params.min_points_in_window) {
        Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
        T.translation() = pl.position_map;
        pl.descriptor = ComputeDescriptor(ProjectPoints(window, T, params.dom), params.descriptor);
        keep[i] = 1;
      }
      const size_t d = ++done;
      if (progress && b == 0 && (d % 64) == 0) progress(static_cast<double>(d) / candidates.size());
    }
  });
  for (size_t i = 0; i < candidates.size(); ++i)
    if (keep[i]) db.places_.push_back(std::move(candidates[i]));
  db.Index();
  if (progress) progress(1.0);
  return db;
}

void PlaceDatabase::Index() {
  cell_place_.clear();
  nx_ = ny_ = 0;
  if (places_.empty()) return;
  const double g = params_.grid_spacing_m;
  double xmin = 1e300, ymin = 1e300, xmax = -1e300, ymax = -1e300;
  for (const auto& p : places_) {
    xmin = std::min(xmin, p.position_map.x());
    ymin = std::min(ymin, p.position_map.y());
    xmax = std::max(xmax, p.position_map.x());
    ymax = std::max(ymax, p.position_map.y());
  }
  x0_ = xmin - g * 0.5;
  y0_ = ymin - g * 0.5;
  nx_ = static_cast<int>(std::floor((xmax - x0_) / g)) + 1;
  ny_ = static_cast<int>(std::floor((ymax - y0_) / g)) + 1;
  cell_place_.assign(static_cast<size_t>(nx_) * ny_, -1);
  for (size_t i = 0; i < places_.size(); ++i) {
    const int cx = static_cast<int>((places_[i].position_map.x() - x0_) / g);
    const int cy = static_cast<int>((places_[i].position_map.y() - y0_) / g);
    cell_place_[static_cast<size_t>(cy) * nx_ + cx] = static_cast<int32_t>(i);
  }
}

int PlaceDatabase::Nearest(double x, double y, double max_distance_m) const {
  if (places_.empty()) return -1;
  const double g = params_.grid_spacing_m;
  const int cx = static_cast<int>(std::floor((x - x0_) / g));
  const int cy = static_cast<int>(std::floor((y - y0_) / g));
  const int reach = static_cast<int>(std::ceil(max_distance_m / g)) + 1;
  int best = -1;
  double best_d = max_distance_m * max_distance_m;
  for (int dy = -reach; dy <= reach; ++dy)
    for (int dx = -reach; dx <= reach; ++dx) {
      const int ix = cx + dx, iy = cy + dy;
      if (ix < 0 || iy < 0 || ix >= nx_ || iy >= ny_) continue;
      const int32_t p = cell_place_[static_cast<size_t>(iy) * nx_ + ix];
      if (p < 0) continue;
      const double d = (places_[p].position_map.head<2>() - Eigen::Vector2d(x, y)).squaredNorm();
      if (d <= best_d) best_d = d, best = p;
    }
  return best;
}

std::vector<uint8_t> PlaceDatabase::Serialize() const {
  std::vector<uint8_t> out;
  PutBytes(out, kDbMagic);
  PutBytes(out, kDbVersion);
  PutBytes(out, params_.grid_spacing_m);
  PutBytes(out, params_.sensor_height_m);
  PutBytes(out, params_.dom.leaf_size_m);
  PutBytes(out, params_.dom.half_extent_m);
  PutBytes(out, params_.dom.z_min_m);
  PutBytes(out, params_.dom.z_max_m);
  PutBytes(out, static_cast<int32_t>(params_.dom.image_size_px));
  PutBytes(out, static_cast<uint64_t>(places_.size()));
  for (const auto& p : places_) {
    PutBytes(out, p.position_map.x());
    PutBytes(out, p.position_map.y());
    PutBytes(out, p.position_map.z());
    PutBytes(out, p.ground_z);
    AppendDescriptorBytes(p.descriptor, out);
  }
  return out;
}

Result<PlaceDatabase> PlaceDatabase::Deserialize(const std::vector<uint8_t>& bytes) {
  PlaceDatabase db;
  size_t off = 0;
  uint32_t magic = 0, version = 0;
  int32_t image = 0;
  uint64_t n = 0;
  if (!Get(bytes, off, magic) || magic != kDbMagic)
    return Status::Corruption("place database: bad magic (not a mapkeep place database)");
  if (!Get(bytes, off, version) || version != kDbVersion)
    return Status::Unsupported("place database: format version " + std::to_string(version) + " unknown");
  if (!Get(bytes, off, db.params_.grid_spacing_m) || !Get(bytes, off, db.params_.sensor_height_m) ||
      !Get(bytes, off, db.params_.dom.leaf_size_m) || !Get(bytes, off, db.params_.dom.half_extent_m) ||
      !Get(bytes, off, db.params_.dom.z_min_m) || !Get(bytes, off, db.params_.dom.z_max_m) ||
      !Get(bytes, off, image) || !Get(bytes, off, n))
    return Status::Corruption("place database: truncated header");
  if (!(db.params_.grid_spacing_m > 0.01f) || !(db.params_.grid_spacing_m < 1e4f) || image <= 0 || image > 4096)
    return Status::Corruption("place database: invalid parameters in header");
  db.params_.dom.image_size_px = image;
  // Each place takes at least 32 + 10 bytes: bound n by the bytes left before allocating.
  if (n > (bytes.size() - off) / 42) return Status::Corruption("place database: place count exceeds the data");
  db.places_.resize(n);
  for (auto& p : db.places_) {
    if (!Get(bytes, off, p.position_map.x()) || !Get(bytes, off, p.position_map.y()) ||
        !Get(bytes, off, p.position_map.z()) || !Get(bytes, off, p.ground_z) ||
        !ParseDescriptorBytes(bytes.data(), bytes.size(), off, p.descriptor))
      return Status::Corruption("place database: truncated or malformed place record");
    if (!p.position_map.allFinite() || !std::isfinite(p.ground_z) || p.position_map.cwiseAbs().maxCoeff() > 1e7)
      return Status::Corruption("place database: place position is not finite or beyond 10,000 km");
  }
  // The grid index must stay small: bound the extent in cells before building it.
  if (!db.places_.empty()) {
    double xmin = 1e300, ymin = 1e300, xmax = -1e300, ymax = -1e300;
    for (const auto& p : db.places_) {
      xmin = std::min(xmin, p.position_map.x());
      xmax = std::max(xmax, p.position_map.x());
      ymin = std::min(ymin, p.position_map.y());
      ymax = std::max(ymax, p.position_map.y());
    }
    const double cells = ((xmax - xmin) / db.params_.grid_spacing_m + 2) * ((ymax - ymin) / db.params_.grid_spacing_m + 2);
    if (!(cells < 16e6))  // 16 km x 16 km at 4 m spacing
      return Status::Corruption("place database: places span " + std::to_string(cells) +
                                " grid cells (corrupt positions or spacing)");
  }
  db.Index();
  return db;
}

std::vector<QueryKeyframe> BuildKeyframes(const std::vector<PointCloud>& scans_sensor,
                                          const std::vector<Eigen::Isometry3d>& T_session_scan,
                                          const KeyframeParams& params) {
  std::vector<QueryKeyframe> out;
  const size_t n = std::min(scans_sensor.size(), T_session_scan.size());
  DynamicOctreeMap dom(params.dom);
  double travel_since = 0;
  Eigen::Isometry3d last_kf_pose = Eigen::Isometry3d::Identity();
  std::vector<float> heights;
  for (size_t i = 0; i < n && static_cast<int>(out.size()) < params.max_keyframes; ++i) {
    const Eigen::Isometry3d& T = T_session_scan[i];
    if (i > 0) {
      const Eigen::Isometry3d step = T_session_scan[i - 1].inverse() * T;
      dom.MotionUpdate(step, T);
      travel_since += step.translation().norm();
    }
    dom.Integrate(scans_sensor[i].points, T);
    const bool first = out.empty() && static_cast<int>(i) + 1 >= params.min_scans_before_first;
    const bool later = !out.empty() && travel_since >= params.keyframe_spacing_m &&
                       (T.translation() - last_kf_pose.translation()).norm() >= params.keyframe_spacing_m * 0.5;
    if (!first && !later) continue;
    QueryKeyframe kf;
    kf.T_session_robot = T;
    kf.descriptor = ComputeDescriptor(dom.Project(T), params.descriptor);
    kf.offsets.push_back(Eigen::Vector2d::Zero());
    kf.shifted.push_back(kf.descriptor);
    for (int oy = -params.query_offset_steps; oy <= params.query_offset_steps; ++oy)
      for (int ox = -params.query_offset_steps; ox <= params.query_offset_steps; ++ox) {
        if (ox == 0 && oy == 0) continue;
        const Eigen::Vector2d o(ox * params.query_offset_m, oy * params.query_offset_m);
        Eigen::Isometry3d Ts = YawOnly(T);
        Ts.translation() += Ts.linear() * Eigen::Vector3d(o.x(), o.y(), 0.0);
        Ts.linear() = T.linear();  // same axes as the centred projection
        kf.offsets.push_back(o);
        kf.shifted.push_back(ComputeDescriptor(dom.Project(Ts), params.descriptor));
      }
    // Sensor height above the ground it sees: low percentile of z (gravity-aligned sensor
    // frame) of returns within 8 m horizontally.
    heights.clear();
    const Eigen::Matrix3d R = T.linear() * YawOnly(T).linear().transpose();  // roll/pitch part
    for (const auto& p : scans_sensor[i].points) {
      if (p.head<2>().squaredNorm() > 64.0f) continue;
      heights.push_back(static_cast<float>((R * p.cast<double>()).z()));
    }
    if (heights.size() > 20) {
      const size_t k = heights.size() / 20;
      std::nth_element(heights.begin(), heights.begin() + k, heights.end());
      kf.ground_height_below_sensor_m = -heights[k];
    }
    out.push_back(std::move(kf));
    travel_since = 0;
    last_kf_pose = T;
  }
  return out;
}

std::vector<StartCandidate> LocateSession(const PlaceDatabase& db,
                                          const std::vector<QueryKeyframe>& keyframes,
                                          const LocateParams& params) {
  std::vector<StartCandidate> hyps;
  const auto& places = db.places();
  if (places.empty() || keyframes.empty()) return hyps;
  const double max_off = params.max_predicted_offset_m > 0 ? params.max_predicted_offset_m
                                                           : db.params().grid_spacing_m;
  const size_t K = std::min<size_t>(params.candidates_per_keyframe, places.size());
  // dist[k][o][j]: keyframe k's descriptor centred at offset o vs place j.
  std::vector<std::vector<std::vector<float>>> dist(keyframes.size());
  for (size_t k = 0; k < keyframes.size(); ++k) {
    const auto& kf = keyframes[k];
    const size_t no = std::max<size_t>(1, kf.shifted.size());
    dist[k].assign(no, std::vector<float>(places.size()));
    for (size_t o = 0; o < no; ++o) {
      const PlaceDescriptor& d = kf.shifted.empty() ? kf.descriptor : kf.shifted[o];
      ParallelFor(places.size(), [&](size_t b, size_t e) {
        for (size_t j = b; j < e; ++j) dist[k][o][j] = DescriptorDistance(d, places[j].descriptor);
      });
    }
  }
  auto offset_of = [&](size_t k, size_t o) {
    return keyframes[k].offsets.empty() ? Eigen::Vector2d::Zero() : keyframes[k].offsets[o];
  };
  for (size_t k = 0; k < keyframes.size(); ++k) {
    // Seeds: the best (place, offset) pairs of this keyframe.
    const size_t no = dist[k].size();
    std::vector<uint32_t> order(places.size() * no);
    std::iota(order.begin(), order.end(), 0u);
    const size_t KK = std::min(order.size(), K * no);
    std::partial_sort(order.begin(), order.begin() + KK, order.end(), [&](uint32_t a, uint32_t b) {
      return dist[k][a % no][a / no] < dist[k][b % no][b / no];
    });
    const Eigen::Isometry3d T_session_robot = YawOnly(keyframes[k].T_session_robot);
    std::vector<uint32_t> seeded;
    for (size_t r = 0; r < KK && seeded.size() < K; ++r) {
      const uint32_t j = order[r] / no, o = order[r] % no;
      if (std::find(seeded.begin(), seeded.end(), j) != seeded.end()) continue;  // best offset per place
      seeded.push_back(j);
      const Place& pl = places[j];
      const PlaceDescriptor& qd = keyframes[k].shifted.empty() ? keyframes[k].descriptor : keyframes[k].shifted[o];
      const double psi = RelativeYaw(qd, pl.descriptor);
      Eigen::Isometry3d T_map_robot = Eigen::Isometry3d::Identity();
      T_map_robot.linear() = Eigen::AngleAxisd(psi, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      // The shifted centre (robot + offset, robot axes) is at the place.
      const Eigen::Vector2d off = offset_of(k, o);
      const Eigen::Vector3d centre(pl.position_map.x(), pl.position_map.y(),
                                   pl.ground_z + keyframes[k].ground_height_below_sensor_m);
      T_map_robot.translation() = centre - T_map_robot.linear() * Eigen::Vector3d(off.x(), off.y(), 0.0);
      StartCandidate c;
      c.T_map_session = T_map_robot * T_session_robot.inverse();
      c.seed_place = static_cast<int>(j);
      double sum = 0;
      int matched = 0;
      for (size_t m = 0; m < keyframes.size(); ++m) {
        // Keyframe m's centre (of all its shifted ones) that falls nearest to a place.
        const Eigen::Isometry3d T_m = c.T_map_session * YawOnly(keyframes[m].T_session_robot);
        int best_j = -1;
        size_t best_o = 0;
        double best_d2 = 1e300;
        for (size_t o2 = 0; o2 < dist[m].size(); ++o2) {
          const Eigen::Vector2d off2 = offset_of(m, o2);
          const Eigen::Vector3d q = T_m * Eigen::Vector3d(off2.x(), off2.y(), 0.0);
          const int jj = db.Nearest(q.x(), q.y(), max_off);
          if (jj < 0) continue;
          const double d2 = (places[jj].position_map.head<2>() - q.head<2>()).squaredNorm();
          if (d2 < best_d2) best_d2 = d2, best_j = jj, best_o = o2;
        }
        if (best_j < 0) {
          sum += 1.0;  // no place there: as bad as an unrelated place
          continue;
        }
        sum += dist[m][best_o][best_j];
        ++matched;
      }
      c.matched_keyframes = matched;
      c.score = sum / static_cast<double>(keyframes.size());
      hyps.push_back(c);
    }
  }
  std::sort(hyps.begin(), hyps.end(), [](const StartCandidate& a, const StartCandidate& b) { return a.score < b.score; });
  std::vector<StartCandidate> out;
  for (const auto& h : hyps) {
    bool dup = false;
    for (const auto& o : out) {
      const double dt = (h.T_map_session.translation() - o.T_map_session.translation()).head<2>().norm();
      const Eigen::Matrix3d dR = h.T_map_session.linear().transpose() * o.T_map_session.linear();
      const double dyaw = std::abs(std::atan2(dR(1, 0), dR(0, 0)));
      if (dt < params.merge_distance_m && dyaw < 15.0 * M_PI / 180.0) dup = true;
    }
    if (!dup) out.push_back(h);
    if (static_cast<int>(out.size()) >= params.max_results) break;
  }
  return out;
}

}  // namespace mapkeep::place
