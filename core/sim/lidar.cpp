// The ray-casting LiDAR and sessions: trajectory along the route, odometry drift, session frame,
// per-point noise and segmentation-like labels.

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim {

using internal::Hash;
using internal::ToGauss;
using internal::ToUnit;
namespace sem = semantic;

double LidarParams::FovUpDeg() const {
  if (!elevation_deg.empty()) return *std::max_element(elevation_deg.begin(), elevation_deg.end());
  if (fov_up_deg != 0.0 || fov_down_deg != 0.0) return fov_up_deg;
  switch (beams) {
    case 16: return 15.0;
    case 64: return 2.0;
    case 128: return 22.5;
    default: return 15.0;
  }
}
double LidarParams::FovDownDeg() const {
  if (!elevation_deg.empty()) return *std::min_element(elevation_deg.begin(), elevation_deg.end());
  if (fov_up_deg != 0.0 || fov_down_deg != 0.0) return fov_down_deg;
  switch (beams) {
    case 16: return -15.0;
    case 64: return -24.8;
    case 128: return -22.5;
    default: return -25.0;
  }
}
int LidarParams::Columns() const {
  return std::max(1, static_cast<int>(std::lround(360.0 / std::max(1e-3, azimuth_resolution_deg))));
}

std::vector<double> LidarParams::BeamElevationsRad() const {
  std::vector<double> elev(beams);
  if (!elevation_deg.empty()) {
    for (int b = 0; b < beams && b < static_cast<int>(elevation_deg.size()); ++b)
      elev[b] = elevation_deg[b] * M_PI / 180.0;
    return elev;
  }
  const double up = FovUpDeg() * M_PI / 180.0, down = FovDownDeg() * M_PI / 180.0;
  for (int b = 0; b < beams; ++b) elev[b] = beams == 1 ? 0.0 : down + (up - down) * b / (beams - 1);
  return elev;
}

Result<LidarParams> LidarPreset(const std::string& name) {
  LidarParams p;
  for (int b : {16, 32, 64, 128})
    if (name == "uniform" + std::to_string(b)) {
      p.beams = b;
      return p;
    }
  if (name == "vlp16") {
    p.beams = 16;  // +-15 deg every 2 deg (the real VLP-16 is uniform)
    for (int b = 0; b < 16; ++b) p.elevation_deg.push_back(-15.0 + 2.0 * b);
    return p;
  }
  if (name == "vlp32c") {
    // Shaped like the Velodyne VLP-32C's published table: 1/3 deg steps around the horizon,
    // sparse above and below.
    p.beams = 32;
    p.elevation_deg = {-25.0,  -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667,
                       -4.0,   -3.667,  -3.333, -3.0,   -2.667, -2.333, -2.0,   -1.667,
                       -1.333, -1.0,    -0.667, -0.333, 0.0,    0.333,  0.667,  1.0,
                       1.333,  1.667,   2.333,  3.333,  4.667,  7.0,    10.333, 15.0};
    return p;
  }
  if (name == "hdl64e") {
    // HDL-64E-like: an upper block of 32 beams +2 .. -8.33 deg, a lower block of 32 beams
    // -8.83 .. -24.33 deg (0.5 deg steps).
    p.beams = 64;
    for (int b = 0; b < 32; ++b) p.elevation_deg.push_back(2.0 - b * (10.33 / 31.0));
    for (int b = 0; b < 32; ++b) p.elevation_deg.push_back(-8.83 - b * 0.5);
    return p;
  }
  if (name == "os128") {
    // 128 beams over +-22.5 deg, 64 of them within +-5 deg.
    p.beams = 128;
    for (int b = 0; b < 32; ++b) p.elevation_deg.push_back(-22.5 + b * (17.5 / 32.0));
    for (int b = 0; b < 64; ++b) p.elevation_deg.push_back(-5.0 + b * (10.0 / 63.0));
    for (int b = 0; b < 32; ++b) p.elevation_deg.push_back(5.0 + (b + 1) * (17.5 / 32.0));
    return p;
  }
  return Status::InvalidArgument("unknown sensor model '" + name +
                                 "' (expected uniform16, uniform32, uniform64, uniform128, vlp16, "
                                 "vlp32c, hdl64e or os128)");
}

size_t SimSession::num_points() const {
  size_t n = 0;
  for (const auto& s : scans) n += s.size();
  return n;
}

std::vector<Eigen::Vector3d> SimSession::SensorPositionsMap() const {
  std::vector<Eigen::Vector3d> out;
  out.reserve(T_session_scan_true.size());
  for (const auto& T : T_session_scan_true) out.push_back((T_map_session * T).translation());
  return out;
}

namespace {

using internal::RouteAt;
using internal::RouteLength;

// A plausible wrong class, as a segmentation network would confuse it.
uint16_t ConfusedClass(uint16_t c, uint64_t h) {
  switch (c) {
    case sem::kCar: return (h & 1) ? sem::kTruck : sem::kOtherVehicle;
    case sem::kTruck:
    case sem::kOtherVehicle: return sem::kCar;
    case sem::kPerson: return sem::kBicyclist;
    case sem::kBicycle: return sem::kMotorcycle;
    case sem::kBuilding: return sem::kOtherStructure;
    case sem::kOtherStructure: return sem::kBuilding;
    case sem::kFence: return sem::kBuilding;
    case sem::kVegetation: return sem::kTerrain;
    case sem::kTrunk: return sem::kPole;
    case sem::kPole: return sem::kTrunk;
    case sem::kTrafficSign: return sem::kPole;
    case sem::kOtherObject: return sem::kPole;
    case sem::kRoad: return sem::kParking;
    case sem::kParking: return sem::kRoad;
    case sem::kSidewalk: return sem::kRoad;
    case sem::kTerrain: return sem::kVegetation;
    default: return sem::kOtherObject;
  }
}

constexpr uint16_t kNoiseClasses[] = {sem::kCar,     sem::kPerson,   sem::kRoad,     sem::kSidewalk,
                                      sem::kBuilding, sem::kFence,    sem::kVegetation, sem::kTrunk,
                                      sem::kTerrain, sem::kPole,     sem::kTrafficSign, sem::kParking,
                                      sem::kOtherStructure, sem::kOtherObject, sem::kBicycle};

double Reflectivity(uint16_t c) {
  switch (c) {
    case sem::kRoad: case sem::kParking: return 0.15;
    case sem::kSidewalk: return 0.3;
    case sem::kTerrain: return 0.35;
    case sem::kBuilding: return 0.45;
    case sem::kVegetation: return 0.55;
    case sem::kTrunk: return 0.3;
    case sem::kTrafficSign: return 0.95;
    case sem::kCar: case sem::kTruck: case sem::kOtherVehicle: return 0.6;
    case sem::kPole: return 0.5;
    case sem::kFence: return 0.4;
    default: return 0.4;
  }
}

std::string IsoDate(int64_t days_since_2026_01_01, int seconds_of_day) {
  // Civil-from-days (H. Hinnant), 2026-01-01 is day 20454 since 1970-01-01.
  int64_t z = days_since_2026_01_01 + 20454 + 719468;
  const int64_t era = (z >= 0 ? z : z - 146096) / 146097;
  const unsigned doe = static_cast<unsigned>(z - era * 146097);
  const unsigned yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
  int64_t y = static_cast<int64_t>(yoe) + era * 400;
  const unsigned doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
  const unsigned mp = (5 * doy + 2) / 153;
  const unsigned d = doy - (153 * mp + 2) / 5 + 1;
  const unsigned m = mp < 10 ? mp + 3 : mp - 9;
  if (m <= 2) ++y;
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04lld-%02u-%02uT%02d:%02d:%02dZ", static_cast<long long>(y), m, d,
                seconds_of_day / 3600, (seconds_of_day / 60) % 60, seconds_of_day % 60);
  return buf;
}

}  // namespace

Result<SimSession> SimulateSession(const World& world, const SessionParams& params,
                                   const LidarParams& lidar) {
  if (params.epoch < 0 || params.epoch >= world.num_epochs)
    return Status::InvalidArgument("session epoch " + std::to_string(params.epoch) +
                                   " is outside the world's " + std::to_string(world.num_epochs) +
                                   " epochs");
  if (params.num_scans < 1 || params.num_scans > 100000)
    return Status::InvalidArgument("num_scans must be in [1, 100000]");
  if (lidar.beams != 16 && lidar.beams != 32 && lidar.beams != 64 && lidar.beams != 128)
    return Status::InvalidArgument("lidar beams must be 16, 32, 64 or 128, got " +
                                   std::to_string(lidar.beams));
  if (!(lidar.max_range_m > lidar.min_range_m) || lidar.min_range_m < 0.0)
    return Status::InvalidArgument("lidar range must satisfy 0 <= min_range_m < max_range_m");
  if (!lidar.elevation_deg.empty() &&
      static_cast<int>(lidar.elevation_deg.size()) != lidar.beams)
    return Status::InvalidArgument("lidar elevation_deg has " +
                                   std::to_string(lidar.elevation_deg.size()) +
                                   " entries for " + std::to_string(lidar.beams) + " beams");
  for (double e : lidar.elevation_deg)
    if (!std::isfinite(e) || e < -90.0 || e > 90.0)
      return Status::InvalidArgument("lidar elevation_deg entries must be in [-90, 90] deg");
  if (lidar.FovUpDeg() <= lidar.FovDownDeg())
    return Status::InvalidArgument("lidar fov_up_deg must exceed fov_down_deg");
  if (params.label_noise < 0 || params.label_noise > 1 || params.object_confusion < 0 ||
      params.object_confusion > 1 || lidar.dropout < 0 || lidar.dropout >= 1)
    return Status::InvalidArgument("label_noise, object_confusion and dropout must be in [0, 1]");
  if (world.route_xy_m.size() < 2) return Status::InvalidArgument("world has no route");
  if (params.scan_spacing_m <= 0.0 || params.speed_mps <= 0.0)
    return Status::InvalidArgument("scan_spacing_m and speed_mps must be positive");

  const int epoch = params.epoch;
  const uint64_t seed = Hash(params.seed, 0x5E55ull, static_cast<uint64_t>(epoch));
  SimSession out;
  out.epoch = epoch;
  out.robot = params.robot;
  out.lidar = lidar;
  out.params = params;
  out.started_at = IsoDate(static_cast<int64_t>(std::llround(epoch * world.params.days_between_epochs)),
                           9 * 3600 + static_cast<int>(Hash(seed, 7) % 7200));

  // ---- trajectory ----
  const double path_len = (params.num_scans - 1) * params.scan_spacing_m;
  const double start = params.route_start_m >= 0.0 ? params.route_start_m
                       : epoch < static_cast<int>(world.epoch_route_start_m.size())
                           ? world.epoch_route_start_m[epoch]
                           : epoch * std::max(params.scan_spacing_m,
                                              path_len * (1.0 - params.overlap_with_previous));
  const double total = RouteLength(world.route_xy_m);
  std::vector<Isometry3d> T_map_scan(params.num_scans);
  for (int i = 0; i < params.num_scans; ++i) {
    double s = start + i * params.scan_spacing_m;
    if (params.reverse) s = total - s;
    Eigen::Vector2d p = Eigen::Vector2d::Zero();
    double yaw = 0.0;
    RouteAt(world.route_xy_m, s, &p, &yaw);
    if (params.reverse) yaw += M_PI;
    T_map_scan[i] = MakeTransform(p.x(), p.y(), world.GroundHeight(p.x(), p.y()) + lidar.mount_height_m,
                                  yaw);
    out.times_s.push_back(i * params.scan_spacing_m / params.speed_mps);
  }
  // ---- session frame ----
  const double u_yaw = 2.0 * ToUnit(Hash(seed, 11)) - 1.0;
  const double u_x = 2.0 * ToUnit(Hash(seed, 12)) - 1.0, u_y = 2.0 * ToUnit(Hash(seed, 13)) - 1.0;
  const Isometry3d offset = MakeTransform(u_x * params.session_shift_max_m,
                                          u_y * params.session_shift_max_m, 0.0,
                                          u_yaw * params.session_yaw_max_deg * M_PI / 180.0);
  out.T_map_session = params.session_frame_at_start ? T_map_scan[0] * offset : offset;
  const Isometry3d T_session_map = out.T_map_session.inverse();
  for (int i = 0; i < params.num_scans; ++i)
    out.T_session_scan_true.push_back(T_session_map * T_map_scan[i]);
  // ---- odometry drift: each relative motion gets a random error ----
  out.T_session_scan.push_back(out.T_session_scan_true[0]);
  for (int i = 1; i < params.num_scans; ++i) {
    const Isometry3d rel = out.T_session_scan_true[i - 1].inverse() * out.T_session_scan_true[i];
    const double dist = rel.translation().norm();
    const double st = params.drift_translation_per_m * std::sqrt(dist);
    const double sy = params.drift_yaw_deg_per_m * std::sqrt(dist) * M_PI / 180.0;
    const uint64_t h = Hash(seed, 21, static_cast<uint64_t>(i));
    const Isometry3d err = MakeTransform(st * ToGauss(Hash(h, 1), Hash(h, 2)),
                                         st * ToGauss(Hash(h, 3), Hash(h, 4)),
                                         0.3 * st * ToGauss(Hash(h, 5), Hash(h, 6)),
                                         sy * ToGauss(Hash(h, 7), Hash(h, 8)));
    out.T_session_scan.push_back(out.T_session_scan.back() * rel * err);
  }
  if (params.write_initial_guess) {
    const Isometry3d noise = MakeTransform(
        params.guess_translation_sigma_m * ToGauss(Hash(seed, 31), Hash(seed, 32)),
        params.guess_translation_sigma_m * ToGauss(Hash(seed, 33), Hash(seed, 34)), 0.0,
        params.guess_yaw_sigma_deg * M_PI / 180.0 * ToGauss(Hash(seed, 35), Hash(seed, 36)));
    out.initial_guess = out.T_map_session * noise;
  }

  // ---- the scene ----
  const EpochScene scene(world, epoch);
  std::vector<const Object*> movers;
  for (const Object& o : world.objects)
    if (o.ExistsIn(epoch) && o.moving()) movers.push_back(&o);
  // Per-object confusion (per session).
  const int beams = lidar.beams, cols = lidar.Columns();
  const std::vector<double> elev = lidar.BeamElevationsRad();
  std::vector<Eigen::Vector3d> dirs_scan(static_cast<size_t>(beams) * cols);
  for (int b = 0; b < beams; ++b)
    for (int c = 0; c < cols; ++c) {
      const double az = 2.0 * M_PI * c / cols;
      dirs_scan[static_cast<size_t>(b) * cols + c] =
          Eigen::Vector3d(std::cos(elev[b]) * std::cos(az), std::cos(elev[b]) * std::sin(az),
                          std::sin(elev[b]));
    }

  struct RayOut {
    float x, y, z, intensity, confidence;
    uint32_t instance;
    uint16_t label, true_label;
    uint8_t state, valid;
  };
  std::vector<RayOut> rays(dirs_scan.size());
  for (int i = 0; i < params.num_scans; ++i) {
    const Isometry3d& T = T_map_scan[i];
    const double t_s = out.times_s[i];
    std::vector<internal::WorldPrim> extra;
    for (const Object* o : movers) {
      const Isometry3d Tm = world.ObjectPose(*o, epoch, t_s);
      if ((Tm.translation() - T.translation()).norm() > lidar.max_range_m + 10.0) continue;
      internal::AppendPrims(*o, Tm, extra);
    }
    const Eigen::Matrix3d R = T.linear();
    const Eigen::Vector3d origin = T.translation();
    const uint64_t scan_seed = Hash(seed, 41, static_cast<uint64_t>(i));
    ParallelFor(
        rays.size(),
        [&](size_t begin, size_t end) {
          for (size_t r = begin; r < end; ++r) {
            RayOut& ro = rays[r];
            ro.valid = 0;
            const Eigen::Vector3d d = R * dirs_scan[r];
            const auto hit = internal::SceneAccess::Cast(scene, origin, d, lidar.max_range_m, extra);
            if (!hit || hit->range_m < lidar.min_range_m) continue;
            const uint64_t h = Hash(scan_seed, r);
            if (ToUnit(Hash(h, 1)) < lidar.dropout) continue;
            const double range = hit->range_m + lidar.range_noise_sigma_m * ToGauss(Hash(h, 2), Hash(h, 3));
            if (range < lidar.min_range_m || range > lidar.max_range_m) continue;
            const Eigen::Vector3d p = dirs_scan[r] * range;
            const Eigen::Vector3d hp = origin + d * hit->range_m;
            uint16_t cls = hit->semantic_class;
            State state = State::kStatic;
            const Object* obj = hit->instance ? world.FindObject(hit->instance) : nullptr;
            if (obj) {
              state = obj->state[epoch];
            } else {
              cls = world.GroundClass(hp.x(), hp.y());
            }
            // Labels like a segmentation network's.
            uint16_t label = cls;
            double conf = 0.7 + 0.3 * ToUnit(Hash(h, 4));
            if (obj && obj->moving() && params.label_moving_classes)
              label = cls == sem::kPerson ? sem::kMovingPerson : cls == sem::kCar ? sem::kMovingCar : cls;
            if (obj && ToUnit(Hash(seed, 51, obj->id)) < params.object_confusion) {
              label = ConfusedClass(cls, Hash(seed, 52, obj->id));
              conf = 0.4 + 0.4 * ToUnit(Hash(h, 5));
            }
            if (ToUnit(Hash(h, 6)) < params.label_noise) {
              const uint16_t n = kNoiseClasses[Hash(h, 7) % std::size(kNoiseClasses)];
              label = n == label ? ConfusedClass(label, Hash(h, 8)) : n;
              conf = 0.1 + 0.5 * ToUnit(Hash(h, 9));
            }
            const double cosi = std::abs(hit->normal.dot(d));
            const double inten = Reflectivity(cls) * (0.35 + 0.65 * cosi) + 0.03 * ToGauss(Hash(h, 10), Hash(h, 11));
            ro.x = static_cast<float>(p.x());
            ro.y = static_cast<float>(p.y());
            ro.z = static_cast<float>(p.z());
            ro.intensity = static_cast<float>(std::clamp(inten, 0.0, 1.0));
            ro.confidence = static_cast<float>(conf);
            ro.instance = hit->instance;
            ro.label = label;
            ro.true_label = cls;
            ro.state = static_cast<uint8_t>(state);
            ro.valid = 1;
          }
        },
        params.num_threads);
    PointCloud scan;
    std::vector<uint8_t> states;
    std::vector<uint16_t> truth;
    size_t n = 0;
    for (const RayOut& ro : rays) n += ro.valid;
    scan.Reserve(n);
    scan.points.reserve(n);
    scan.intensity.reserve(n);
    scan.label.reserve(n);
    scan.instance.reserve(n);
    scan.confidence.reserve(n);
    states.reserve(n);
    truth.reserve(n);
    for (const RayOut& ro : rays) {
      if (!ro.valid) continue;
      scan.points.emplace_back(ro.x, ro.y, ro.z);
      scan.intensity.push_back(ro.intensity);
      scan.label.push_back(ro.label);
      scan.instance.push_back(ro.instance);
      scan.confidence.push_back(ro.confidence);
      states.push_back(ro.state);
      truth.push_back(ro.true_label);
    }
    out.scans.push_back(std::move(scan));
    out.states.push_back(std::move(states));
    out.true_labels.push_back(std::move(truth));
  }
  return out;
}

PointCloud SessionCloudMap(const SimSession& session, std::vector<uint8_t>* states_out) {
  PointCloud all;
  if (states_out) states_out->clear();
  for (size_t i = 0; i < session.scans.size(); ++i) {
    PointCloud c = Transformed(session.scans[i], session.T_map_session * session.T_session_scan_true[i]);
    all.Append(c);
    if (states_out) states_out->insert(states_out->end(), session.states[i].begin(), session.states[i].end());
  }
  return all;
}

}  // namespace mapkeep::sim
