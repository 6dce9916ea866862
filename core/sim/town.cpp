// The town preset (issue 21): an independent world family for judging mapkeep on scenes its
// defaults were never tuned on. Written from another design than world.cpp's lot grid: the
// layout is a street network (an irregular loop with a curved side, a cross street, spurs, one
// ending in a turning circle), buildings are placed along the streets' frontages by rejection
// against everything already placed, vehicles are built from several parts and parked in bays
// along the streets and in lots. The result is the same sim::World (analytic parts + heightfield),
// so the ray caster, ground truth and session writer work unchanged.

#include <algorithm>
#include <cmath>
#include <string>

#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim::internal {

namespace {

namespace sem = semantic;
using Vec2 = Eigen::Vector2d;

// ---- 2-D geometry -----------------------------------------------------------------------------

double Cross(const Vec2& a, const Vec2& b) { return a.x() * b.y() - a.y() * b.x(); }

// Distance from p to segment ab; *t = position along it (0..1), *side = sign of cross (left > 0).
double SegmentDistance(const Vec2& p, const Vec2& a, const Vec2& b, double* t = nullptr,
                       double* side = nullptr) {
  const Vec2 ab = b - a;
  const double l2 = ab.squaredNorm();
  const double u = l2 > 0 ? std::clamp((p - a).dot(ab) / l2, 0.0, 1.0) : 0.0;
  if (t) *t = u;
  if (side) *side = Cross(ab, p - a);
  return (a + u * ab - p).norm();
}

// An oriented rectangle (footprint).
struct Obb {
  Vec2 c = Vec2::Zero();
  double hx = 0, hy = 0, yaw = 0;
  Vec2 Ax() const { return {std::cos(yaw), std::sin(yaw)}; }
  Vec2 Ay() const { return {-std::sin(yaw), std::cos(yaw)}; }
  Vec2 ToLocal(const Vec2& p) const { return {(p - c).dot(Ax()), (p - c).dot(Ay())}; }
  std::array<Vec2, 4> Corners() const {
    const Vec2 x = Ax() * hx, y = Ay() * hy;
    return {c - x - y, c + x - y, c + x + y, c - x + y};
  }
};

// True when the two rectangles, each grown by margin, overlap (separating axis test).
bool Overlap(const Obb& a, const Obb& b, double margin) {
  for (const Vec2& axis : {a.Ax(), a.Ay(), b.Ax(), b.Ay()}) {
    auto extent = [&](const Obb& o) {
      return std::abs(o.Ax().dot(axis)) * (o.hx + margin) + std::abs(o.Ay().dot(axis)) * (o.hy + margin);
    };
    if (std::abs((b.c - a.c).dot(axis)) > extent(a) + extent(b)) return false;
  }
  return true;
}

double PointBoxDistance(const Vec2& local, double hx, double hy) {
  const double dx = std::max(0.0, std::abs(local.x()) - hx), dy = std::max(0.0, std::abs(local.y()) - hy);
  return std::hypot(dx, dy);
}

// Distance between segment ab and a rectangle (0 when they intersect).
double SegmentObbDistance(const Obb& o, const Vec2& a, const Vec2& b) {
  const Vec2 la = o.ToLocal(a), lb = o.ToLocal(b);
  // Liang-Barsky clip of the segment against the box.
  double t0 = 0.0, t1 = 1.0;
  const Vec2 d = lb - la;
  bool inside = true;
  for (int k = 0; k < 4 && inside; ++k) {
    const double p = k == 0 ? -d.x() : k == 1 ? d.x() : k == 2 ? -d.y() : d.y();
    const double q = k == 0 ? la.x() + o.hx : k == 1 ? o.hx - la.x() : k == 2 ? la.y() + o.hy : o.hy - la.y();
    if (std::abs(p) < 1e-12) {
      if (q < 0) inside = false;
    } else {
      const double r = q / p;
      if (p < 0) t0 = std::max(t0, r);
      else t1 = std::min(t1, r);
      if (t0 > t1) inside = false;
    }
  }
  if (inside) return 0.0;
  double best = std::min(PointBoxDistance(la, o.hx, o.hy), PointBoxDistance(lb, o.hx, o.hy));
  for (const Vec2& q : o.Corners()) best = std::min(best, SegmentDistance(q, a, b));
  return best;
}

// ---- the builder ------------------------------------------------------------------------------

struct Town {
  World& w;
  Rng rng;
  int K;
  Vec2 c;                                 // site centre (map)
  std::vector<Obb> occupied;              // footprints of everything placed (no overlaps)
  struct Facade {
    uint32_t building = 0;
    Vec2 a, b, out;                       // map xy along the face, outward normal
  };
  std::vector<Facade> facades;            // street-facing faces
  std::vector<uint32_t> buildings;
  struct Slot {
    Vec2 p;
    double yaw;
    bool street;                          // a bay along a street (else in a lot)
  };
  std::vector<Slot> slots;
  struct Walk {                           // sidewalk centre lines (for people and furniture)
    Vec2 a, b;
  };
  std::vector<Walk> walks;

  Town(World& world, uint64_t seed) : w(world), rng(seed), K(world.num_epochs) {}

  double H(const Vec2& p) const { return w.GroundHeight(p.x(), p.y()); }

  Object& NewObject(ObjectKind kind, uint16_t cls) { return internal::NewObject(w, kind, cls); }

  // Pose on the ground; with a footprint, the origin sinks to its lowest corner (nothing floats).
  Isometry3d Pose(const Vec2& p, double yaw, double hx = 0.0, double hy = 0.0) const {
    double z = H(p);
    const Obb o{p, hx, hy, yaw};
    if (hx > 0 || hy > 0)
      for (const Vec2& q : o.Corners()) z = std::min(z, H(q));
    return MakeTransform(p.x(), p.y(), z, yaw);
  }
  // Height of the ground above the pose's origin at p (for parts that must reach the ground).
  static double Sink(const Isometry3d& T, double h_at_p) { return h_at_p - T.translation().z(); }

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
  static Part Ell(uint16_t cls, double cx, double cy, double cz, double ax, double ay, double az) {
    Part p;
    p.shape = ShapeKind::kEllipsoid;
    p.semantic_class = cls;
    p.center_m = {cx, cy, cz};
    p.half_size_m = {ax, ay, az};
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
  // Extent of the parts in the object frame (parts here have yaw 0 or are round).
  static void Size(Object& o) {
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e18), hi = -lo;
    for (const Part& p : o.parts) {
      lo = lo.cwiseMin(p.center_m - p.half_size_m);
      hi = hi.cwiseMax(p.center_m + p.half_size_m);
    }
    o.size_m = hi - lo;
  }

  // Is the footprint free of streets (with their parking lanes and sidewalks), paved areas
  // and everything placed so far?
  bool StreetClear(const Obb& f, double margin) const {
    for (const Street& s : w.streets) {
      const double clear = s.lanes_half_width_m + std::max(s.parking_left_m, s.parking_right_m) +
                           s.sidewalk_m + margin;
      if (SegmentObbDistance(f, s.a_m, s.b_m) < clear) return false;
    }
    for (const PavedArea& a : w.paved) {
      if (a.disc) {
        if (PointBoxDistance(f.ToLocal(a.center_m), f.hx, f.hy) < a.half_m.x() + a.sidewalk_m + margin)
          return false;
      } else if (Overlap(f, Obb{a.center_m, a.half_m.x(), a.half_m.y(), a.yaw_rad}, margin)) {
        return false;
      }
    }
    return true;
  }
  bool Free(const Obb& f, double margin) const {
    for (const Obb& o : occupied)
      if (Overlap(f, o, margin)) return false;
    return true;
  }
  bool InSite(const Obb& f) const {
    const Eigen::AlignedBox2d in(w.extent_m.min() + Vec2::Constant(w.params.ground_margin_m),
                                 w.extent_m.max() - Vec2::Constant(w.params.ground_margin_m));
    for (const Vec2& q : f.Corners())
      if (!in.contains(q)) return false;
    return true;
  }
  // Distance from p to the lanes of any street other than `self` (intersections).
  bool OnOtherCarriageway(const Vec2& p, size_t self, double margin) const {
    for (size_t k = 0; k < w.streets.size(); ++k) {
      if (k == self) continue;
      const Street& s = w.streets[k];
      if (SegmentDistance(p, s.a_m, s.b_m) < s.lanes_half_width_m + s.parking_left_m + margin) return true;
    }
    for (const PavedArea& a : w.paved)
      if (a.disc && (p - a.center_m).norm() < a.half_m.x() + margin) return true;
    return false;
  }

  // ---- layout ----------------------------------------------------------------------------

  Street MakeStreet(const Vec2& a, const Vec2& b, double hw, double pl, double pr, double sw) {
    Street s;
    s.a_m = a;
    s.b_m = b;
    s.lanes_half_width_m = hw;
    s.parking_left_m = pl;
    s.parking_right_m = pr;
    s.sidewalk_m = sw;
    return s;
  }

  size_t loop_streets = 0;  // the first loop_streets streets are the route

  void Layout() {
    // The loop: 6-8 corners at irregular angles and radii, counter-clockwise (left = inside).
    const int n = rng.UniformInt(6, 8);
    std::vector<Vec2> corner(n);
    for (int k = 0; k < n; ++k) {
      const double th = 2 * M_PI * (k + rng.Uniform(-0.2, 0.2)) / n;
      const double r = rng.Uniform(85.0, 125.0);
      corner[k] = c + r * Vec2(std::cos(th), std::sin(th));
    }
    const int curved = rng.UniformInt(0, n - 1);
    for (int k = 0; k < n; ++k) {
      const Vec2 a = corner[k], b = corner[(k + 1) % n];
      // Each side of the loop has its own cross-section.
      const double hw = rng.Uniform(3.0, 4.2), sw = rng.Uniform(1.8, 3.2);
      const double pl = rng.Bernoulli(0.6) ? 2.2 : 0.0, pr = rng.Bernoulli(0.6) ? 2.2 : 0.0;
      std::vector<Vec2> pts = {a};
      if (k == curved) {
        // A circular arc bulging outward (sagitta 12-22 m), 10 pieces.
        const Vec2 m = 0.5 * (a + b), t = (b - a).normalized();
        Vec2 nrm(t.y(), -t.x());  // right of a->b = outside of the counter-clockwise loop
        const double L = (b - a).norm(), sag = rng.Uniform(12.0, 22.0);
        const double R = (0.25 * L * L + sag * sag) / (2 * sag);
        const Vec2 cc = m - nrm * (R - sag);
        const double a0 = std::atan2(a.y() - cc.y(), a.x() - cc.x());
        double a1 = std::atan2(b.y() - cc.y(), b.x() - cc.x());
        // Go the short way round through the bulge (clockwise about cc seen from inside).
        while (a1 > a0) a1 -= 2 * M_PI;
        if (a0 - a1 > M_PI) a1 += 2 * M_PI;
        for (int i = 1; i < 10; ++i) {
          const double ang = a0 + (a1 - a0) * i / 10.0;
          pts.push_back(cc + R * Vec2(std::cos(ang), std::sin(ang)));
        }
      }
      pts.push_back(b);
      for (size_t i = 0; i + 1 < pts.size(); ++i) {
        w.streets.push_back(MakeStreet(pts[i], pts[i + 1], hw, k == curved ? 0.0 : pl,
                                       k == curved ? 0.0 : pr, sw));
        w.route_xy_m.push_back(pts[i]);
      }
    }
    loop_streets = w.streets.size();
    // A cross street between two roughly opposite corners (narrower, parking on one side).
    const int i0 = rng.UniformInt(0, n - 1), i1 = (i0 + n / 2) % n;
    w.streets.push_back(MakeStreet(corner[i0], corner[i1], rng.Uniform(2.8, 3.4), 2.2, 0.0,
                                   rng.Uniform(1.6, 2.4)));
    // Spurs outward from two other corners; the first ends in a turning circle (cul-de-sac).
    int made = 0;
    for (int k = 0; k < n && made < 2; ++k) {
      const int j = (i0 + 1 + 2 * k) % n;
      if (j == i0 || j == i1) continue;
      const Vec2 out = (corner[j] - c).normalized();
      const double turn = rng.Uniform(-0.35, 0.35);
      const Vec2 dir(std::cos(turn) * out.x() - std::sin(turn) * out.y(),
                     std::sin(turn) * out.x() + std::cos(turn) * out.y());
      const double len = rng.Uniform(40.0, 60.0);
      const Vec2 end = corner[j] + dir * len;
      w.streets.push_back(MakeStreet(corner[j], end, rng.Uniform(2.8, 3.6),
                                     rng.Bernoulli(0.5) ? 2.2 : 0.0, 2.2, rng.Uniform(1.8, 2.6)));
      if (made == 0) {
        PavedArea d;
        d.disc = true;
        d.center_m = end;
        d.half_m = {rng.Uniform(8.0, 10.0), 0.0};
        d.sidewalk_m = 2.5;
        w.paved.push_back(d);
      }
      ++made;
    }
  }

  void Extent() {
    Eigen::AlignedBox2d box;
    for (const Street& s : w.streets) box.extend(s.a_m), box.extend(s.b_m);
    for (const PavedArea& a : w.paved) box.extend(a.center_m);
    const double frontage = 45.0;  // buildings and lots behind the outermost streets
    w.extent_m = Eigen::AlignedBox2d(box.min() - Vec2::Constant(frontage + w.params.ground_margin_m),
                                     box.max() + Vec2::Constant(frontage + w.params.ground_margin_m));
  }

  void Ground() {
    // Relief: a gentle tilt and two broad hills (not world.cpp's sum of waves).
    Heightfield& g = w.ground;
    g.cell_m = 2.0;
    g.origin_m = w.extent_m.min();
    g.nx = static_cast<int>(std::ceil(w.extent_m.sizes().x() / g.cell_m)) + 1;
    g.ny = static_cast<int>(std::ceil(w.extent_m.sizes().y() / g.cell_m)) + 1;
    g.height_m.assign(static_cast<size_t>(g.nx) * g.ny, 0.0f);
    const double amp = w.params.relief_amplitude_m;
    const double tilt_dir = rng.Uniform(0, 2 * M_PI), tilt = amp * rng.Uniform(0.0, 0.006);
    struct Hill {
      Vec2 at;
      double sigma, height;
    };
    Hill hills[2];
    for (Hill& h : hills)
      h = {c + Vec2(rng.Uniform(-120, 120), rng.Uniform(-120, 120)), rng.Uniform(50.0, 110.0),
           amp * rng.Uniform(-0.8, 0.8)};
    for (int iy = 0; iy < g.ny; ++iy)
      for (int ix = 0; ix < g.nx; ++ix) {
        const Vec2 p = g.origin_m + g.cell_m * Vec2(ix, iy);
        double h = tilt * ((p - c).dot(Vec2(std::cos(tilt_dir), std::sin(tilt_dir))));
        for (const Hill& hl : hills)
          h += hl.height * std::exp(-0.5 * (p - hl.at).squaredNorm() / (hl.sigma * hl.sigma));
        g.height_m[static_cast<size_t>(iy) * g.nx + ix] = static_cast<float>(h);
      }
  }

  // Parking lots: rectangles beside two loop sides (outside of one, inside of another).
  void Lots() {
    for (int lot = 0; lot < 2; ++lot) {
      for (int tries = 0; tries < 20; ++tries) {
        const size_t k = static_cast<size_t>(rng.UniformInt(0, static_cast<int>(loop_streets) - 1));
        const Street& s = w.streets[k];
        const Vec2 d = s.b_m - s.a_m;
        if (d.norm() < 40.0) continue;
        const Vec2 t = d.normalized(), left(-t.y(), t.x());
        const double side = lot == 0 ? -1.0 : 1.0;
        const double hx = rng.Uniform(14.0, 18.0), hy = rng.Uniform(10.0, 12.0);
        const double clear = s.lanes_half_width_m + std::max(s.parking_left_m, s.parking_right_m) +
                             s.sidewalk_m;
        const Obb f{s.a_m + 0.5 * d + side * left * (clear + 1.0 + hy), hx, hy, std::atan2(t.y(), t.x())};
        // Clear of every other street and of what is placed (its own street touches it).
        bool ok = Free(f, 2.0) && InSite(f);
        for (size_t j = 0; j < w.streets.size() && ok; ++j) {
          if (j == k) continue;
          const Street& o = w.streets[j];
          const double cl = o.lanes_half_width_m + std::max(o.parking_left_m, o.parking_right_m) + o.sidewalk_m + 1.0;
          if (SegmentObbDistance(f, o.a_m, o.b_m) < cl) ok = false;
        }
        if (!ok) continue;
        PavedArea a;
        a.center_m = f.c;
        a.half_m = {hx, hy};
        a.yaw_rad = f.yaw;
        w.paved.push_back(a);
        // Two rows of perpendicular bays (2.7 m wide, cars 5 m deep) either side of an aisle.
        for (int row : {-1, 1})
          for (double x = -hx + 1.8; x + 1.8 <= hx; x += 2.7) {
            const Vec2 p = f.c + f.Ax() * x + f.Ay() * (row * (hy - 2.8));
            slots.push_back({p, f.yaw + M_PI / 2 + (row > 0 ? M_PI : 0.0), false});
          }
        break;
      }
    }
  }

  // Bays along the streets' parking lanes (parallel parking, 6.8 m apart, away from crossings).
  void StreetBays() {
    for (size_t k = 0; k < w.streets.size(); ++k) {
      const Street& s = w.streets[k];
      const Vec2 d = s.b_m - s.a_m;
      const double len = d.norm();
      if (len < 16.0) continue;
      const Vec2 t = d / len, left(-t.y(), t.x());
      const double yaw = std::atan2(t.y(), t.x());
      for (int side : {1, -1}) {
        const double pw = side > 0 ? s.parking_left_m : s.parking_right_m;
        if (pw <= 0) continue;
        for (double a = 8.0; a + 8.0 <= len; a += 6.8) {
          const Vec2 p = s.a_m + t * a + left * (side * (s.lanes_half_width_m + 0.5 * pw));
          if (OnOtherCarriageway(p, k, 3.5)) continue;
          slots.push_back({p, side > 0 ? yaw + M_PI : yaw, true});
        }
      }
      // Sidewalk centre lines (for people, furniture), away from crossings.
      for (int side : {1, -1}) {
        const double pw = side > 0 ? s.parking_left_m : s.parking_right_m;
        const double off = side * (s.lanes_half_width_m + pw + 0.5 * s.sidewalk_m);
        walks.push_back({s.a_m + left * off, s.b_m + left * off});
      }
    }
  }

  // ---- objects -----------------------------------------------------------------------------

  // Vehicle bodies: 0 compact, 1 sedan, 2 van (class car), 3 pickup, 4 box truck (class truck).
  void VehicleParts(Object& o, int type) {
    auto wheels = [&](double L, double W, double r) {
      for (double sx : {-1.0, 1.0})
        for (double sy : {-1.0, 1.0})
          o.parts.push_back(Ell(o.semantic_class, sx * (0.5 * L - 0.75), sy * (0.5 * W - 0.14), r, r,
                                0.11, r));
    };
    if (type <= 2) {
      o.semantic_class = sem::kCar;
      const double L = type == 0 ? rng.Uniform(3.6, 4.0) : type == 1 ? rng.Uniform(4.4, 4.9) : rng.Uniform(4.8, 5.3);
      const double W = type == 0 ? 1.7 : type == 1 ? 1.8 : 1.95;
      const double top = type == 2 ? 1.25 : 0.98, roof = type == 2 ? 2.0 : rng.Uniform(1.42, 1.5);
      const double cab = type == 2 ? 0.36 : 0.26;
      o.parts.push_back(Box(sem::kCar, 0, 0, 0.34, top, 0.5 * L, 0.5 * W));
      o.parts.push_back(Box(sem::kCar, -0.08 * L, 0, top, roof, cab * L, 0.5 * W - 0.08));
      wheels(L, W, 0.31);
    } else if (type == 3) {
      o.semantic_class = sem::kTruck;
      const double L = 5.3, W = 1.9;
      o.parts.push_back(Box(sem::kTruck, 0, 0, 0.45, 1.1, 0.5 * L, 0.5 * W));
      o.parts.push_back(Box(sem::kTruck, 0.2 * L, 0, 1.1, 1.85, 0.17 * L, 0.5 * W - 0.05));
      for (double sy : {-1.0, 1.0})  // bed walls
        o.parts.push_back(Box(sem::kTruck, -0.2 * L, sy * (0.5 * W - 0.04), 1.1, 1.5, 0.28 * L, 0.04));
      o.parts.push_back(Box(sem::kTruck, -0.5 * L + 0.04, 0, 1.1, 1.5, 0.04, 0.5 * W));
      wheels(L, W, 0.38);
    } else {
      o.semantic_class = sem::kTruck;
      const double L = 6.2, W = 2.2;
      o.parts.push_back(Box(sem::kTruck, 0.5 * L - 0.85, 0, 0.5, 2.5, 0.85, 0.5 * W - 0.05));
      o.parts.push_back(Box(sem::kTruck, -0.85, 0, 0.65, 3.2, 0.5 * L - 0.85, 0.5 * W));
      wheels(L, W, 0.45);
    }
    Size(o);
  }
  int VehicleType(bool street) {
    const double u = rng.Uniform();
    if (u < 0.3) return 0;
    if (u < 0.65) return 1;
    if (u < 0.85) return 2;
    if (u < 0.95 || !street) return 3;
    return 4;
  }
  void PersonParts(Object& o) {
    const double s = rng.Uniform(0.9, 1.1);
    for (double sy : {-0.1, 0.1}) o.parts.push_back(Box(sem::kPerson, 0, sy, 0.0, 0.85 * s, 0.08, 0.07));
    o.parts.push_back(Box(sem::kPerson, 0, 0, 0.85 * s, 1.45 * s, 0.13, 0.21));
    o.parts.push_back(Ell(sem::kPerson, 0, 0, 1.57 * s, 0.1, 0.09, 0.12));
    Size(o);
  }

  Obb Footprint(const Object& o, const Vec2& p, double yaw, double grow = 0.0) const {
    return Obb{p, 0.5 * o.size_m.x() + grow, 0.5 * o.size_m.y() + grow, yaw};
  }

  void ParkedVehicles() {
    // A few trailers, then every bay: long-parked, re-parked (< 1 m), or another car (or none)
    // in each epoch.
    int trailers = 0;
    for (size_t k = 0; k < slots.size(); ++k) {
      const Slot& s = slots[k];
      if (!rng.Bernoulli(0.8 * w.params.parked_car_density)) continue;
      const Vec2 fwd(std::cos(s.yaw), std::sin(s.yaw)), lat(-fwd.y(), fwd.x());
      if (s.street && trailers < 3 && rng.Bernoulli(0.08)) {
        Object& o = NewObject(ObjectKind::kTrailer, sem::kOtherVehicle);
        o.parts.push_back(Box(sem::kOtherVehicle, -0.4, 0, 0.6, 2.4, 2.1, 1.1));
        o.parts.push_back(Box(sem::kOtherVehicle, 2.1, 0, 0.4, 0.5, 0.5, 0.05));  // drawbar
        for (double sx : {-0.9, -0.1})
          for (double sy : {-1.0, 1.0}) o.parts.push_back(Ell(sem::kOtherVehicle, sx, sy, 0.3, 0.3, 0.1, 0.3));
        Size(o);
        o.T_map_object.assign(K, Pose(s.p, s.yaw));
        o.note = "trailer, unmoved in every epoch";
        occupied.push_back(Footprint(o, s.p, s.yaw));
        ++trailers;
        continue;
      }
      const double u = rng.Uniform();
      const int type = VehicleType(s.street);
      auto make = [&](int t) -> Object& {
        Object& o = NewObject(ObjectKind::kParkedCar, sem::kCar);
        VehicleParts(o, t);
        return o;
      };
      if (u < 0.1 || K == 1) {
        Object& o = make(type == 4 ? 2 : type);
        o.T_map_object.assign(K, Pose(s.p, s.yaw));
        o.note = "long-parked, unmoved in every epoch";
        occupied.push_back(Footprint(o, s.p, s.yaw, 0.1));
        continue;
      }
      if (u < 0.4) {
        // The same vehicle re-parked by 0.3-0.45 m along the bay each epoch, alternating sides
        // of the first epoch's spot (so any two epochs differ by < 1 m).
        Object& o = make(type == 4 ? 1 : type);
        for (int e = 0; e < K; ++e) {
          const double along = e == 0 ? 0.0 : (e % 2 ? 1.0 : -1.0) * rng.Uniform(0.3, 0.45);
          const double side = e == 0 ? 0.0 : rng.Uniform(-0.08, 0.08);
          o.T_map_object[e] = Pose(s.p + fwd * along + lat * side, s.yaw + (e == 0 ? 0.0 : rng.Uniform(-0.03, 0.03)));
        }
        o.note = "re-parked < 1 m between epochs";
        occupied.push_back(Footprint(o, s.p, s.yaw, 0.55));
        continue;
      }
      // Another vehicle (or none) each epoch; the bay changes at least once.
      std::vector<uint8_t> present(K);
      int count = 0;
      for (int e = 0; e < K; ++e) count += present[e] = rng.Bernoulli(0.6) ? 1 : 0;
      if (count == K) present[rng.UniformInt(0, K - 1)] = 0;
      if (count == 0) present[rng.UniformInt(0, K - 1)] = 1;
      for (int e = 0; e < K; ++e) {
        if (!present[e]) continue;
        Object& o = make(VehicleType(s.street));
        const Vec2 p = s.p + fwd * rng.Uniform(-0.25, 0.25);
        o.T_map_object.assign(K, Pose(p, s.yaw));
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.note = "parked in epoch " + std::to_string(e) + " only";
      }
      occupied.push_back(Obb{s.p, 3.4, 1.15, s.yaw});  // the bay, whoever parks in it
    }
  }

  void Containers() {
    // Shipping containers in the lots' corners (or beside a spur), never moved: static by
    // persistence although their class (other-object) is movable.
    int made = 0;
    for (const PavedArea& a : w.paved) {
      if (a.disc || made >= 3) continue;
      const Obb lot{a.center_m, a.half_m.x(), a.half_m.y(), a.yaw_rad};
      for (double sx : {-1.0, 1.0}) {
        const Vec2 p = lot.c + lot.Ax() * sx * (lot.hx + 3.6);
        const Obb f{p, 1.3, 3.1, lot.yaw};
        if (!Free(f, 0.5) || !StreetClear(f, 0.3) || !InSite(f)) continue;
        Object& o = NewObject(ObjectKind::kContainer, sem::kOtherObject);
        o.parts.push_back(Box(sem::kOtherObject, 0, 0, -0.1, 2.59, 1.22, 3.03));
        o.T_map_object.assign(K, Pose(p, lot.yaw, 1.22, 3.03));
        Size(o);
        o.note = "container, unmoved in every epoch";
        occupied.push_back(f);
        ++made;
        break;
      }
    }
  }

  void MakeBuilding(const Obb& f, double height, bool toward_left_street, uint32_t* id_out) {
    Object& o = NewObject(ObjectKind::kBuilding, sem::kBuilding);
    o.T_map_object.assign(K, Pose(f.c, f.yaw, f.hx, f.hy));
    const double top = height + Sink(o.T_map_object[0], H(f.c));
    const double u = rng.Uniform();
    if (u < 0.3) {
      // Main block at the front, a lower or higher wing at the back (two heights).
      const double front = toward_left_street ? -1.0 : 1.0;  // local y of the street side
      const double d = 0.6 * f.hy;
      o.parts.push_back(Box(sem::kBuilding, 0, front * (f.hy - d), -0.6, top, f.hx, d));
      const double wx = f.hx * rng.Uniform(0.4, 0.8);
      o.parts.push_back(Box(sem::kBuilding, f.hx - wx, -front * d * 0.5 + front * 0.2, -0.6,
                            top * rng.Uniform(0.45, 1.4), wx, f.hy - d + 0.2));
      o.note = "two wings";
    } else {
      o.parts.push_back(Box(sem::kBuilding, 0, 0, -0.6, top, f.hx, f.hy));
      if (u < 0.5 && top > 9.0)  // a recessed top storey
        o.parts.push_back(Box(sem::kBuilding, 0, 0, top - 0.2, top + rng.Uniform(2.5, 3.5),
                              0.7 * f.hx, 0.7 * f.hy));
    }
    Size(o);
    buildings.push_back(o.id);
    // The street-facing face of the footprint (local y = -hy toward a street on the left).
    const double fy = toward_left_street ? -f.hy : f.hy;
    const Vec2 a = f.c + f.Ax() * (-f.hx) + f.Ay() * fy, b = f.c + f.Ax() * f.hx + f.Ay() * fy;
    facades.push_back({o.id, a, b, f.Ay() * (toward_left_street ? -1.0 : 1.0)});
    if (id_out) *id_out = o.id;
  }

  void Buildings() {
    for (const Street& s : w.streets) {
      const Vec2 d = s.b_m - s.a_m;
      const double len = d.norm();
      if (len < 8.0) continue;
      const Vec2 t = d / len, left(-t.y(), t.x());
      for (int side : {1, -1}) {
        const double pw = side > 0 ? s.parking_left_m : s.parking_right_m;
        const double clear = s.lanes_half_width_m + pw + s.sidewalk_m;
        for (double a = rng.Uniform(1.0, 8.0); a < len;) {
          const double hx = 0.5 * rng.Uniform(10.0, 24.0), hy = 0.5 * rng.Uniform(8.0, 16.0);
          const double setback = rng.Uniform(1.5, 5.0);
          const Obb f{s.a_m + t * (a + hx) + left * (side * (clear + setback + hy)), hx, hy,
                      std::atan2(t.y(), t.x())};
          if (InSite(f) && Free(f, 1.5) && StreetClear(f, 1.0)) {
            // Local +y is left of the street: a building on the left faces it with its -y side.
            MakeBuilding(f, rng.Uniform(4.0, 18.0), side > 0, nullptr);
            occupied.push_back(f);
            a += 2 * hx + rng.Uniform(3.0, 9.0);
          } else {
            a += rng.Uniform(3.0, 6.0);
          }
        }
      }
    }
  }

  void Furniture() {
    // Along each sidewalk: trees at the curb, poles, signs, bins; hedges and fences behind.
    for (const Walk& wk : walks) {
      const Vec2 d = wk.b - wk.a;
      const double len = d.norm();
      if (len < 10.0) continue;
      const Vec2 t = d / len;
      for (double a = rng.Uniform(3, 9); a + 3 < len; a += rng.Uniform(8, 16)) {
        const Vec2 p = wk.a + t * a;
        const double u = rng.Uniform();
        Obb f{p, 0.4, 0.4, 0.0};
        if (!Free(f, 0.3)) continue;
        bool on_road = false;
        for (const Street& s : w.streets)
          if (SegmentDistance(p, s.a_m, s.b_m) < s.lanes_half_width_m + std::max(s.parking_left_m, s.parking_right_m) + 0.4)
            on_road = true;
        for (const PavedArea& pa : w.paved)
          if (pa.disc ? (p - pa.center_m).norm() < pa.half_m.x() + 0.5
                      : Overlap(f, Obb{pa.center_m, pa.half_m.x(), pa.half_m.y(), pa.yaw_rad}, 0.0))
            on_road = true;
        if (on_road) continue;
        if (u < 0.45) {
          Object& o = NewObject(ObjectKind::kTree, sem::kVegetation);
          o.T_map_object.assign(K, Pose(p, rng.Uniform(0, 2 * M_PI)));
          const double th = rng.Uniform(2.2, 3.2), ax = rng.Uniform(1.4, 2.6), az = rng.Uniform(1.6, 2.6);
          o.parts.push_back(Cyl(sem::kTrunk, 0, 0, -0.3, th + 0.4 * az, rng.Uniform(0.12, 0.22)));
          o.parts.push_back(Ell(sem::kVegetation, 0, 0, th + az, ax, ax, az));
          Size(o);
        } else if (u < 0.65) {
          Object& o = NewObject(ObjectKind::kPole, sem::kPole);
          o.T_map_object.assign(K, Pose(p, 0.0));
          const double h = rng.Uniform(5.5, 8.0);
          o.parts.push_back(Cyl(sem::kPole, 0, 0, -0.3, h, 0.09));
          o.parts.push_back(Box(sem::kPole, 0.6, 0, h - 0.15, h, 0.7, 0.08));  // lamp arm
          Size(o);
        } else if (u < 0.75) {
          Object& o = NewObject(ObjectKind::kSign, sem::kTrafficSign);
          o.T_map_object.assign(K, Pose(p, std::atan2(t.y(), t.x()) + M_PI / 2));
          const double h = rng.Uniform(2.3, 2.7);
          o.parts.push_back(Cyl(sem::kPole, 0, 0, -0.3, h, 0.04));
          o.parts.push_back(Cyl(sem::kTrafficSign, 0, 0.06, h - 0.05, h + 0.02, 0.35));
          Size(o);
        } else {
          // Bins: most stay, some are put elsewhere along the sidewalk each epoch.
          const bool stays = rng.Bernoulli(0.6);
          Object& o = NewObject(ObjectKind::kBin, sem::kOtherObject);
          for (int e = 0; e < K; ++e)
            o.T_map_object[e] = Pose(p + (stays || e == 0 ? 0.0 : rng.Uniform(-1.2, 1.2)) * t, 0.0);
          o.parts.push_back(Cyl(sem::kOtherObject, 0, 0, 0.0, 1.05, 0.3));
          Size(o);
          if (!stays && K > 1) o.note = "moved along the sidewalk between epochs";
        }
        occupied.push_back(f);
      }
    }
    // Hedges and fences along some building fronts (between sidewalk and facade).
    for (const Facade& fa : facades) {
      if (!rng.Bernoulli(0.25)) continue;
      const Vec2 m = 0.5 * (fa.a + fa.b) + fa.out * 0.9;
      const double hl = 0.5 * (fa.b - fa.a).norm() * 0.8;
      const double yaw = std::atan2(fa.b.y() - fa.a.y(), fa.b.x() - fa.a.x());
      const Obb f{m, hl, 0.35, yaw};
      if (!Free(f, -0.3) || !StreetClear(f, 0.0)) continue;
      if (rng.Bernoulli(0.5)) {
        Object& o = NewObject(ObjectKind::kBush, sem::kVegetation);
        o.T_map_object.assign(K, Pose(m, yaw));
        o.parts.push_back(Box(sem::kVegetation, 0, 0, -0.2, rng.Uniform(0.8, 1.4), hl, 0.3));
        Size(o);
      } else {
        Object& o = NewObject(ObjectKind::kFence, sem::kFence);
        o.T_map_object.assign(K, Pose(m, yaw));
        o.parts.push_back(Box(sem::kFence, 0, 0, -0.3, rng.Uniform(1.1, 1.8), hl, 0.03));
        Size(o);
      }
      occupied.push_back(f);
    }
  }

  // ---- epochs: route plan, people, traffic, changes ---------------------------------------

  double route_total = 0.0;
  std::vector<std::vector<Vec2>> windows;  // per epoch: route points of its planned session

  void RoutePlan() {
    route_total = RouteLength(w.route_xy_m);
    const double L = w.params.planned_session_m;
    double s = rng.Uniform(0.0, route_total);
    for (int e = 0; e < K; ++e) {
      if (e > 0) s += (1.0 - rng.Uniform(0.3, 0.6)) * L;
      w.epoch_route_start_m.push_back(s);
      std::vector<Vec2> pts;
      for (double a = 0.0; a <= L; a += 2.0) {
        Vec2 p;
        double yaw;
        RouteAt(w.route_xy_m, s + a, &p, &yaw);
        pts.push_back(p);
      }
      windows.push_back(std::move(pts));
    }
  }
  static double WindowDistance(const std::vector<Vec2>& win, const Vec2& p) {
    double best = 1e18;
    for (const Vec2& q : win) best = std::min(best, (q - p).squaredNorm());
    return std::sqrt(best);
  }

  void People() {
    for (int e = 0; e < K; ++e) {
      // Walks near the epoch's session.
      std::vector<const Walk*> near;
      for (const Walk& wk : walks)
        if (WindowDistance(windows[e], 0.5 * (wk.a + wk.b)) < 40.0 && (wk.b - wk.a).norm() > 12.0)
          near.push_back(&wk);
      if (near.empty()) continue;
      auto pick = [&]() -> const Walk& {
        return *near[rng.UniformInt(0, static_cast<int>(near.size()) - 1)];
      };
      // Standing people (alone or in small groups): present in this epoch only, still.
      for (int g = 0, groups = rng.UniformInt(3, 5); g < groups; ++g) {
        const Walk& wk = pick();
        const Vec2 d = wk.b - wk.a, t = d.normalized(), n(-t.y(), t.x());
        const Vec2 base = wk.a + d * rng.Uniform(0.15, 0.85);
        for (int k = 0, m = rng.UniformInt(1, 3); k < m; ++k) {
          const Vec2 p = base + t * (0.8 * k) + n * rng.Uniform(-0.4, 0.4);
          const Obb f{p, 0.25, 0.25, 0.0};
          if (!Free(f, 0.1)) continue;
          Object& o = NewObject(ObjectKind::kStandingPerson, sem::kPerson);
          PersonParts(o);
          o.T_map_object.assign(K, Pose(p, rng.Uniform(0, 2 * M_PI)));
          o.exists.assign(K, 0);
          o.exists[e] = 1;
          o.note = "stands during epoch " + std::to_string(e);
          occupied.push_back(f);
        }
      }
      // Walking people, back and forth along a sidewalk.
      for (int k = 0; k < 8; ++k) {
        const Walk& wk = pick();
        const Vec2 d = wk.b - wk.a, t = d.normalized();
        const double len = std::min(d.norm() - 2.0, rng.Uniform(8.0, 20.0));
        const Vec2 p = wk.a + t * rng.Uniform(1.0, d.norm() - 1.0 - len);
        Object& o = NewObject(ObjectKind::kPedestrian, sem::kPerson);
        PersonParts(o);
        o.T_map_object.assign(K, Pose(p, std::atan2(t.y(), t.x())));
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.speed_mps = rng.Uniform(0.8, 1.5);
        o.path_length_m = len;
        o.note = "walks in epoch " + std::to_string(e);
      }
    }
  }

  void Traffic() {
    constexpr double kRobotSpeed = 5.0;  // SessionParams{}.speed_mps: the lead car keeps pace
    for (int e = 0; e < K; ++e) {
      // The lead car: on the route, 11-18 m ahead of the planned session's start, at the
      // robot's speed for the whole session.
      Object& lead = NewObject(ObjectKind::kLeadCar, sem::kCar);
      VehicleParts(lead, 1);
      lead.kind = ObjectKind::kLeadCar;
      lead.exists.assign(K, 0);
      lead.exists[e] = 1;
      lead.speed_mps = kRobotSpeed;
      lead.route_start_m.assign(K, 0.0);
      lead.route_start_m[e] = w.epoch_route_start_m[e] + rng.Uniform(11.0, 18.0);
      Vec2 p;
      double yaw;
      RouteAt(w.route_xy_m, lead.route_start_m[e], &p, &yaw);
      lead.T_map_object.assign(K, Pose(p, yaw));
      lead.note = "drives ahead of the robot at its speed in epoch " + std::to_string(e);
      // Other traffic back and forth on streets near the session, in the right-hand lane.
      for (int k = 0; k < 4; ++k) {
        const size_t j = static_cast<size_t>(rng.UniformInt(0, static_cast<int>(w.streets.size()) - 1));
        const Street& s = w.streets[j];
        const Vec2 d = s.b_m - s.a_m;
        if (d.norm() < 20.0 || WindowDistance(windows[e], 0.5 * (s.a_m + s.b_m)) > 60.0) continue;
        const Vec2 t = d.normalized(), left(-t.y(), t.x());
        const Vec2 p0 = s.a_m + t * 2.0 - left * (0.5 * s.lanes_half_width_m);
        Object& o = NewObject(ObjectKind::kMovingCar, sem::kCar);
        VehicleParts(o, rng.UniformInt(0, 3));
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.T_map_object.assign(K, Pose(p0, std::atan2(t.y(), t.x())));
        o.speed_mps = rng.Uniform(3.0, 8.0);
        o.path_length_m = d.norm() - 4.0;
        o.note = "drives in epoch " + std::to_string(e);
      }
    }
  }

  void Boards() {
    // Boarded facades present in every epoch (static structure): two near the route.
    std::vector<std::pair<double, size_t>> order;
    for (size_t k = 0; k < facades.size(); ++k) {
      const Vec2 m = 0.5 * (facades[k].a + facades[k].b);
      double best = 1e18;
      for (const auto& win : windows) best = std::min(best, WindowDistance(win, m));
      order.push_back({best + rng.Uniform(0.0, 10.0), k});
    }
    std::sort(order.begin(), order.end());
    for (size_t i = 0; i < order.size() && i < 2; ++i) {
      const Facade& fa = facades[order[i].second];
      Object& o = AddBoards(fa);
      o.note = "boarded facade of building " + std::to_string(fa.building) + " (every epoch)";
      boarded.push_back(fa.building);
    }
  }
  std::vector<uint32_t> boarded;

  Object& AddBoards(const Facade& fa) {
    const Vec2 m = 0.5 * (fa.a + fa.b) + fa.out * 0.12;
    const double hl = std::max(1.0, 0.5 * (fa.b - fa.a).norm() - 0.8);
    const double yaw = std::atan2(fa.b.y() - fa.a.y(), fa.b.x() - fa.a.x());
    Object& o = NewObject(ObjectKind::kBoards, sem::kFence);
    o.T_map_object.assign(K, Pose(m, yaw, hl, 0.04));
    o.parts.push_back(Box(sem::kFence, 0, 0, -0.3, 3.0 + Sink(o.T_map_object[0], H(m)), hl, 0.04));
    Size(o);
    return o;
  }

  void Changes() {
    std::vector<uint8_t> used(w.objects.size() + 64, 0);
    for (uint32_t b : boarded) used[b] = 1;
    for (int e = 1; e < K; ++e) {
      // Nearest unused building to the epoch's session: demolished from e on.
      auto nearest = [&](double skip_below) -> int {
        int best = -1;
        double bd = 1e18;
        for (size_t k = 0; k < facades.size(); ++k) {
          const Facade& fa = facades[k];
          if (used[fa.building]) continue;
          const double d = WindowDistance(windows[e], 0.5 * (fa.a + fa.b));
          if (d < bd && d >= skip_below) bd = d, best = static_cast<int>(k);
        }
        return best;
      };
      if (const int k = nearest(0.0); k >= 0) {
        Object& b = w.objects[facades[k].building - 1];
        used[b.id] = 1;
        for (int j = e; j < K; ++j) b.exists[j] = 0;
        b.note += (b.note.empty() ? "" : ", ") + std::string("demolished before epoch ") + std::to_string(e);
        w.changes.push_back({e, b.id, "demolished"});
      }
      // Boards in front of another facade, in epoch e only.
      if (const int k = nearest(0.0); k >= 0) {
        const Facade fa = facades[k];
        used[fa.building] = 1;
        Object& o = AddBoards(fa);
        o.exists.assign(K, 0);
        o.exists[e] = 1;
        o.note = "construction boards before building " + std::to_string(fa.building) +
                 " in epoch " + std::to_string(e) + " only";
        w.changes.push_back({e, o.id, "boards"});
        if (e + 1 < K) w.changes.push_back({e + 1, o.id, "boards removed"});
      }
      // A new shed or garage (building) beside a sidewalk of the session, from epoch e on.
      for (int tries = 0; tries < 60; ++tries) {
        const Vec2 q = windows[e][static_cast<size_t>(rng.UniformInt(0, static_cast<int>(windows[e].size()) - 1))];
        const double ang = rng.Uniform(0, 2 * M_PI), dist = rng.Uniform(9.0, 18.0);
        const Obb f{q + dist * Vec2(std::cos(ang), std::sin(ang)), rng.Uniform(2.0, 3.5),
                    rng.Uniform(2.0, 3.0), rng.Uniform(0, M_PI)};
        if (!InSite(f) || !Free(f, 1.0) || !StreetClear(f, 0.5)) continue;
        Object& o = NewObject(ObjectKind::kBuilding, sem::kBuilding);
        o.T_map_object.assign(K, Pose(f.c, f.yaw, f.hx, f.hy));
        o.parts.push_back(Box(sem::kBuilding, 0, 0, -0.4, rng.Uniform(2.6, 3.4) + Sink(o.T_map_object[0], H(f.c)),
                              f.hx, f.hy));
        Size(o);
        for (int j = 0; j < e; ++j) o.exists[j] = 0;
        o.note = "shed built before epoch " + std::to_string(e);
        occupied.push_back(f);
        w.changes.push_back({e, o.id, "new structure"});
        break;
      }
    }
  }

  void Generate() {
    c = w.params.origin_xy_m;
    Layout();
    Extent();
    Ground();
    Lots();
    StreetBays();
    // Bays reserve their footprints before buildings and furniture are placed.
    for (const Slot& s : slots) occupied.push_back(Obb{s.p, 3.4, 1.15, s.yaw});
    const size_t bay_reservations = occupied.size();
    Containers();
    Buildings();
    RoutePlan();
    Boards();
    Furniture();
    // The bays' reservations are replaced by the vehicles' own footprints.
    occupied.erase(occupied.begin(), occupied.begin() + static_cast<long>(bay_reservations));
    ParkedVehicles();
    People();
    Traffic();
    if (w.params.structural_changes) Changes();
    for (Object& o : w.objects)
      for (int e = 0; e < K; ++e) o.state[e] = ComputeState(o, e, K);
  }
};

}  // namespace

void GenerateTown(World& w, uint64_t seed) {
  // The lot-grid fields keep neutral values (the town has no lots).
  w.lots_per_side = 0;
  w.lot_size_m = 0.0;
  w.road_width_m = 0.0;
  w.sidewalk_width_m = 0.0;
  Town t(w, seed);
  t.Generate();
}

uint16_t TownGroundClass(const World& w, double x, double y) {
  const Vec2 p(x, y);
  // The most "road-like" class any street or paved area gives the point wins.
  int best = 0;  // 0 terrain, 1 sidewalk, 2 parking, 3 road
  for (const Street& s : w.streets) {
    double side = 0.0;
    const double d = SegmentDistance(p, s.a_m, s.b_m, nullptr, &side);
    const double pw = side > 0 ? s.parking_left_m : s.parking_right_m;
    if (d <= s.lanes_half_width_m) return sem::kRoad;
    if (d <= s.lanes_half_width_m + pw) best = std::max(best, 2);
    else if (d <= s.lanes_half_width_m + pw + s.sidewalk_m) best = std::max(best, 1);
  }
  for (const PavedArea& a : w.paved) {
    if (a.disc) {
      const double d = (p - a.center_m).norm();
      if (d <= a.half_m.x()) return sem::kRoad;
      if (d <= a.half_m.x() + a.sidewalk_m) best = std::max(best, 1);
    } else {
      const Obb o{a.center_m, a.half_m.x(), a.half_m.y(), a.yaw_rad};
      const Vec2 l = o.ToLocal(p);
      if (std::abs(l.x()) <= o.hx && std::abs(l.y()) <= o.hy) best = std::max(best, 2);
    }
  }
  return best == 2 ? sem::kParking : best == 1 ? sem::kSidewalk : sem::kTerrain;
}

}  // namespace mapkeep::sim::internal
