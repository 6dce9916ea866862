#pragma once
// Internals shared by the simulator's .cpp files (not part of the public API).

#include <cmath>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "core/sim/simulator.h"

namespace mapkeep::sim::internal {

/// splitmix64 finaliser: a good 64-bit mix, the basis of every counter-based random number.
inline uint64_t Mix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline uint64_t Hash(uint64_t a, uint64_t b) { return Mix64(a ^ Mix64(b)); }
inline uint64_t Hash(uint64_t a, uint64_t b, uint64_t c) { return Hash(Hash(a, b), c); }
inline uint64_t Hash(uint64_t a, uint64_t b, uint64_t c, uint64_t d) {
  return Hash(Hash(a, b, c), d);
}
/// Uniform in [0, 1) from a hash.
inline double ToUnit(uint64_t h) { return static_cast<double>(h >> 11) * 0x1.0p-53; }
/// Standard normal from two hashes (Box-Muller).
inline double ToGauss(uint64_t h1, uint64_t h2) {
  const double u1 = std::max(ToUnit(h1), 1e-300);
  const double u2 = ToUnit(h2);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

/// A sequential generator for world generation (single-threaded there).
class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(Mix64(seed)) {}
  uint64_t Next() { return state_ = Mix64(state_); }
  double Uniform() { return ToUnit(Next()); }
  double Uniform(double a, double b) { return a + (b - a) * Uniform(); }
  int UniformInt(int a, int b) {  // inclusive
    return a + static_cast<int>(Next() % static_cast<uint64_t>(b - a + 1));
  }
  bool Bernoulli(double p) { return Uniform() < p; }
  double Gauss() { return ToGauss(Next(), Next()); }

 private:
  uint64_t state_;
};

/// A part placed in the map frame (yaw-only rotation).
struct WorldPrim {
  ShapeKind shape = ShapeKind::kBox;
  uint16_t semantic_class = 0;
  uint32_t instance = 0;
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  Eigen::Vector3d half = Eigen::Vector3d::Ones();
  double cos_yaw = 1.0, sin_yaw = 0.0;
  Eigen::Vector3d aabb_min, aabb_max;
  double bound_radius = 0.0;  // sphere around center containing the solid
};

/// Places every part of `o` at pose T_map_object (yaw-only).
void AppendPrims(const Object& o, const Isometry3d& T_map_object, std::vector<WorldPrim>& out);
void ComputeBounds(WorldPrim& p);

/// Ray-primitive intersection: smallest t > t_min; false when none below t_best (which is
/// updated, with the outward normal).
bool IntersectPrim(const WorldPrim& p, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                   double t_min, double& t_best, Eigen::Vector3d& normal);
/// Strictly inside (by more than margin_m).
bool InsidePrim(const WorldPrim& p, const Eigen::Vector3d& x, double margin_m);

struct SceneAccess {
  /// Casts against the epoch scene plus `extra` prims (moving objects at one instant).
  static std::optional<RayHit> Cast(const EpochScene& scene, const Eigen::Vector3d& origin,
                                    const Eigen::Vector3d& dir, double max_range_m,
                                    const std::vector<WorldPrim>& extra, int ignore_prim = -1);
  /// Inside any solid of the scene other than prim index `ignore_prim`.
  static bool Inside(const EpochScene& scene, const Eigen::Vector3d& p, int ignore_prim,
                     double margin_m);
  static const std::vector<WorldPrim>& Prims(const EpochScene& scene);
};

/// State of an object in an epoch by the persistence rules of simulator.h.
State ComputeState(const Object& o, int epoch, int num_epochs);

/// Point on the closed route polyline at arclength s (wrapped), with the heading of its segment.
void RouteAt(const std::vector<Eigen::Vector2d>& route, double s, Eigen::Vector2d* p, double* yaw);
double RouteLength(const std::vector<Eigen::Vector2d>& route);

/// The town preset (town.cpp): fills a World whose params, num_epochs are set.
void GenerateTown(World& w, uint64_t seed);
/// Ground class of the town preset at map (x, y) from World::streets and World::paved.
uint16_t TownGroundClass(const World& w, double x, double y);

/// Samples the surface of one primitive at `spacing_m` (map frame).
void SamplePrimSurface(const WorldPrim& p, double spacing_m, std::vector<Eigen::Vector3d>& out);

/// Appends a new object (id = its 1-based index; present, static, at the identity in each of
/// the world's epochs) and returns it: the generators' common start of every object.
inline Object& NewObject(World& w, ObjectKind kind, uint16_t semantic_class) {
  Object o;
  o.id = static_cast<uint32_t>(w.objects.size() + 1);
  o.kind = kind;
  o.semantic_class = semantic_class;
  o.exists.assign(w.num_epochs, 1);
  o.T_map_object.assign(w.num_epochs, Isometry3d::Identity());
  o.state.assign(w.num_epochs, State::kStatic);
  w.objects.push_back(std::move(o));
  return w.objects.back();
}

}  // namespace mapkeep::sim::internal
