// Procedural site generation: layout (lots and roads), ground relief, objects and their epochs.

#include <algorithm>
#include <cmath>

#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim {

using internal::Rng;
namespace sem = semantic;

const char* SitePresetName(SitePreset p) {
  switch (p) {
    case SitePreset::kBlock: return "block";
    case SitePreset::kCampus: return "campus";
    case SitePreset::kDistrict: return "district";
    case SitePreset::kTown: return "town";
  }
  return "unknown";
}

Result<SitePreset> ParseSitePreset(const std::string& name) {
  if (name == "block") return SitePreset::kBlock;
  if (name == "campus") return SitePreset::kCampus;
  if (name == "district") return SitePreset::kDistrict;
  if (name == "town") return SitePreset::kTown;
  return Status::InvalidArgument("unknown site preset '" + name +
                                 "' (expected block, campus, district or town)");
}

const char* StateName(State s) {
  switch (s) {
    case State::kStatic: return "static";
    case State::kQuasiStatic: return "quasi-static";
    case State::kDynamic: return "dynamic";
  }
  return "unknown";
}

const char* ObjectKindName(ObjectKind k) {
  switch (k) {
    case ObjectKind::kBuilding: return "building";
    case ObjectKind::kExtension: return "extension";
    case ObjectKind::kWall: return "wall";
    case ObjectKind::kFence: return "fence";
    case ObjectKind::kTree: return "tree";
    case ObjectKind::kBush: return "bush";
    case ObjectKind::kPole: return "pole";
    case ObjectKind::kSign: return "sign";
    case ObjectKind::kParkedCar: return "parked_car";
    case ObjectKind::kParkedBike: return "parked_bike";
    case ObjectKind::kBin: return "bin";
    case ObjectKind::kBoards: return "boards";
    case ObjectKind::kContainer: return "container";
    case ObjectKind::kPedestrian: return "pedestrian";
    case ObjectKind::kMovingCar: return "moving_car";
    case ObjectKind::kTrailer: return "trailer";
    case ObjectKind::kStandingPerson: return "standing_person";
    case ObjectKind::kLeadCar: return "lead_car";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------------
// Heightfield

double Heightfield::HeightAt(double x, double y) const {
  if (nx < 2 || ny < 2) return 0.0;
  double gx = (x - origin_m.x()) / cell_m, gy = (y - origin_m.y()) / cell_m;
  gx = std::clamp(gx, 0.0, static_cast<double>(nx - 1) - 1e-9);
  gy = std::clamp(gy, 0.0, static_cast<double>(ny - 1) - 1e-9);
  const int ix = static_cast<int>(gx), iy = static_cast<int>(gy);
  const double u = gx - ix, v = gy - iy;
  const double h00 = height_m[static_cast<size_t>(iy) * nx + ix];
  const double h10 = height_m[static_cast<size_t>(iy) * nx + ix + 1];
  const double h01 = height_m[static_cast<size_t>(iy + 1) * nx + ix];
  const double h11 = height_m[static_cast<size_t>(iy + 1) * nx + ix + 1];
  // Two triangles split along the (0,0)-(1,1) diagonal.
  if (u >= v) return h00 + u * (h10 - h00) + v * (h11 - h10);
  return h00 + v * (h01 - h00) + u * (h11 - h01);
}

// ---------------------------------------------------------------------------------------------
// World queries

namespace {

// Interior road lines (local coordinates, relative to the site centre).
std::vector<double> RoadLines(const World& w) {
  std::vector<double> lines;
  const double half = 0.5 * w.lots_per_side * w.lot_size_m;
  for (int k = 1; k < w.lots_per_side; ++k) lines.push_back(-half + k * w.lot_size_m);
  return lines;
}


}  // namespace

uint16_t World::GroundClass(double x, double y) const {
  if (params.preset == SitePreset::kTown) return internal::TownGroundClass(*this, x, y);
  const Eigen::Vector2d c = params.origin_xy_m;
  const double lx = x - c.x(), ly = y - c.y();
  const double half = 0.5 * lots_per_side * lot_size_m;
  // Distance to the nearest interior road line (-half + k * lot, k = 1 .. n-1), no allocation.
  auto line_dist = [&](double v) {
    if (lots_per_side < 2) return 1e18;
    const double k = std::clamp(std::round((v + half) / lot_size_m), 1.0,
                                static_cast<double>(lots_per_side - 1));
    return std::abs(v - (-half + k * lot_size_m));
  };
  const double dx = line_dist(lx), dy = line_dist(ly);
  // Roads span the whole site (both axes).
  double d = 1e18;
  if (std::abs(ly) <= half) d = std::min(d, dx);
  if (std::abs(lx) <= half) d = std::min(d, dy);
  const double hw = 0.5 * road_width_m;
  if (d < hw - 2.2) return sem::kRoad;
  if (d < hw) {
    // Parking lanes, except across intersections (there: road).
    if (dx < hw && dy < hw + sidewalk_width_m) return sem::kRoad;
    if (dy < hw && dx < hw + sidewalk_width_m) return sem::kRoad;
    return sem::kParking;
  }
  if (d < hw + sidewalk_width_m) return sem::kSidewalk;
  return sem::kTerrain;
}

const Object* World::FindObject(uint32_t id) const {
  // Ids are assigned densely in generation order: objects[id - 1].
  if (id >= 1 && id <= objects.size() && objects[id - 1].id == id) return &objects[id - 1];
  for (const auto& o : objects)
    if (o.id == id) return &o;
  return nullptr;
}

Isometry3d World::ObjectPose(const Object& o, int epoch, double t_s) const {
  if (epoch < 0 || epoch >= static_cast<int>(o.T_map_object.size())) return Isometry3d::Identity();
  const Isometry3d& T0 = o.T_map_object[epoch];
  if (o.moving() && epoch < static_cast<int>(o.route_start_m.size()) && route_xy_m.size() >= 2) {
    // Route-following (the lead car): along the route at speed_mps from route_start_m[epoch].
    Eigen::Vector2d p = Eigen::Vector2d::Zero();
    double yaw = 0.0;
    internal::RouteAt(route_xy_m, o.route_start_m[epoch] + o.speed_mps * std::max(0.0, t_s), &p,
                      &yaw);
    return MakeTransform(p.x(), p.y(), GroundHeight(p.x(), p.y()), yaw);
  }
  if (!o.moving() || o.path_length_m <= 0.0) return T0;
  // Back and forth along the object's x axis (a triangle wave of the arclength).
  const double L = o.path_length_m;
  double s = std::fmod(o.speed_mps * std::max(0.0, t_s), 2.0 * L);
  double yaw = YawOf(T0);
  double along = s;
  if (s > L) {
    along = 2.0 * L - s;
    yaw += M_PI;
  }
  const Eigen::Vector3d dir = T0.linear().col(0);
  const Eigen::Vector3d p = T0.translation() + dir * along;
  return MakeTransform(p.x(), p.y(), GroundHeight(p.x(), p.y()), yaw);
}

namespace internal {

void RouteAt(const std::vector<Eigen::Vector2d>& route, double s, Eigen::Vector2d* p, double* yaw) {
  double total = 0.0;
  const size_t n = route.size();
  for (size_t k = 0; k < n; ++k) total += (route[(k + 1) % n] - route[k]).norm();
  s = std::fmod(s, total);
  if (s < 0) s += total;
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector2d a = route[k], b = route[(k + 1) % n];
    const double len = (b - a).norm();
    if (s <= len || k + 1 == n) {
      const double t = std::clamp(s / len, 0.0, 1.0);
      *p = a + t * (b - a);
      *yaw = std::atan2(b.y() - a.y(), b.x() - a.x());
      return;
    }
    s -= len;
  }
}

double RouteLength(const std::vector<Eigen::Vector2d>& route) {
  double total = 0.0;
  for (size_t k = 0; k < route.size(); ++k) total += (route[(k + 1) % route.size()] - route[k]).norm();
  return total;
}

State ComputeState(const Object& o, int epoch, int num_epochs) {
  if (o.moving()) return State::kDynamic;
  if (!sem::IsMovableClass(o.semantic_class)) return State::kStatic;
  (void)epoch;
  for (int e = 0; e < num_epochs; ++e) {
    if (!o.ExistsIn(e)) return State::kQuasiStatic;
    const Isometry3d& a = o.T_map_object[0];
    const Isometry3d& b = o.T_map_object[e];
    if ((a.translation() - b.translation()).norm() > 1e-3 ||
        (a.linear() - b.linear()).norm() > 1e-6)
      return State::kQuasiStatic;
  }
  return State::kStatic;
}

}  // namespace internal

// ---------------------------------------------------------------------------------------------
// Generation

namespace {

struct Builder {
  World& w;
  Rng rng;
  int K;
  std::vector<double> lines;     // local road lines
  double half = 0.0;             // half side of the site (local)
  Eigen::Vector2d c;             // site centre (map)

  Builder(World& world, uint64_t seed) : w(world), rng(seed), K(world.num_epochs) {}

  double H(double lx, double ly) const { return w.GroundHeight(lx + c.x(), ly + c.y()); }

  Object& NewObject(ObjectKind kind, uint16_t cls) { return internal::NewObject(w, kind, cls); }

  // Pose on the ground at local (lx, ly); `sink` lowers the origin to the lowest corner of a
  // footprint of half extents (hx, hy) so that nothing floats on a slope.
  Isometry3d PoseAt(double lx, double ly, double yaw, double hx = 0.0, double hy = 0.0) const {
    double z = H(lx, ly);
    if (hx > 0.0 || hy > 0.0) {
      const double cy = std::cos(yaw), sy = std::sin(yaw);
      for (int sx : {-1, 1})
        for (int s2 : {-1, 1}) {
          const double ex = sx * hx, ey = s2 * hy;
          z = std::min(z, H(lx + cy * ex - sy * ey, ly + sy * ex + cy * ey));
        }
    }
    return MakeTransform(lx + c.x(), ly + c.y(), z, yaw);
  }

  static Part Box(uint16_t cls, double cx, double cy, double z0, double z1, double hx, double hy,
                  double yaw = 0.0) {
    Part p;
    p.shape = ShapeKind::kBox;
    p.semantic_class = cls;
    p.center_m = {cx, cy, 0.5 * (z0 + z1)};
    p.half_size_m = {hx, hy, 0.5 * (z1 - z0)};
    p.yaw_rad = yaw;
    return p;
  }
  static Part Cyl(uint16_t cls, double cx, double cy, double z0, double z1, double r) {
    Part p;
    p.shape = ShapeKind::kCylinder;
    p.semantic_class = cls;
    p.center_m = {cx, cy, 0.5 * (z0 + z1)};
    p.half_size_m = {r, r, 0.5 * (z1 - z0)};
    return p;
  }
  static Part Ell(uint16_t cls, double cx, double cy, double cz, double ax, double ay, double az) {
    Part p;
    p.shape = ShapeKind::kEllipsoid;
    p.semantic_class = cls;
    p.center_m = {cx, cy, cz};
    p.half_size_m = {ax, ay, az};
    return p;
  }

  static void FinishSize(Object& o) {
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e18), hi = -lo;
    for (const Part& p : o.parts) {
      const double r = p.shape == ShapeKind::kBox ? p.half_size_m.head<2>().norm()
                                                  : std::max(p.half_size_m.x(), p.half_size_m.y());
      const Eigen::Vector3d e(p.shape == ShapeKind::kBox && std::abs(p.yaw_rad) < 1e-9
                                  ? p.half_size_m.x() : r,
                              p.shape == ShapeKind::kBox && std::abs(p.yaw_rad) < 1e-9
                                  ? p.half_size_m.y() : r,
                              p.half_size_m.z());
      lo = lo.cwiseMin(p.center_m - e);
      hi = hi.cwiseMax(p.center_m + e);
    }
    o.size_m = hi - lo;
  }

  // ---- object templates ----
  void CarParts(Object& o, bool van) {
    if (van) {
      o.semantic_class = sem::kOtherVehicle;
      o.parts.push_back(Box(sem::kOtherVehicle, 0, 0, 0.3, 2.4, 2.6, 1.0));
    } else {
      const double L = rng.Uniform(2.0, 2.4), W = rng.Uniform(0.85, 0.95);
      o.parts.push_back(Box(sem::kCar, 0, 0, 0.3, 1.05, L, W));
      o.parts.push_back(Box(sem::kCar, -0.2, 0, 1.05, 1.5, L * 0.55, W * 0.9));
    }
    FinishSize(o);
  }
  void BikeParts(Object& o) {
    o.parts.push_back(Box(sem::kBicycle, 0, 0, 0.05, 1.0, 0.85, 0.08));
    FinishSize(o);
  }

  // ---- layout ----
  struct Rect {
    double x0, y0, x1, y1;
  };
  struct Facade {     // a building face toward a road, for boards
    uint32_t building_id;
    Eigen::Vector2d a, b;   // local, along the face
    Eigen::Vector2d out;    // outward normal
    double z_base;
  };
  std::vector<uint32_t> buildings;
  std::vector<Facade> facades;
  std::vector<Rect> yards;  // front-yard strips usable for new structures

  void Generate() {
    const WorldParams& P = w.params;
    c = P.origin_xy_m;
    half = 0.5 * w.lots_per_side * w.lot_size_m;
    lines = RoadLines(w);
    const double margin = P.ground_margin_m;
    w.extent_m = Eigen::AlignedBox2d(c - Eigen::Vector2d::Constant(half + margin),
                                     c + Eigen::Vector2d::Constant(half + margin));
    // ---- ground ----
    Heightfield& g = w.ground;
    g.cell_m = 2.0;
    g.origin_m = w.extent_m.min();
    g.nx = static_cast<int>(std::ceil(w.extent_m.sizes().x() / g.cell_m)) + 1;
    g.ny = static_cast<int>(std::ceil(w.extent_m.sizes().y() / g.cell_m)) + 1;
    g.height_m.assign(static_cast<size_t>(g.nx) * g.ny, 0.0f);
    struct Wave {
      double kx, ky, phase, amp;
    };
    std::vector<Wave> waves;
    for (int i = 0; i < 4; ++i) {
      const double lambda = rng.Uniform(120.0, 400.0), dir = rng.Uniform(0, 2 * M_PI);
      waves.push_back({2 * M_PI / lambda * std::cos(dir), 2 * M_PI / lambda * std::sin(dir),
                       rng.Uniform(0, 2 * M_PI), P.relief_amplitude_m * rng.Uniform(0.2, 0.5)});
    }
    for (int iy = 0; iy < g.ny; ++iy)
      for (int ix = 0; ix < g.nx; ++ix) {
        const double x = ix * g.cell_m + g.origin_m.x() - c.x();
        const double y = iy * g.cell_m + g.origin_m.y() - c.y();
        double h = 0.0;
        for (const Wave& wv : waves) h += wv.amp * std::sin(wv.kx * x + wv.ky * y + wv.phase);
        g.height_m[static_cast<size_t>(iy) * g.nx + ix] = static_cast<float>(h);
      }

    // ---- route: the ring on the innermost positive road line ----
    double ring = 1e18;
    for (double l : lines)
      if (l > 1e-6) ring = std::min(ring, l);
    if (ring > 1e17) ring = 0.25 * half;
    for (const auto& [x, y] : std::vector<std::pair<double, double>>{
             {ring, -ring}, {ring, ring}, {-ring, ring}, {-ring, -ring}})
      w.route_xy_m.push_back(c + Eigen::Vector2d(x, y));

    // ---- lots ----
    for (int i = 0; i < w.lots_per_side; ++i)
      for (int j = 0; j < w.lots_per_side; ++j) GenerateLot(i, j);
    GenerateStreetFurniture();
    GenerateParking();
    GenerateMoving();
    if (P.structural_changes) GenerateChanges();
    for (Object& o : w.objects)
      for (int e = 0; e < K; ++e) o.state[e] = internal::ComputeState(o, e, K);
  }

  double RouteDistance(double lx, double ly) const {
    // Distance (local) to the ring route.
    double best = 1e18;
    const size_t n = w.route_xy_m.size();
    for (size_t k = 0; k < n; ++k) {
      const Eigen::Vector2d a = w.route_xy_m[k] - c, b = w.route_xy_m[(k + 1) % n] - c;
      const Eigen::Vector2d p(lx, ly);
      const double t = std::clamp((p - a).dot(b - a) / (b - a).squaredNorm(), 0.0, 1.0);
      best = std::min(best, (a + t * (b - a) - p).norm());
    }
    return best;
  }

  void GenerateLot(int i, int j) {
    const double hw = 0.5 * w.road_width_m, sw = w.sidewalk_width_m;
    Rect lot{-half + i * w.lot_size_m, -half + j * w.lot_size_m, -half + (i + 1) * w.lot_size_m,
             -half + (j + 1) * w.lot_size_m};
    // Setbacks: road + sidewalk + front yard on sides with a road, 2 m at the site edge.
    const double front = hw + sw + 4.0;
    Rect in{lot.x0 + (i > 0 ? front : 2.0), lot.y0 + (j > 0 ? front : 2.0),
            lot.x1 - (i + 1 < w.lots_per_side ? front : 2.0),
            lot.y1 - (j + 1 < w.lots_per_side ? front : 2.0)};
    // Front yards (for new structures): the 4 m strip inside each road-facing side.
    if (i > 0) yards.push_back({lot.x0 + hw + sw + 0.5, in.y0, lot.x0 + front - 0.5, in.y1});
    if (i + 1 < w.lots_per_side) yards.push_back({lot.x1 - front + 0.5, in.y0, lot.x1 - hw - sw - 0.5, in.y1});
    const double u = rng.Uniform();
    const double max_h = w.params.preset == SitePreset::kBlock ? 18.0 : 30.0;
    if (u < 0.72) {
      // Buildings: split the inner rectangle along its longer axis into 1-2 parts.
      const bool split_x = (in.x1 - in.x0) >= (in.y1 - in.y0);
      const double len = split_x ? in.x1 - in.x0 : in.y1 - in.y0;
      const int parts = len > 30.0 ? rng.UniformInt(1, 3) : rng.UniformInt(1, 2);
      const double gap = 4.0;
      const double plen = (len - gap * (parts - 1)) / parts;
      for (int k = 0; k < parts; ++k) {
        Rect r = in;
        if (split_x) {
          r.x0 = in.x0 + k * (plen + gap);
          r.x1 = r.x0 + plen;
        } else {
          r.y0 = in.y0 + k * (plen + gap);
          r.y1 = r.y0 + plen;
        }
        r.x0 += rng.Uniform(0, 1.5);
        r.x1 -= rng.Uniform(0, 1.5);
        r.y0 += rng.Uniform(0, 1.5);
        r.y1 -= rng.Uniform(0, 1.5);
        if (r.x1 - r.x0 < 5 || r.y1 - r.y0 < 5) continue;
        MakeBuilding(r, rng.Uniform(4.0, max_h), rng.Bernoulli(0.35));
      }
      // Wall or fence along one lot side (inside the sidewalk).
      if (rng.Bernoulli(0.6)) {
        const bool fence = rng.Bernoulli(0.5);
        const double off = hw + sw + 0.4;
        const int side = rng.UniformInt(0, 3);
        Eigen::Vector2d a, b;
        if (side == 0) a = {lot.x0 + off, lot.y0 + off}, b = {lot.x1 - off, lot.y0 + off};
        else if (side == 1) a = {lot.x0 + off, lot.y1 - off}, b = {lot.x1 - off, lot.y1 - off};
        else if (side == 2) a = {lot.x0 + off, lot.y0 + off}, b = {lot.x0 + off, lot.y1 - off};
        else a = {lot.x1 - off, lot.y0 + off}, b = {lot.x1 - off, lot.y1 - off};
        // A segment of 40-80% of the side.
        const double t0 = rng.Uniform(0.0, 0.3), t1 = rng.Uniform(0.6, 1.0);
        const Eigen::Vector2d p0 = a + t0 * (b - a), p1 = a + t1 * (b - a);
        MakeWall(p0, p1, fence);
      }
    } else if (u < 0.88) {
      // Park: trees and bushes.
      const double area = (in.x1 - in.x0) * (in.y1 - in.y0);
      const int n = static_cast<int>(area / 60.0);
      for (int k = 0; k < n; ++k) {
        const double x = rng.Uniform(in.x0, in.x1), y = rng.Uniform(in.y0, in.y1);
        if (rng.Bernoulli(0.6)) MakeTree(x, y);
        else MakeBush(x, y);
      }
      for (int k = 0; k < n / 4 + 1; ++k)
        MakeBin(rng.Uniform(in.x0, in.x1), rng.Uniform(in.y0, in.y1), rng.Bernoulli(0.7));
    } else {
      // Parking lot: rows of cars.
      for (double y = in.y0 + 1.5; y + 1.5 < in.y1; y += 7.0)
        for (double x = in.x0 + 1.5; x + 1.2 < in.x1; x += 2.8)
          if (rng.Bernoulli(0.7 * w.params.parked_car_density))
            MakeParkedVehicles(x, y, M_PI / 2 + (rng.Bernoulli(0.5) ? M_PI : 0.0), 0.0, false);
    }
  }

  void MakeBuilding(const Rect& r, double height, bool l_shape) {
    Object& o = NewObject(ObjectKind::kBuilding, sem::kBuilding);
    const double cx = 0.5 * (r.x0 + r.x1), cy = 0.5 * (r.y0 + r.y1);
    const double hx = 0.5 * (r.x1 - r.x0), hy = 0.5 * (r.y1 - r.y0);
    o.T_map_object.assign(K, PoseAt(cx, cy, 0.0, hx, hy));
    const double z0 = -0.6;
    const double top = height + (H(cx, cy) - o.T_map_object[0].translation().z());
    if (l_shape) {
      // Main wing along x over 55% of the depth, second wing along y at one end.
      const double d = 0.55 * hy;
      o.parts.push_back(Box(sem::kBuilding, 0, -hy + d, z0, top, hx, d));
      const double wx = 0.35 * hx;
      const double h2 = top * rng.Uniform(0.5, 1.0);
      o.parts.push_back(Box(sem::kBuilding, hx - wx, d * 0.5, z0, h2, wx, hy - d * 0.5));
      o.note = "L-shaped";
    } else {
      o.parts.push_back(Box(sem::kBuilding, 0, 0, z0, top, hx, hy));
      // Sometimes a lower annex on top of a higher one (several heights).
      if (rng.Bernoulli(0.3) && top > 8.0)
        o.parts.push_back(Box(sem::kBuilding, 0.3 * hx, 0, top - 0.2, top + rng.Uniform(2, 5),
                              0.4 * hx, 0.5 * hy));
    }
    FinishSize(o);
    buildings.push_back(o.id);
    // Facades toward the nearest road (local, for boards): the four sides of the main box.
    const double zb = o.T_map_object[0].translation().z();
    const Part& m = o.parts[0];
    const double mx = m.center_m.x() + cx, my = m.center_m.y() + cy;
    const double ex = m.half_size_m.x(), ey = m.half_size_m.y();
    facades.push_back({o.id, {mx - ex, my - ey}, {mx + ex, my - ey}, {0, -1}, zb});
    facades.push_back({o.id, {mx - ex, my + ey}, {mx + ex, my + ey}, {0, 1}, zb});
    facades.push_back({o.id, {mx - ex, my - ey}, {mx - ex, my + ey}, {-1, 0}, zb});
    facades.push_back({o.id, {mx + ex, my - ey}, {mx + ex, my + ey}, {1, 0}, zb});
  }

  void MakeWall(const Eigen::Vector2d& a, const Eigen::Vector2d& b, bool fence) {
    Object& o = NewObject(fence ? ObjectKind::kFence : ObjectKind::kWall,
                          fence ? sem::kFence : sem::kBuilding);
    const Eigen::Vector2d m = 0.5 * (a + b);
    const double yaw = std::atan2(b.y() - a.y(), b.x() - a.x());
    const double hl = 0.5 * (b - a).norm();
    const double t = fence ? 0.04 : 0.15;
    o.T_map_object.assign(K, PoseAt(m.x(), m.y(), yaw, hl, t));
    const double dz = H(m.x(), m.y()) - o.T_map_object[0].translation().z();
    const double top = fence ? rng.Uniform(1.2, 2.0) : rng.Uniform(1.0, 2.5);
    o.parts.push_back(Box(o.semantic_class, 0, 0, -0.3, top + dz, hl, t));
    FinishSize(o);
  }

  void MakeTree(double x, double y) {
    Object& o = NewObject(ObjectKind::kTree, sem::kVegetation);
    o.T_map_object.assign(K, PoseAt(x, y, rng.Uniform(0, 2 * M_PI)));
    const double trunk_h = rng.Uniform(2.0, 3.5), r = rng.Uniform(0.12, 0.25);
    const double ax = rng.Uniform(1.6, 3.0), az = rng.Uniform(1.5, 2.8);
    o.parts.push_back(Cyl(sem::kTrunk, 0, 0, -0.3, trunk_h + 0.5 * az, r));
    o.parts.push_back(Ell(sem::kVegetation, 0, 0, trunk_h + az, ax, ax * rng.Uniform(0.8, 1.0), az));
    FinishSize(o);
  }
  void MakeBush(double x, double y) {
    Object& o = NewObject(ObjectKind::kBush, sem::kVegetation);
    o.T_map_object.assign(K, PoseAt(x, y, rng.Uniform(0, 2 * M_PI)));
    const double ax = rng.Uniform(0.6, 1.5), az = rng.Uniform(0.5, 1.0);
    o.parts.push_back(Ell(sem::kVegetation, 0, 0, 0.6 * az, ax, ax * 0.8, az));
    FinishSize(o);
  }
  void MakePole(double x, double y) {
    Object& o = NewObject(ObjectKind::kPole, sem::kPole);
    o.T_map_object.assign(K, PoseAt(x, y, 0.0));
    o.parts.push_back(Cyl(sem::kPole, 0, 0, -0.3, rng.Uniform(5.0, 8.0), 0.1));
    FinishSize(o);
  }
  void MakeSign(double x, double y, double yaw) {
    Object& o = NewObject(ObjectKind::kSign, sem::kTrafficSign);
    o.T_map_object.assign(K, PoseAt(x, y, yaw));
    const double h = rng.Uniform(2.2, 2.8);
    o.parts.push_back(Cyl(sem::kPole, 0, 0, -0.3, h, 0.05));
    o.parts.push_back(Box(sem::kTrafficSign, 0, 0.08, h - 0.2, h + 0.5, 0.35, 0.02));
    FinishSize(o);
  }
  void MakeBin(double x, double y, bool permanent) {
    // Bins: some stay (static), the others are moved between epochs (quasi-static).
    Object& o = NewObject(ObjectKind::kBin, sem::kOtherObject);
    const double yaw = rng.Uniform(0, 2 * M_PI);
    for (int e = 0; e < K; ++e) {
      const double dx = permanent ? 0.0 : rng.Uniform(-1.5, 1.5);
      const double dy = permanent ? 0.0 : rng.Uniform(-1.5, 1.5);
      o.T_map_object[e] = PoseAt(x + dx, y + dy, yaw);
    }
    if (!permanent && K > 1) o.note = "moved between epochs";
    o.parts.push_back(Box(sem::kOtherObject, 0, 0, 0.0, 1.1, 0.35, 0.35));
    FinishSize(o);
  }

  // Parked vehicles at a slot (local x, y, yaw); `lane_dir` unused for lots.
  void MakeParkedVehicles(double x, double y, double yaw, double /*along*/, bool bike) {
    const WorldParams& P = w.params;
    auto make = [&](const Isometry3d& T) -> Object& {
      Object& o = NewObject(bike ? ObjectKind::kParkedBike : ObjectKind::kParkedCar,
                            bike ? sem::kBicycle : sem::kCar);
      if (bike) BikeParts(o);
      else CarParts(o, rng.Bernoulli(0.12));
      o.T_map_object.assign(K, T);
      return o;
    };
    if (rng.Bernoulli(P.permanent_car_share) || K == 1) {
      Object& o = make(PoseAt(x, y, yaw));
      o.note = "present unmoved in every epoch";
      return;
    }
    if (rng.Bernoulli(P.moved_car_share)) {
      // The same vehicle, parked a little differently in each epoch.
      Object& o = make(PoseAt(x, y, yaw));
      for (int e = 1; e < K; ++e)
        o.T_map_object[e] = PoseAt(x + rng.Uniform(-0.6, 0.6), y + rng.Uniform(-0.6, 0.6),
                                   yaw + rng.Uniform(-0.15, 0.15));
      o.note = "moved between epochs";
      return;
    }
    // A different vehicle (or none) in each epoch; make sure the slot changes at least once.
    std::vector<uint8_t> present(K);
    int count = 0;
    for (int e = 0; e < K; ++e) count += present[e] = rng.Bernoulli(0.55) ? 1 : 0;
    if (count == K) present[rng.UniformInt(0, K - 1)] = 0;
    if (count == 0) present[rng.UniformInt(0, K - 1)] = 1;
    for (int e = 0; e < K; ++e) {
      if (!present[e]) continue;
      Object& o = make(PoseAt(x + rng.Uniform(-0.3, 0.3), y + rng.Uniform(-0.3, 0.3),
                              yaw + rng.Uniform(-0.05, 0.05)));
      o.exists.assign(K, 0);
      o.exists[e] = 1;
      o.note = "parked in epoch " + std::to_string(e) + " only";
    }
  }

  // Road segments between intersections: (fixed coordinate, from, to, along_x).
  struct Segment {
    double line, from, to;
    bool along_x;
  };
  std::vector<Segment> Segments() const {
    std::vector<Segment> segs;
    std::vector<double> cuts = {-half};
    for (double l : lines) cuts.push_back(l);
    cuts.push_back(half);
    const double clear = 0.5 * w.road_width_m + w.sidewalk_width_m;
    for (double l : lines)
      for (size_t k = 0; k + 1 < cuts.size(); ++k) {
        const double a = cuts[k] + (k == 0 ? 0.0 : clear), b = cuts[k + 1] - (k + 2 == cuts.size() ? 0.0 : clear);
        if (b - a < 4.0) continue;
        segs.push_back({l, a, b, true});
        segs.push_back({l, a, b, false});
      }
    return segs;
  }
  Eigen::Vector2d OnSegment(const Segment& s, double along, double offset) const {
    return s.along_x ? Eigen::Vector2d(along, s.line + offset) : Eigen::Vector2d(s.line + offset, along);
  }

  void GenerateStreetFurniture() {
    const double hw = 0.5 * w.road_width_m;
    for (const Segment& s : Segments()) {
      for (int side : {-1, 1}) {
        // Trees on the road side of the sidewalk, poles on the other, signs near the ends.
        for (double a = s.from + rng.Uniform(2, 6); a < s.to - 2; a += rng.Uniform(9, 14)) {
          const Eigen::Vector2d p = OnSegment(s, a, side * (hw + 0.9));
          if (rng.Bernoulli(0.75)) MakeTree(p.x(), p.y());
        }
        for (double a = s.from + rng.Uniform(5, 12); a < s.to - 2; a += rng.Uniform(20, 30)) {
          const Eigen::Vector2d p = OnSegment(s, a, side * (hw + w.sidewalk_width_m - 0.4));
          MakePole(p.x(), p.y());
        }
        if (rng.Bernoulli(0.5)) {
          const double a = side > 0 ? s.to - 1.0 : s.from + 1.0;
          const Eigen::Vector2d p = OnSegment(s, a, side * (hw + 0.4));
          MakeSign(p.x(), p.y(), s.along_x ? 0.0 : M_PI / 2);
        }
        // Bikes and bins on the sidewalk.
        for (double a = s.from + rng.Uniform(3, 15); a < s.to - 2; a += rng.Uniform(15, 35)) {
          const Eigen::Vector2d p = OnSegment(s, a, side * (hw + 1.8));
          if (rng.Bernoulli(0.5)) {
            MakeParkedVehicles(p.x(), p.y(), s.along_x ? 0.0 : M_PI / 2, 0.0, true);
          } else {
            MakeBin(p.x(), p.y(), rng.Bernoulli(0.5));
          }
        }
      }
    }
  }

  void GenerateParking() {
    const double hw = 0.5 * w.road_width_m;
    for (const Segment& s : Segments())
      for (int side : {-1, 1})
        for (double a = s.from + 3.5; a + 3.0 < s.to; a += 6.0) {
          if (!rng.Bernoulli(0.65 * w.params.parked_car_density)) continue;
          const Eigen::Vector2d p = OnSegment(s, a, side * (hw - 1.1));
          const double yaw = (s.along_x ? 0.0 : M_PI / 2) + (side > 0 ? M_PI : 0.0);
          MakeParkedVehicles(p.x(), p.y(), yaw, a, false);
        }
  }

  void GenerateMoving() {
    const WorldParams& P = w.params;
    const auto segs = Segments();
    if (segs.empty()) return;
    const int scale = P.preset == SitePreset::kBlock ? 1 : P.preset == SitePreset::kCampus ? 6 : 40;
    const int peds = P.pedestrians_per_epoch >= 0 ? P.pedestrians_per_epoch : 8 * scale;
    const int cars = P.moving_cars_per_epoch >= 0 ? P.moving_cars_per_epoch : 3 * scale;
    const double hw = 0.5 * w.road_width_m;
    // Prefer segments near the route (where the robots drive) for half of them.
    std::vector<Segment> near;
    for (const Segment& s : segs) {
      const Eigen::Vector2d m = OnSegment(s, 0.5 * (s.from + s.to), 0.0);
      if (RouteDistance(m.x(), m.y()) < 1.0) near.push_back(s);
    }
    auto pick = [&]() -> const Segment& {
      if (!near.empty() && rng.Bernoulli(0.6)) return near[rng.UniformInt(0, static_cast<int>(near.size()) - 1)];
      return segs[rng.UniformInt(0, static_cast<int>(segs.size()) - 1)];
    };
    for (int e = 0; e < K; ++e) {
      for (int k = 0; k < peds; ++k) {
        const Segment& s = pick();
        const int side = rng.Bernoulli(0.5) ? 1 : -1;
        const double len = std::min(s.to - s.from - 1.0, rng.Uniform(8.0, 25.0));
        const double a = rng.Uniform(s.from, s.to - len);
        const Eigen::Vector2d p = OnSegment(s, a, side * (hw + rng.Uniform(1.0, 2.6)));
        Object& o = NewObject(ObjectKind::kPedestrian, sem::kPerson);
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.T_map_object.assign(K, PoseAt(p.x(), p.y(), s.along_x ? 0.0 : M_PI / 2));
        o.speed_mps = rng.Uniform(0.9, 1.6);
        o.path_length_m = len;
        const double hgt = rng.Uniform(1.55, 1.9);
        o.parts.push_back(Cyl(sem::kPerson, 0, 0, 0.0, hgt - 0.25, 0.22));
        o.parts.push_back(Ell(sem::kPerson, 0, 0, hgt - 0.12, 0.11, 0.11, 0.13));
        FinishSize(o);
        o.note = "walks in epoch " + std::to_string(e);
      }
      for (int k = 0; k < cars; ++k) {
        const Segment& s = pick();
        const int side = rng.Bernoulli(0.5) ? 1 : -1;
        const double len = s.to - s.from - 2.0;
        if (len < 10.0) continue;
        const Eigen::Vector2d p = OnSegment(s, s.from + 1.0, side * 2.2);
        Object& o = NewObject(ObjectKind::kMovingCar, sem::kCar);
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.T_map_object.assign(K, PoseAt(p.x(), p.y(), s.along_x ? 0.0 : M_PI / 2));
        o.speed_mps = rng.Uniform(4.0, 9.0);
        o.path_length_m = len;
        CarParts(o, false);
        o.note = "drives in epoch " + std::to_string(e);
      }
    }
  }

  void GenerateChanges() {
    // Candidate buildings near the route (so that the change is observable).
    std::vector<uint32_t> cand;
    for (uint32_t id : buildings) {
      const Object& b = w.objects[id - 1];
      const Eigen::Vector3d t = b.T_map_object[0].translation();
      if (RouteDistance(t.x() - c.x(), t.y() - c.y()) < 0.75 * w.lot_size_m) cand.push_back(id);
    }
    if (cand.empty()) cand = buildings;
    std::vector<uint8_t> used(w.objects.size() + 1, 0);
    auto take = [&]() -> uint32_t {
      for (int tries = 0; tries < 64 && !cand.empty(); ++tries) {
        const uint32_t id = cand[rng.UniformInt(0, static_cast<int>(cand.size()) - 1)];
        if (!used[id]) {
          used[id] = 1;
          return id;
        }
      }
      return 0;
    };
    for (int e = 1; e < K; ++e) {
      // Demolished (absent from epoch e on).
      if (uint32_t id = take()) {
        Object& b = w.objects[id - 1];
        for (int k = e; k < K; ++k) b.exists[k] = 0;
        b.note += (b.note.empty() ? "" : ", ") + std::string("demolished before epoch ") + std::to_string(e);
        w.changes.push_back({e, id, "demolished"});
      }
      // Extended: a box against the main part's face that looks at the nearest road.
      if (uint32_t id = take()) {
        const Object& b = w.objects[id - 1];
        const Part main = b.parts[0];
        const Isometry3d Tb = b.T_map_object[0];
        const double depth = rng.Uniform(2.5, 3.5);
        // Faces in the object frame: +x, -x, +y, -y; choose the one nearest to the route.
        const Eigen::Vector3d dirs[4] = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}};
        int best = 0;
        double best_d = 1e18;
        for (int f = 0; f < 4; ++f) {
          const double ext = std::abs(dirs[f].dot(main.half_size_m));
          const Eigen::Vector3d q = Tb * (main.center_m + dirs[f] * (ext + depth));
          const double d = RouteDistance(q.x() - c.x(), q.y() - c.y());
          if (d < best_d) best_d = d, best = f;
        }
        const Eigen::Vector3d n = dirs[best];
        const double ext = std::abs(n.dot(main.half_size_m));
        Object& x = NewObject(ObjectKind::kExtension, sem::kBuilding);
        x.T_map_object.assign(K, Tb);
        Part p = main;
        const Eigen::Vector3d along = Eigen::Vector3d(std::abs(n.y()), std::abs(n.x()), 0);
        const double side_half = 0.6 * std::abs(along.dot(main.half_size_m));
        p.center_m = main.center_m + n * (ext + 0.5 * depth - 0.2);  // overlaps the wall 0.2 m
        p.half_size_m = n.cwiseAbs() * (0.5 * depth + 0.2) + along * side_half;
        const double top = main.center_m.z() + main.half_size_m.z();
        const double z0 = main.center_m.z() - main.half_size_m.z();
        const double h = std::min(top - z0, rng.Uniform(3.5, 7.0));
        p.center_m.z() = z0 + 0.5 * h;
        p.half_size_m.z() = 0.5 * h;
        x.parts.push_back(p);
        FinishSize(x);
        for (int k = 0; k < e; ++k) x.exists[k] = 0;
        x.note = "extension of building " + std::to_string(id) + " from epoch " + std::to_string(e);
        w.changes.push_back({e, x.id, "extended"});
      }
      // Construction boards in front of a facade, in epoch e only.
      if (!facades.empty()) {
        int best = -1;
        double best_d = 1e18;
        for (int tries = 0; tries < 24; ++tries) {
          const int f = rng.UniformInt(0, static_cast<int>(facades.size()) - 1);
          if (used[facades[f].building_id]) continue;
          const Eigen::Vector2d m = 0.5 * (facades[f].a + facades[f].b) + facades[f].out * 2.0;
          const double d = RouteDistance(m.x(), m.y());
          if (d < best_d) best_d = d, best = f;
        }
        if (best >= 0) {
          const Facade& f = facades[best];
          used[f.building_id] = 1;
          const Eigen::Vector2d m = 0.5 * (f.a + f.b) + f.out * 0.7;
          const double hl = std::min(0.5 * (f.b - f.a).norm() - 0.5, rng.Uniform(3.0, 6.0));
          const double yaw = std::atan2(f.b.y() - f.a.y(), f.b.x() - f.a.x());
          Object& o = NewObject(ObjectKind::kBoards, sem::kFence);
          o.T_map_object.assign(K, PoseAt(m.x(), m.y(), yaw, hl, 0.05));
          const double dz = H(m.x(), m.y()) - o.T_map_object[0].translation().z();
          o.parts.push_back(Box(sem::kFence, 0, 0, -0.3, 2.4 + dz, hl, 0.05));
          FinishSize(o);
          o.exists.assign(K, 0);
          o.exists[e] = 1;
          o.note = "construction boards before building " + std::to_string(f.building_id) +
                   " in epoch " + std::to_string(e) + " only";
          w.changes.push_back({e, o.id, "boards"});
          if (e + 1 < K) w.changes.push_back({e + 1, o.id, "boards removed"});
        }
      }
      // A new structure (container or kiosk) in a front yard near the route.
      if (!yards.empty()) {
        int best = -1;
        double best_d = 1e18;
        for (int tries = 0; tries < 24; ++tries) {
          const int y = rng.UniformInt(0, static_cast<int>(yards.size()) - 1);
          const Rect& r = yards[y];
          const double d = RouteDistance(0.5 * (r.x0 + r.x1), 0.5 * (r.y0 + r.y1));
          if (d < best_d) best_d = d, best = y;
        }
        const Rect r = yards[best];
        yards.erase(yards.begin() + best);
        const bool kiosk = rng.Bernoulli(0.4);
        // Yards are strips along y (x-facing sides): the container's long axis along y.
        const double hx = kiosk ? 1.2 : 1.2, hy = kiosk ? 1.5 : 3.0;
        const double cx = 0.5 * (r.x0 + r.x1);
        const double cy = std::clamp(0.5 * (r.y0 + r.y1) + rng.Uniform(-5, 5), r.y0 + hy, r.y1 - hy);
        Object& o = NewObject(ObjectKind::kContainer, sem::kOtherStructure);
        o.T_map_object.assign(K, PoseAt(cx, cy, 0.0, hx, hy));
        const double dz = H(cx, cy) - o.T_map_object[0].translation().z();
        o.parts.push_back(Box(sem::kOtherStructure, 0, 0, -0.2, (kiosk ? 2.8 : 2.6) + dz, hx, hy));
        FinishSize(o);
        for (int k = 0; k < e; ++k) o.exists[k] = 0;
        o.note = std::string(kiosk ? "kiosk" : "container") + " from epoch " + std::to_string(e);
        w.changes.push_back({e, o.id, "new structure"});
      }
    }
  }
};

}  // namespace

Result<World> GenerateWorld(const WorldParams& params) {
  if (params.num_epochs < 1 || params.num_epochs > 1000)
    return Status::InvalidArgument("num_epochs must be in [1, 1000], got " +
                                   std::to_string(params.num_epochs));
  auto share = [](double v) { return v >= 0.0 && v <= 1.0; };
  if (!share(params.permanent_car_share) || !share(params.moved_car_share))
    return Status::InvalidArgument("permanent_car_share and moved_car_share must be in [0, 1]");
  if (params.parked_car_density < 0.0 || params.parked_car_density > 1.5)
    return Status::InvalidArgument("parked_car_density must be in [0, 1.5]");
  if (!std::isfinite(params.origin_xy_m.x()) || !std::isfinite(params.origin_xy_m.y()))
    return Status::InvalidArgument("origin_xy_m must be finite");
  World w;
  w.params = params;
  w.num_epochs = params.num_epochs;
  if (params.preset == SitePreset::kTown) {
    if (!(params.planned_session_m > 0.0 && params.planned_session_m <= 2000.0))
      return Status::InvalidArgument("planned_session_m must be in (0, 2000] m");
    internal::GenerateTown(w, internal::Hash(params.seed, 0x70E7ull));
    return w;
  }
  switch (params.preset) {
    case SitePreset::kBlock: w.lots_per_side = 3, w.lot_size_m = 40.0; break;
    case SitePreset::kCampus: w.lots_per_side = 6, w.lot_size_m = 80.0; break;
    case SitePreset::kDistrict: w.lots_per_side = 24, w.lot_size_m = 80.0; break;
    case SitePreset::kTown: break;  // handled above
  }
  Builder b(w, internal::Hash(params.seed, 0x5157ull));
  b.Generate();
  return w;
}

WorldParams DifferentSiteParams(const WorldParams& params) {
  WorldParams p = params;
  p.seed = internal::Hash(params.seed, 0xD1FFull);
  p.origin_xy_m = params.origin_xy_m + Eigen::Vector2d(20000.0, 20000.0);
  return p;
}

}  // namespace mapkeep::sim
