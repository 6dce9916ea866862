// Analytic ray casting: oriented boxes, vertical cylinders, ellipsoids and a triangulated
// heightfield, with a 2-D uniform grid (the heightfield's cells) over the primitives.

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim {

namespace internal {

void ComputeBounds(WorldPrim& p) {
  const Eigen::Vector3d& h = p.half;
  double ex, ey;
  if (p.shape == ShapeKind::kBox) {
    ex = std::abs(p.cos_yaw) * h.x() + std::abs(p.sin_yaw) * h.y();
    ey = std::abs(p.sin_yaw) * h.x() + std::abs(p.cos_yaw) * h.y();
    p.bound_radius = h.norm();
  } else if (p.shape == ShapeKind::kCylinder) {
    ex = ey = h.x();
    p.bound_radius = std::hypot(h.x(), h.z());
  } else {
    ex = ey = std::max(h.x(), h.y());
    p.bound_radius = h.maxCoeff();
  }
  p.aabb_min = p.center - Eigen::Vector3d(ex, ey, h.z());
  p.aabb_max = p.center + Eigen::Vector3d(ex, ey, h.z());
}

void AppendPrims(const Object& o, const Isometry3d& T_map_object, std::vector<WorldPrim>& out) {
  const double yaw0 = YawOf(T_map_object);
  for (const Part& part : o.parts) {
    WorldPrim p;
    p.shape = part.shape;
    p.semantic_class = part.semantic_class;
    p.instance = o.id;
    p.center = T_map_object * part.center_m;
    p.half = part.half_size_m;
    const double yaw = yaw0 + part.yaw_rad;
    p.cos_yaw = std::cos(yaw);
    p.sin_yaw = std::sin(yaw);
    ComputeBounds(p);
    out.push_back(p);
  }
}

namespace {
// World -> primitive-local rotation (inverse yaw) and back.
inline Eigen::Vector3d ToLocal(const WorldPrim& p, const Eigen::Vector3d& v) {
  return {p.cos_yaw * v.x() + p.sin_yaw * v.y(), -p.sin_yaw * v.x() + p.cos_yaw * v.y(), v.z()};
}
inline Eigen::Vector3d ToWorld(const WorldPrim& p, const Eigen::Vector3d& v) {
  return {p.cos_yaw * v.x() - p.sin_yaw * v.y(), p.sin_yaw * v.x() + p.cos_yaw * v.y(), v.z()};
}
}  // namespace

bool IntersectPrim(const WorldPrim& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                   double t_min, double& t_best, Eigen::Vector3d& normal) {
  // Bounding-sphere rejection.
  const Eigen::Vector3d oc = o - p.center;
  const double b_s = oc.dot(d);
  const double c_s = oc.squaredNorm() - p.bound_radius * p.bound_radius;
  if (c_s > 0.0 && (b_s > 0.0 || b_s * b_s < c_s)) return false;
  if (c_s > 0.0 && -b_s - std::sqrt(std::max(0.0, b_s * b_s - c_s)) > t_best) return false;

  const Eigen::Vector3d lo = ToLocal(p, oc), ld = ToLocal(p, d);
  const Eigen::Vector3d& h = p.half;
  if (p.shape == ShapeKind::kBox) {
    double tn = -std::numeric_limits<double>::infinity(), tf = -tn;
    int axis = -1;
    double sign = 0.0;
    for (int a = 0; a < 3; ++a) {
      if (std::abs(ld[a]) < 1e-12) {
        if (lo[a] < -h[a] || lo[a] > h[a]) return false;
        continue;
      }
      const double inv = 1.0 / ld[a];
      double t0 = (-h[a] - lo[a]) * inv, t1 = (h[a] - lo[a]) * inv;
      double s = -1.0;
      if (t0 > t1) std::swap(t0, t1), s = 1.0;
      if (t0 > tn) tn = t0, axis = a, sign = s;
      tf = std::min(tf, t1);
      if (tn > tf) return false;
    }
    if (tn <= t_min || tn >= t_best || axis < 0) return false;
    t_best = tn;
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    n[axis] = sign;
    normal = ToWorld(p, n);
    return true;
  }
  if (p.shape == ShapeKind::kCylinder) {
    const double r = h.x();
    double t_hit = std::numeric_limits<double>::infinity();
    Eigen::Vector3d n_hit = Eigen::Vector3d::UnitZ();
    const double a = ld.x() * ld.x() + ld.y() * ld.y();
    if (a > 1e-12) {
      const double b = lo.x() * ld.x() + lo.y() * ld.y();
      const double c = lo.x() * lo.x() + lo.y() * lo.y() - r * r;
      const double disc = b * b - a * c;
      if (disc >= 0.0) {
        const double t = (-b - std::sqrt(disc)) / a;
        const double z = lo.z() + t * ld.z();
        if (t > t_min && z >= -h.z() && z <= h.z()) {
          t_hit = t;
          const Eigen::Vector3d q = lo + t * ld;
          n_hit = Eigen::Vector3d(q.x(), q.y(), 0.0) / r;
        }
      }
    }
    if (std::abs(ld.z()) > 1e-12) {
      for (double zc : {-h.z(), h.z()}) {
        const double t = (zc - lo.z()) / ld.z();
        if (t <= t_min || t >= t_hit) continue;
        const Eigen::Vector3d q = lo + t * ld;
        if (q.x() * q.x() + q.y() * q.y() <= r * r) {
          t_hit = t;
          n_hit = Eigen::Vector3d(0, 0, zc > 0 ? 1.0 : -1.0);
        }
      }
    }
    if (t_hit >= t_best) return false;
    t_best = t_hit;
    normal = ToWorld(p, n_hit);
    return true;
  }
  // Ellipsoid: scale to the unit sphere.
  const Eigen::Vector3d so = lo.cwiseQuotient(h), sd = ld.cwiseQuotient(h);
  const double a = sd.squaredNorm(), b = so.dot(sd), c = so.squaredNorm() - 1.0;
  const double disc = b * b - a * c;
  if (disc < 0.0) return false;
  const double t = (-b - std::sqrt(disc)) / a;
  if (t <= t_min || t >= t_best) return false;
  t_best = t;
  const Eigen::Vector3d q = so + t * sd;
  normal = ToWorld(p, q.cwiseQuotient(h)).normalized();
  return true;
}

bool InsidePrim(const WorldPrim& p, const Eigen::Vector3d& x, double margin_m) {
  const Eigen::Vector3d l = ToLocal(p, x - p.center);
  const Eigen::Vector3d& h = p.half;
  if (p.shape == ShapeKind::kBox)
    return std::abs(l.x()) < h.x() - margin_m && std::abs(l.y()) < h.y() - margin_m &&
           std::abs(l.z()) < h.z() - margin_m;
  if (p.shape == ShapeKind::kCylinder)
    return std::hypot(l.x(), l.y()) < h.x() - margin_m && std::abs(l.z()) < h.z() - margin_m;
  const Eigen::Vector3d s = l.cwiseQuotient(h + Eigen::Vector3d::Constant(-margin_m));
  return margin_m < h.minCoeff() && s.squaredNorm() < 1.0;
}

}  // namespace internal

// ---------------------------------------------------------------------------------------------
// EpochScene

using internal::WorldPrim;

struct EpochScene::Impl {
  const Heightfield* ground = nullptr;
  std::vector<WorldPrim> prims;
  // Grid = the heightfield's cells: (nx - 1) x (ny - 1); CSR lists of primitive indices.
  int cx = 0, cy = 0;
  std::vector<uint32_t> cell_start;  // cx * cy + 1
  std::vector<uint32_t> cell_items;
  std::vector<float> cell_zmin, cell_zmax;  // ground height range per cell
  double z_top = 0.0;                       // highest point of anything

  void Build() {
    const Heightfield& g = *ground;
    cx = std::max(0, g.nx - 1);
    cy = std::max(0, g.ny - 1);
    const size_t nc = static_cast<size_t>(cx) * cy;
    std::vector<uint32_t> counts(nc + 1, 0);
    z_top = -1e18;
    auto cell_range = [&](const WorldPrim& p, int& x0, int& x1, int& y0, int& y1) {
      x0 = std::clamp(static_cast<int>(std::floor((p.aabb_min.x() - g.origin_m.x()) / g.cell_m)), 0, cx - 1);
      x1 = std::clamp(static_cast<int>(std::floor((p.aabb_max.x() - g.origin_m.x()) / g.cell_m)), 0, cx - 1);
      y0 = std::clamp(static_cast<int>(std::floor((p.aabb_min.y() - g.origin_m.y()) / g.cell_m)), 0, cy - 1);
      y1 = std::clamp(static_cast<int>(std::floor((p.aabb_max.y() - g.origin_m.y()) / g.cell_m)), 0, cy - 1);
    };
    if (nc == 0) return;
    for (const WorldPrim& p : prims) {
      int x0, x1, y0, y1;
      cell_range(p, x0, x1, y0, y1);
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) ++counts[static_cast<size_t>(y) * cx + x + 1];
      z_top = std::max(z_top, p.aabb_max.z());
    }
    for (size_t i = 0; i < nc; ++i) counts[i + 1] += counts[i];
    cell_start = counts;
    cell_items.resize(cell_start[nc]);
    std::vector<uint32_t> fill(cell_start.begin(), cell_start.end() - 1);
    for (uint32_t i = 0; i < prims.size(); ++i) {
      int x0, x1, y0, y1;
      cell_range(prims[i], x0, x1, y0, y1);
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) cell_items[fill[static_cast<size_t>(y) * cx + x]++] = i;
    }
    cell_zmin.resize(nc);
    cell_zmax.resize(nc);
    for (int y = 0; y < cy; ++y)
      for (int x = 0; x < cx; ++x) {
        const float h00 = g.height_m[static_cast<size_t>(y) * g.nx + x];
        const float h10 = g.height_m[static_cast<size_t>(y) * g.nx + x + 1];
        const float h01 = g.height_m[static_cast<size_t>(y + 1) * g.nx + x];
        const float h11 = g.height_m[static_cast<size_t>(y + 1) * g.nx + x + 1];
        cell_zmin[static_cast<size_t>(y) * cx + x] = std::min({h00, h10, h01, h11});
        cell_zmax[static_cast<size_t>(y) * cx + x] = std::max({h00, h10, h01, h11});
        z_top = std::max(z_top, static_cast<double>(cell_zmax[static_cast<size_t>(y) * cx + x]));
      }
  }

  // Ray-triangle (Moller-Trumbore); updates t_best and normal (upward).
  static bool Tri(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& a,
                  const Eigen::Vector3d& b, const Eigen::Vector3d& c, double t_min, double& t_best,
                  Eigen::Vector3d& normal) {
    const Eigen::Vector3d e1 = b - a, e2 = c - a;
    const Eigen::Vector3d pv = d.cross(e2);
    const double det = e1.dot(pv);
    if (std::abs(det) < 1e-14) return false;
    const double inv = 1.0 / det;
    const Eigen::Vector3d tv = o - a;
    const double u = tv.dot(pv) * inv;
    if (u < -1e-9 || u > 1.0 + 1e-9) return false;
    const Eigen::Vector3d qv = tv.cross(e1);
    const double v = d.dot(qv) * inv;
    if (v < -1e-9 || u + v > 1.0 + 1e-9) return false;
    const double t = e2.dot(qv) * inv;
    if (t <= t_min || t >= t_best) return false;
    t_best = t;
    Eigen::Vector3d n = e1.cross(e2);
    if (n.z() < 0) n = -n;
    normal = n.normalized();
    return true;
  }

  bool GroundCell(int x, int y, const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t0,
                  double t1, double& t_best, Eigen::Vector3d& normal) const {
    const size_t ci = static_cast<size_t>(y) * cx + x;
    const double za = o.z() + t0 * d.z(), zb = o.z() + t1 * d.z();
    if (std::min(za, zb) > cell_zmax[ci] + 1e-6 || std::max(za, zb) < cell_zmin[ci] - 1e-6)
      return false;
    const Heightfield& g = *ground;
    const double x0 = g.origin_m.x() + x * g.cell_m, y0 = g.origin_m.y() + y * g.cell_m;
    const Eigen::Vector3d p00(x0, y0, g.height_m[static_cast<size_t>(y) * g.nx + x]);
    const Eigen::Vector3d p10(x0 + g.cell_m, y0, g.height_m[static_cast<size_t>(y) * g.nx + x + 1]);
    const Eigen::Vector3d p01(x0, y0 + g.cell_m, g.height_m[static_cast<size_t>(y + 1) * g.nx + x]);
    const Eigen::Vector3d p11(x0 + g.cell_m, y0 + g.cell_m,
                              g.height_m[static_cast<size_t>(y + 1) * g.nx + x + 1]);
    bool hit = Tri(o, d, p00, p10, p11, 1e-9, t_best, normal);   // u >= v
    hit |= Tri(o, d, p00, p11, p01, 1e-9, t_best, normal);       // u < v
    return hit;
  }

  std::optional<RayHit> Cast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range,
                             const std::vector<WorldPrim>* extra, int ignore_prim) const {
    double t_best = max_range;
    Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
    int hit_prim = -1;       // >= 0 scene prim, <= -2 extra prim (-2 - index), -1 ground/none
    bool hit_any = false;
    if (extra) {
      for (size_t i = 0; i < extra->size(); ++i)
        if (internal::IntersectPrim((*extra)[i], o, d, 1e-9, t_best, normal)) {
          hit_prim = -2 - static_cast<int>(i);
          hit_any = true;
        }
    }
    const Heightfield& g = *ground;
    if (cx > 0 && cy > 0) {
      // Clip the ray to the grid's xy box.
      const double gx0 = g.origin_m.x(), gy0 = g.origin_m.y();
      const double gx1 = gx0 + cx * g.cell_m, gy1 = gy0 + cy * g.cell_m;
      double t_enter = 0.0, t_exit = t_best;
      const double lo[2] = {gx0, gy0}, hi[2] = {gx1, gy1};
      bool inside = true;
      for (int a = 0; a < 2 && inside; ++a) {
        if (std::abs(d[a]) < 1e-12) {
          if (o[a] < lo[a] || o[a] > hi[a]) inside = false;
          continue;
        }
        double ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
        if (ta > tb) std::swap(ta, tb);
        t_enter = std::max(t_enter, ta);
        t_exit = std::min(t_exit, tb);
        if (t_enter > t_exit) inside = false;
      }
      if (inside) {
        const Eigen::Vector3d ps = o + d * (t_enter + 1e-9);
        int ix = std::clamp(static_cast<int>(std::floor((ps.x() - gx0) / g.cell_m)), 0, cx - 1);
        int iy = std::clamp(static_cast<int>(std::floor((ps.y() - gy0) / g.cell_m)), 0, cy - 1);
        const int sx = d.x() > 0 ? 1 : -1, sy = d.y() > 0 ? 1 : -1;
        const double inf = std::numeric_limits<double>::infinity();
        const double tdx = std::abs(d.x()) > 1e-12 ? g.cell_m / std::abs(d.x()) : inf;
        const double tdy = std::abs(d.y()) > 1e-12 ? g.cell_m / std::abs(d.y()) : inf;
        double tmx = std::abs(d.x()) > 1e-12
                         ? ((gx0 + (ix + (sx > 0 ? 1 : 0)) * g.cell_m) - o.x()) / d.x()
                         : inf;
        double tmy = std::abs(d.y()) > 1e-12
                         ? ((gy0 + (iy + (sy > 0 ? 1 : 0)) * g.cell_m) - o.y()) / d.y()
                         : inf;
        double t_cell0 = t_enter;
        while (true) {
          const double t_cell1 = std::min({tmx, tmy, t_exit});
          if (GroundCell(ix, iy, o, d, t_cell0, std::min(t_cell1, t_best), t_best, normal)) {
            hit_prim = -1;
            hit_any = true;
          }
          const size_t ci = static_cast<size_t>(iy) * cx + ix;
          for (uint32_t k = cell_start[ci]; k < cell_start[ci + 1]; ++k) {
            const uint32_t pi = cell_items[k];
            if (static_cast<int>(pi) == ignore_prim) continue;
            if (internal::IntersectPrim(prims[pi], o, d, 1e-9, t_best, normal)) {
              hit_prim = static_cast<int>(pi);
              hit_any = true;
            }
          }
          if (t_best <= t_cell1 || t_cell1 >= t_exit) break;
          // Above everything and going up: nothing more to hit.
          if (d.z() >= 0.0 && o.z() + t_cell1 * d.z() > z_top) break;
          t_cell0 = t_cell1;
          if (tmx < tmy) {
            ix += sx;
            tmx += tdx;
            if (ix < 0 || ix >= cx) break;
          } else {
            iy += sy;
            tmy += tdy;
            if (iy < 0 || iy >= cy) break;
          }
        }
      }
    }
    if (!hit_any) return std::nullopt;
    RayHit h;
    h.range_m = t_best;
    h.normal = normal;
    if (hit_prim >= 0) {
      h.instance = prims[hit_prim].instance;
      h.semantic_class = prims[hit_prim].semantic_class;
    } else if (hit_prim <= -2) {
      const WorldPrim& p = (*extra)[-2 - hit_prim];
      h.instance = p.instance;
      h.semantic_class = p.semantic_class;
    } else {
      h.instance = 0;
      h.semantic_class = 0;  // ground: the caller asks World::GroundClass
    }
    return h;
  }

  bool Inside(const Eigen::Vector3d& p, int ignore_prim, uint32_t ignore_instance,
              double margin) const {
    const Heightfield& g = *ground;
    if (cx == 0 || cy == 0) return false;
    const int ix = static_cast<int>(std::floor((p.x() - g.origin_m.x()) / g.cell_m));
    const int iy = static_cast<int>(std::floor((p.y() - g.origin_m.y()) / g.cell_m));
    if (ix < 0 || iy < 0 || ix >= cx || iy >= cy) return false;
    const size_t ci = static_cast<size_t>(iy) * cx + ix;
    for (uint32_t k = cell_start[ci]; k < cell_start[ci + 1]; ++k) {
      const uint32_t pi = cell_items[k];
      if (static_cast<int>(pi) == ignore_prim) continue;
      if (ignore_instance != 0 && prims[pi].instance == ignore_instance) continue;
      if (internal::InsidePrim(prims[pi], p, margin)) return true;
    }
    return false;
  }
};

EpochScene::EpochScene(const World& world, int epoch, bool static_state_only)
    : impl_(std::make_unique<Impl>()) {
  impl_->ground = &world.ground;
  for (const Object& o : world.objects) {
    if (!o.ExistsIn(epoch) || o.moving()) continue;
    if (static_state_only && o.state[epoch] != State::kStatic) continue;
    internal::AppendPrims(o, o.T_map_object[epoch], impl_->prims);
  }
  impl_->Build();
}
EpochScene::~EpochScene() = default;
EpochScene::EpochScene(EpochScene&&) noexcept = default;
EpochScene& EpochScene::operator=(EpochScene&&) noexcept = default;

std::optional<RayHit> EpochScene::Cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                                       double max_range_m) const {
  return impl_->Cast(origin, dir, max_range_m, nullptr, -1);
}

bool EpochScene::InsideSolid(const Eigen::Vector3d& p, uint32_t ignore_instance) const {
  return impl_->Inside(p, -1, ignore_instance, 1e-3);
}

namespace internal {

std::optional<RayHit> SceneAccess::Cast(const EpochScene& scene, const Eigen::Vector3d& origin,
                                        const Eigen::Vector3d& dir, double max_range_m,
                                        const std::vector<WorldPrim>& extra, int ignore_prim) {
  return scene.impl_->Cast(origin, dir, max_range_m, extra.empty() ? nullptr : &extra,
                           ignore_prim);
}
bool SceneAccess::Inside(const EpochScene& scene, const Eigen::Vector3d& p, int ignore_prim,
                         double margin_m) {
  return scene.impl_->Inside(p, ignore_prim, 0, margin_m);
}
const std::vector<WorldPrim>& SceneAccess::Prims(const EpochScene& scene) {
  return scene.impl_->prims;
}

// ---------------------------------------------------------------------------------------------
// Surface sampling

void SamplePrimSurface(const WorldPrim& p, double s, std::vector<Eigen::Vector3d>& out) {
  const Eigen::Vector3d& h = p.half;
  auto emit = [&](const Eigen::Vector3d& local) { out.push_back(p.center + ToWorld(p, local)); };
  if (p.shape == ShapeKind::kBox) {
    for (int a = 0; a < 3; ++a) {
      const int b = (a + 1) % 3, c = (a + 2) % 3;
      const int nb = std::max(1, static_cast<int>(std::ceil(2 * h[b] / s)));
      const int nc = std::max(1, static_cast<int>(std::ceil(2 * h[c] / s)));
      for (double sign : {-1.0, 1.0})
        for (int i = 0; i < nb; ++i)
          for (int j = 0; j < nc; ++j) {
            Eigen::Vector3d l;
            l[a] = sign * h[a];
            l[b] = -h[b] + (i + 0.5) * 2 * h[b] / nb;
            l[c] = -h[c] + (j + 0.5) * 2 * h[c] / nc;
            emit(l);
          }
    }
    return;
  }
  if (p.shape == ShapeKind::kCylinder) {
    const double r = h.x();
    const int nt = std::max(6, static_cast<int>(std::ceil(2 * M_PI * r / s)));
    const int nz = std::max(1, static_cast<int>(std::ceil(2 * h.z() / s)));
    for (int k = 0; k < nz; ++k)
      for (int i = 0; i < nt; ++i) {
        const double th = 2 * M_PI * (i + 0.5 * (k & 1)) / nt;
        emit({r * std::cos(th), r * std::sin(th), -h.z() + (k + 0.5) * 2 * h.z() / nz});
      }
    // Caps: rings.
    const int nr = std::max(1, static_cast<int>(std::ceil(r / s)));
    for (double zc : {-h.z(), h.z()})
      for (int k = 0; k < nr; ++k) {
        const double rr = (k + 0.5) * r / nr;
        const int n = std::max(3, static_cast<int>(std::ceil(2 * M_PI * rr / s)));
        for (int i = 0; i < n; ++i) {
          const double th = 2 * M_PI * i / n;
          emit({rr * std::cos(th), rr * std::sin(th), zc});
        }
      }
    return;
  }
  // Ellipsoid: Fibonacci lattice with the count from the area (Thomsen's approximation).
  const double a = h.x(), b = h.y(), c = h.z(), pp = 1.6075;
  const double area = 4 * M_PI *
      std::pow((std::pow(a * b, pp) + std::pow(a * c, pp) + std::pow(b * c, pp)) / 3.0, 1.0 / pp);
  const int n = std::max(8, static_cast<int>(std::ceil(area / (s * s))));
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - 2.0 * (i + 0.5) / n;
    const double r = std::sqrt(std::max(0.0, 1.0 - z * z));
    const double th = golden * i;
    emit({a * r * std::cos(th), b * r * std::sin(th), c * z});
  }
}

}  // namespace internal
}  // namespace mapkeep::sim
