// core/sim: determinism, ground-truth consistency, label noise, changed surfaces, observability,
// and the written session directory.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"
#include "tests/common/test_support.h"
#include "core/io/session.h"

namespace mapkeep::sim {
namespace {

namespace sem = semantic;

World MakeWorld(uint64_t seed = 7, int epochs = 3) {
  WorldParams wp;
  wp.seed = seed;
  wp.num_epochs = epochs;
  auto w = GenerateWorld(wp);
  EXPECT_TRUE(w.ok()) << w.status().ToString();
  return std::move(w).value();
}

SimSession MakeSession(const World& w, int epoch, SessionParams sp = {}, LidarParams lp = {}) {
  sp.epoch = epoch;
  if (sp.num_scans == SessionParams{}.num_scans) sp.num_scans = 12;
  lp.azimuth_resolution_deg = std::max(lp.azimuth_resolution_deg, 0.5);
  auto s = SimulateSession(w, sp, lp);
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  return std::move(s).value();
}

// True when p lies on the boundary of one of the object's parts (pose of `epoch`).
bool OnObjectSurface(const Object& o, const Isometry3d& T, const Eigen::Vector3d& p, double tol) {
  std::vector<internal::WorldPrim> prims;
  internal::AppendPrims(o, T, prims);
  bool in_expanded = false;
  for (const auto& pr : prims) {
    internal::WorldPrim grown = pr;
    grown.half += Eigen::Vector3d::Constant(tol);
    if (internal::InsidePrim(grown, p, 0.0)) in_expanded = true;
  }
  if (!in_expanded) return false;
  for (const auto& pr : prims)
    if (internal::InsidePrim(pr, p, tol)) return false;  // deep inside a part: not on a face
  return true;
}

bool SameScans(const SimSession& a, const SimSession& b) {
  if (a.scans.size() != b.scans.size()) return false;
  for (size_t i = 0; i < a.scans.size(); ++i) {
    const auto& x = a.scans[i];
    const auto& y = b.scans[i];
    if (x.size() != y.size()) return false;
    if (std::memcmp(x.points.data(), y.points.data(), x.size() * sizeof(Eigen::Vector3f)) != 0)
      return false;
    if (x.label != y.label || x.instance != y.instance || x.intensity != y.intensity ||
        x.confidence != y.confidence || a.states[i] != b.states[i])
      return false;
  }
  return true;
}

TEST(SimWorld, RejectsBadParams) {
  WorldParams wp;
  wp.num_epochs = 0;
  auto w = GenerateWorld(wp);
  ASSERT_FALSE(w.ok());
  EXPECT_NE(w.status().message().find("num_epochs"), std::string::npos);
  const World ok = MakeWorld();
  SessionParams sp;
  sp.epoch = 5;
  auto s = SimulateSession(ok, sp);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("epoch"), std::string::npos);
  LidarParams lp;
  lp.beams = 33;
  s = SimulateSession(ok, {}, lp);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("beams"), std::string::npos);
  EXPECT_FALSE(ParseSitePreset("city").ok());
}

TEST(SimWorld, HasEveryKindOfObjectAndChange) {
  const World w = MakeWorld();
  std::map<ObjectKind, int> kinds;
  int static_cars = 0, quasi_cars = 0, dynamic = 0;
  for (const Object& o : w.objects) {
    ++kinds[o.kind];
    if (o.kind == ObjectKind::kParkedCar) {
      if (o.state[0] == State::kStatic) ++static_cars;
      else ++quasi_cars;
    }
    dynamic += o.moving();
  }
  for (ObjectKind k : {ObjectKind::kBuilding, ObjectKind::kTree, ObjectKind::kPole,
                       ObjectKind::kSign, ObjectKind::kParkedCar, ObjectKind::kPedestrian,
                       ObjectKind::kMovingCar, ObjectKind::kBoards, ObjectKind::kContainer,
                       ObjectKind::kExtension})
    EXPECT_GT(kinds[k], 0) << ObjectKindName(k);
  EXPECT_GT(static_cars, 0);
  EXPECT_GT(quasi_cars, 0);
  EXPECT_GT(dynamic, 0);
  std::set<std::string> what;
  for (const auto& c : w.changes) what.insert(c.what);
  for (const char* c : {"demolished", "extended", "boards", "new structure"})
    EXPECT_TRUE(what.count(c)) << c;
}

TEST(SimDeterminism, SameSeedSameBytesDifferentSeedDifferent) {
  const World w1 = MakeWorld(11), w2 = MakeWorld(11), w3 = MakeWorld(12);
  EXPECT_EQ(ObjectsJson(w1), ObjectsJson(w2));
  EXPECT_NE(ObjectsJson(w1), ObjectsJson(w3));
  SessionParams sp;
  sp.num_scans = 6;
  sp.num_threads = 1;
  const SimSession a = MakeSession(w1, 1, sp);
  sp.num_threads = 2;  // thread count must not matter
  const SimSession b = MakeSession(w2, 1, sp);
  EXPECT_TRUE(SameScans(a, b));
  EXPECT_TRUE(a.T_map_session.isApprox(b.T_map_session, 0.0));
  sp.seed = 2;  // other sensor seed on the same world: other noise
  const SimSession c = MakeSession(w1, 1, sp);
  EXPECT_FALSE(SameScans(a, c));
  const SimSession d = MakeSession(w3, 1, {});
  EXPECT_FALSE(SameScans(a, d));
}

TEST(SimDeterminism, SurfacesIndependentOfThreadCount) {
  const World w = MakeWorld(5);
  const SimSession s = MakeSession(w, 1, {});
  SurfaceParams sp;
  sp.spacing_m = 0.5;
  sp.num_threads = 1;
  const SurfaceSamples a = StaticSurface(w, 1, sp, {&s});
  const SurfaceChange ca = ChangedSurface(w, 0, 1, sp);
  sp.num_threads = 2;
  const SurfaceSamples b = StaticSurface(w, 1, sp, {&s});
  const SurfaceChange cb = ChangedSurface(w, 0, 1, sp);
  ASSERT_EQ(a.cloud.size(), b.cloud.size());
  EXPECT_EQ(0, std::memcmp(a.cloud.points.data(), b.cloud.points.data(),
                           a.cloud.size() * sizeof(Eigen::Vector3f)));
  EXPECT_EQ(a.cloud.label, b.cloud.label);
  EXPECT_EQ(a.observable, b.observable);
  EXPECT_EQ(ca.removed.size(), cb.removed.size());
  EXPECT_EQ(ca.added.size(), cb.added.size());
}

TEST(SimGroundTruth, StaticSurfaceLiesOnStaticObjectsOrGround) {
  const World w = MakeWorld();
  SurfaceParams sp;
  sp.spacing_m = 0.3;
  for (int e = 0; e < w.num_epochs; ++e) {
    const SurfaceSamples ss = StaticSurface(w, e, sp);
    ASSERT_GT(ss.cloud.size(), 10000u);
    size_t on = 0, ground = 0;
    for (size_t i = 0; i < ss.cloud.size(); ++i) {
      const Eigen::Vector3d p = ss.cloud.points[i].cast<double>();
      const uint32_t id = ss.cloud.instance[i];
      if (id == 0) {
        ++ground;
        EXPECT_NEAR(p.z(), w.GroundHeight(p.x(), p.y()), 1e-3);
        EXPECT_TRUE(sem::IsGroundClass(ss.cloud.label[i]));
        continue;
      }
      const Object* o = w.FindObject(id);
      ASSERT_NE(o, nullptr);
      ASSERT_TRUE(o->ExistsIn(e));
      ASSERT_EQ(o->state[e], State::kStatic) << o->id << " " << ObjectKindName(o->kind);
      ASSERT_FALSE(o->moving());
      on += OnObjectSurface(*o, o->T_map_object[e], p, 1e-3);
    }
    EXPECT_EQ(on, ss.cloud.size() - ground);
    EXPECT_GT(ground, 1000u);
  }
}

TEST(SimGroundTruth, StatesFollowPersistenceRules) {
  const World w = MakeWorld();
  // Objects: static <=> present unmoved in every epoch (for movable classes); moving => dynamic.
  for (const Object& o : w.objects) {
    for (int e = 0; e < w.num_epochs; ++e) {
      if (!o.ExistsIn(e)) continue;
      if (o.moving()) {
        EXPECT_EQ(o.state[e], State::kDynamic);
      } else if (sem::IsMovableClass(o.semantic_class)) {
        bool always = true;
        for (int k = 0; k < w.num_epochs; ++k)
          always &= o.ExistsIn(k) && o.T_map_object[k].isApprox(o.T_map_object[0], 1e-9);
        EXPECT_EQ(o.state[e], always ? State::kStatic : State::kQuasiStatic) << o.note;
      } else {
        EXPECT_EQ(o.state[e], State::kStatic);
      }
    }
  }
  // Points: every point's state is its object's (ground: static), and all three states occur.
  SessionParams sp;
  sp.num_scans = 20;
  const SimSession s = MakeSession(w, 1, sp);
  size_t count[3] = {0, 0, 0};
  size_t static_cars = 0;
  for (size_t i = 0; i < s.scans.size(); ++i)
    for (size_t k = 0; k < s.scans[i].size(); ++k) {
      const uint32_t id = s.scans[i].instance[k];
      const uint8_t st = s.states[i][k];
      ASSERT_LT(st, 3);
      ++count[st];
      if (id == 0) {
        EXPECT_EQ(st, 0);
        continue;
      }
      const Object* o = w.FindObject(id);
      ASSERT_NE(o, nullptr);
      ASSERT_TRUE(o->ExistsIn(1));
      EXPECT_EQ(st, static_cast<uint8_t>(o->state[1]));
      if (st == 0 && o->kind == ObjectKind::kParkedCar) ++static_cars;
    }
  EXPECT_GT(count[0], 1000u);
  EXPECT_GT(count[1], 100u);
  EXPECT_GT(count[2], 10u);
  EXPECT_GT(static_cars, 10u) << "a car present unmoved in every epoch is static";
}

TEST(SimGroundTruth, TrueTransformMapsPointsOntoTheWorld) {
  const World w = MakeWorld();
  LidarParams lp;
  lp.range_noise_sigma_m = 0.0;
  SessionParams sp;
  sp.drift_translation_per_m = 0.01;  // drift affects only the written poses
  sp.drift_yaw_deg_per_m = 0.05;
  const SimSession s = MakeSession(w, 2, sp, lp);
  size_t checked = 0, on = 0, off_identity = 0;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    const Isometry3d T = s.T_map_session * s.T_session_scan_true[i];
    for (size_t k = 0; k < s.scans[i].size(); k += 7) {
      const Eigen::Vector3d ps = s.scans[i].points[k].cast<double>();
      const uint32_t id = s.scans[i].instance[k];
      const Object* o = id ? w.FindObject(id) : nullptr;
      if (o && o->moving()) continue;
      const Eigen::Vector3d p = T * ps;
      const Eigen::Vector3d q = s.T_session_scan_true[i] * ps;  // wrong frame, for contrast
      ++checked;
      if (!o) {
        on += std::abs(p.z() - w.GroundHeight(p.x(), p.y())) < 2e-3;
        off_identity += std::abs(q.z() - w.GroundHeight(q.x(), q.y())) > 0.05;
      } else {
        on += OnObjectSurface(*o, o->T_map_object[2], p, 2e-3);
      }
    }
  }
  ASSERT_GT(checked, 1000u);
  EXPECT_GE(on, checked * 999 / 1000);
  EXPECT_GT(off_identity, 0u);
  // The written (drifted) poses differ from the truth, the first one excepted.
  EXPECT_TRUE(s.T_session_scan[0].isApprox(s.T_session_scan_true[0], 1e-12));
  EXPECT_GT(TranslationError(s.T_session_scan.back(), s.T_session_scan_true.back()), 1e-3);
  // With range noise: points within a few sigma of the ground along the ray.
  lp.range_noise_sigma_m = 0.02;
  const SimSession n = MakeSession(w, 2, {}, lp);
  double sum = 0.0;
  size_t cnt = 0;
  for (size_t i = 0; i < n.scans.size(); ++i) {
    const Isometry3d T = n.T_map_session * n.T_session_scan_true[i];
    for (size_t k = 0; k < n.scans[i].size(); k += 5) {
      if (n.scans[i].instance[k] != 0) continue;
      const Eigen::Vector3d p = T * n.scans[i].points[k].cast<double>();
      const double dz = std::abs(p.z() - w.GroundHeight(p.x(), p.y()));
      EXPECT_LT(dz, 0.12);
      sum += dz;
      ++cnt;
    }
  }
  ASSERT_GT(cnt, 100u);
  EXPECT_LT(sum / cnt, 0.02);
}

TEST(SimLabels, NoiseAtRequestedRate) {
  const World w = MakeWorld();
  SessionParams sp;
  sp.label_noise = 0.1;
  sp.object_confusion = 0.0;
  const SimSession s = MakeSession(w, 0, sp);
  size_t wrong = 0, total = 0;
  for (size_t i = 0; i < s.scans.size(); ++i)
    for (size_t k = 0; k < s.scans[i].size(); ++k) {
      wrong += s.scans[i].label[k] != s.true_labels[i][k];
      ++total;
      EXPECT_GE(s.scans[i].confidence[k], 0.0f);
      EXPECT_LE(s.scans[i].confidence[k], 1.0f);
    }
  EXPECT_NEAR(static_cast<double>(wrong) / total, 0.1, 0.01);

  sp.label_noise = 0.0;
  sp.object_confusion = 0.5;
  const SimSession c = MakeSession(w, 0, sp);
  std::map<uint32_t, std::pair<size_t, size_t>> per_obj;  // wrong, total
  for (size_t i = 0; i < c.scans.size(); ++i)
    for (size_t k = 0; k < c.scans[i].size(); ++k) {
      const uint32_t id = c.scans[i].instance[k];
      if (id == 0) {
        EXPECT_EQ(c.scans[i].label[k], c.true_labels[i][k]);
        continue;
      }
      auto& e = per_obj[id];
      e.first += c.scans[i].label[k] != c.true_labels[i][k];
      ++e.second;
    }
  size_t confused = 0;
  for (const auto& [id, e] : per_obj) {
    EXPECT_TRUE(e.first == 0 || e.first == e.second) << "object " << id << " partly confused";
    confused += e.first == e.second;
  }
  ASSERT_GT(per_obj.size(), 40u);
  const double share = static_cast<double>(confused) / per_obj.size();
  EXPECT_GT(share, 0.3);
  EXPECT_LT(share, 0.7);
}

TEST(SimGroundTruth, ChangedSurfacesMatchChangedObjects) {
  const World w = MakeWorld();
  SurfaceParams sp;
  sp.spacing_m = 0.25;
  for (int e = 1; e < w.num_epochs; ++e) {
    const SurfaceChange ch = ChangedSurface(w, e - 1, e, sp);
    ASSERT_GT(ch.removed.size() + ch.added.size(), 100u);
    // Footprints (xy boxes, with a margin) of the objects changed at epoch e, and of the
    // buildings they extend.
    std::vector<Eigen::AlignedBox2d> boxes;
    std::set<uint32_t> changed;
    for (const auto& c : w.changes) {
      if (c.epoch != e) continue;
      changed.insert(c.object_id);
      const Object* o = w.FindObject(c.object_id);
      ASSERT_NE(o, nullptr);
      std::vector<internal::WorldPrim> prims;
      internal::AppendPrims(*o, o->T_map_object[e], prims);
      for (const auto& p : prims)
        boxes.emplace_back(p.aabb_min.head<2>() - Eigen::Vector2d::Constant(1.0),
                           p.aabb_max.head<2>() + Eigen::Vector2d::Constant(1.0));
    }
    auto near_change = [&](const Eigen::Vector3f& p) {
      for (const auto& b : boxes)
        if (b.contains(p.head<2>().cast<double>())) return true;
      return false;
    };
    size_t bad = 0;
    for (const auto& p : ch.removed.points) bad += !near_change(p);
    for (const auto& p : ch.added.points) bad += !near_change(p);
    EXPECT_EQ(bad, 0u) << "epoch " << e;
    // Every changed object contributes samples.
    std::set<uint32_t> seen;
    for (uint32_t id : ch.removed.instance) seen.insert(id);
    for (uint32_t id : ch.added.instance) seen.insert(id);
    for (uint32_t id : changed) EXPECT_TRUE(seen.count(id)) << "object " << id << " epoch " << e;
  }
}

TEST(SimGroundTruth, RoofNeverInLineOfSightIsUnobservable) {
  const World w = MakeWorld();
  const SimSession s = MakeSession(w, 0);
  SurfaceParams sp;
  sp.spacing_m = 0.25;
  const SurfaceSamples ss = StaticSurface(w, 0, sp, {&s});
  size_t roof = 0, roof_obs = 0, facade = 0, facade_obs = 0;
  for (size_t i = 0; i < ss.cloud.size(); ++i) {
    const uint32_t id = ss.cloud.instance[i];
    const Object* o = id ? w.FindObject(id) : nullptr;
    if (!o || o->kind != ObjectKind::kBuilding) continue;
    const Eigen::Vector3d p = ss.cloud.points[i].cast<double>();
    std::vector<internal::WorldPrim> prims;
    internal::AppendPrims(*o, o->T_map_object[0], prims);
    for (const auto& pr : prims) {
      const double top = pr.center.z() + pr.half.z();
      if (top < 4.0 + o->T_map_object[0].translation().z()) continue;
      internal::WorldPrim shrunk = pr;
      shrunk.half.head<2>() -= Eigen::Vector2d::Constant(0.5);
      shrunk.half.z() += 0.1;
      if (std::abs(p.z() - top) < 1e-3 && internal::InsidePrim(shrunk, p, 0.0)) {
        ++roof;
        roof_obs += ss.observable[i];
      } else if (p.z() < top - 1.0 && p.z() > pr.center.z() - pr.half.z() + 1.0) {
        ++facade;
        facade_obs += ss.observable[i];
      }
    }
  }
  ASSERT_GT(roof, 100u);
  EXPECT_EQ(roof_obs, 0u);
  EXPECT_GT(facade_obs, facade / 20);
  // Without sessions nothing is observable.
  const SurfaceSamples none = StaticSurface(w, 0, sp);
  EXPECT_EQ(std::count(none.observable.begin(), none.observable.end(), 1), 0);
}

TEST(SimGroundTruth, ObservableSurfaceIsWhatTheScansSee) {
  // Nearly every scan point of a static surface is near an observable sample, and observable
  // samples are mostly near a scan point of a denser session.
  const World w = MakeWorld();
  SessionParams sp;
  sp.num_scans = 10;
  LidarParams lp;
  lp.range_noise_sigma_m = 0.0;
  lp.dropout = 0.0;
  const SimSession s = MakeSession(w, 0, sp, lp);
  SurfaceParams surf;
  surf.spacing_m = 0.2;
  const SurfaceSamples ss = StaticSurface(w, 0, surf, {&s});
  std::vector<Eigen::Vector3f> obs_pts;
  for (size_t i = 0; i < ss.cloud.size(); ++i)
    if (ss.observable[i]) obs_pts.push_back(ss.cloud.points[i]);
  ASSERT_GT(obs_pts.size(), 1000u);
  const KdTree3f tree(obs_pts);
  std::vector<uint8_t> states;
  const PointCloud map = SessionCloudMap(s, &states);
  std::vector<Eigen::Vector3f> static_pts;
  for (size_t i = 0; i < map.size(); i += 3)
    if (states[i] == 0) static_pts.push_back(map.points[i]);
  const auto d = NearestDistances(static_pts, tree, 1.0f);
  size_t near = 0;
  for (float v : d) near += v < 0.25f;
  EXPECT_GT(static_cast<double>(near) / d.size(), 0.97);
}

TEST(SimSessions, EpochsRevisitPartOfThePreviousAreaAndLeavePartUnseen) {
  const World w = MakeWorld();
  SessionParams sp;
  sp.num_scans = 20;
  LidarParams lp;
  lp.beams = 16;
  lp.azimuth_resolution_deg = 2.0;
  const SimSession a = MakeSession(w, 0, sp, lp), b = MakeSession(w, 1, sp, lp);
  const auto pa = a.SensorPositionsMap(), pb = b.SensorPositionsMap();
  auto nearest = [](const Eigen::Vector3d& p, const std::vector<Eigen::Vector3d>& set) {
    double d = 1e18;
    for (const auto& q : set) d = std::min(d, (p - q).norm());
    return d;
  };
  size_t revisited = 0, unseen = 0;
  for (const auto& p : pa) {
    const double d = nearest(p, pb);
    revisited += d <= sp.scan_spacing_m;  // on the same stretch of road
    unseen += d > 5.0;
  }
  EXPECT_GE(revisited, pa.size() / 3);
  EXPECT_GE(unseen, pa.size() / 4);
  // The session frame is offset from the map frame; the initial guess is near the truth.
  EXPECT_GT(TranslationError(a.T_map_session, b.T_map_session), 1.0);
  ASSERT_TRUE(a.initial_guess.has_value());
  EXPECT_LT(TranslationError(*a.initial_guess, a.T_map_session), 5.0);
  EXPECT_LT(RotationErrorDeg(*a.initial_guess, a.T_map_session), 15.0);
  // Reverse driving covers the same road in the other direction.
  sp.reverse = true;
  const SimSession r = MakeSession(w, 0, sp, lp);
  const auto pr = r.SensorPositionsMap();
  size_t on_route = 0;
  for (const auto& p : pr) {
    const Eigen::Vector2d q = p.head<2>() - w.params.origin_xy_m;
    const double ring = w.route_xy_m[0].x() - w.params.origin_xy_m.x();
    on_route += std::abs(std::max(std::abs(q.x()), std::abs(q.y())) - std::abs(ring)) < 1e-6;
  }
  EXPECT_EQ(on_route, pr.size());
}

TEST(SimSites, DifferentSiteIsFarAway) {
  WorldParams wp;
  const World a = MakeWorld(7);
  auto b = GenerateWorld(DifferentSiteParams(a.params));
  ASSERT_TRUE(b.ok());
  EXPECT_FALSE(a.extent_m.intersects(b->extent_m));
  EXPECT_GT((a.extent_m.center() - b->extent_m.center()).norm(), 10000.0);
  EXPECT_NE(ObjectsJson(a), ObjectsJson(*b));
}

TEST(SimWrite, SessionDirectoryWithGroundTruth) {
  const World w = MakeWorld();
  SessionParams sp;
  sp.num_scans = 5;
  const SimSession s = MakeSession(w, 1, sp);
  testing::TempDir tmp;
  const std::string dir = tmp.File("epoch_01");
  WriteParams wp;
  wp.surface.spacing_m = 0.5;
  WriteParams too_fine = wp;
  too_fine.surface.spacing_m = 0.001;
  const Status refused = WriteSimulatedSession(tmp.File("too_fine"), w, s, too_fine);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("spacing"), std::string::npos);
  ASSERT_TRUE(WriteSimulatedSession(dir, w, s, wp).ok());
  namespace fs = std::filesystem;
  for (const char* f : {"session.json", "poses.txt", "times.txt", "gt/T_map_session.txt",
                        "gt/poses_true.txt", "gt/objects.json", "gt/static_map.ply",
                        "gt/removed_surface.ply", "gt/added_surface.ply"})
    EXPECT_TRUE(fs::exists(fs::path(dir) / f)) << f;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%06zu", i);
    const size_t n = s.scans[i].size();
    EXPECT_EQ(fs::file_size(fs::path(dir) / "gt/states" / (std::string(name) + ".bin")), n);
    EXPECT_EQ(fs::file_size(fs::path(dir) / "gt/instances" / (std::string(name) + ".bin")), 4 * n);
    EXPECT_EQ(fs::file_size(fs::path(dir) / "scans" / (std::string(name) + ".bin")), 16 * n);
  }
  // T_map_session.txt holds the truth.
  std::ifstream f(fs::path(dir) / "gt/T_map_session.txt");
  double m[12];
  for (double& v : m) f >> v;
  auto T = FromRowMajor12(m, "T_map_session.txt");
  ASSERT_TRUE(T.ok());
  EXPECT_LT(TranslationError(*T, s.T_map_session), 1e-6);
  // static_map.ply declares the observable flag.
  std::string text(512, '\0');
  {
    std::FILE* fp = std::fopen((fs::path(dir) / "gt/static_map.ply").c_str(), "rb");
    ASSERT_NE(fp, nullptr);
    text.resize(std::fread(text.data(), 1, text.size(), fp));
    std::fclose(fp);
  }
  EXPECT_NE(text.find("property uchar observable"), std::string::npos);
  auto opened = io::OpenSession(dir);
  ASSERT_TRUE(opened.ok()) << opened.status().ToString();
  ASSERT_EQ(opened->num_scans(), s.scans.size());
  ASSERT_TRUE(opened->meta.initial_guess.has_value());
  EXPECT_LT(TranslationError(*opened->meta.initial_guess, *s.initial_guess), 1e-4);
  auto scan = io::LoadScan(*opened, 2);
  ASSERT_TRUE(scan.ok()) << scan.status().ToString();
  EXPECT_EQ(scan->size(), s.scans[2].size());
  EXPECT_EQ(scan->label, s.scans[2].label);
  EXPECT_LT(TranslationError(opened->T_session_scan[3], s.T_session_scan[3]), 1e-5);
  EXPECT_FALSE(scan->has_instance() && std::any_of(scan->instance.begin(), scan->instance.end(),
                                                   [](uint32_t v) { return v != 0; }))
      << "uploaded labels must not carry true instance ids";
}

}  // namespace
}  // namespace mapkeep::sim
