// The town preset (issue 21's independent world family) and the non-uniform sensor models:
// determinism, layout, no impossible overlaps, the lead car, persistence truth per object type,
// beam tables, route overlap between epochs.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>

#include "core/common/semantic.h"
#include "core/sim/sim_internal.h"
#include "core/sim/simulator.h"

namespace mapkeep::sim {
namespace {

namespace sem = semantic;

World Town(uint64_t seed, int epochs = 4) {
  WorldParams wp;
  wp.preset = SitePreset::kTown;
  wp.seed = seed;
  wp.num_epochs = epochs;
  auto w = GenerateWorld(wp);
  EXPECT_TRUE(w.ok()) << w.status().ToString();
  return std::move(w).value();
}

// A fast session: few beams, coarse azimuth (the trajectory is what most tests need).
SimSession Session(const World& w, int epoch, int scans = 31, double spacing = 4.0,
                   LidarParams lp = {}) {
  SessionParams sp;
  sp.epoch = epoch;
  sp.seed = 100 + epoch;
  sp.num_scans = scans;
  sp.scan_spacing_m = spacing;
  lp.azimuth_resolution_deg = std::max(lp.azimuth_resolution_deg, 2.0);
  auto s = SimulateSession(w, sp, lp);
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  return std::move(s).value();
}

// Footprint corners (map xy) of an object in an epoch: the parts' extent in the object frame.
std::array<Eigen::Vector2d, 4> Footprint(const Object& o, int epoch, double shrink = 0.0) {
  Eigen::Vector2d lo(1e18, 1e18), hi(-1e18, -1e18);
  for (const Part& p : o.parts) {
    const double c = std::abs(std::cos(p.yaw_rad)), s = std::abs(std::sin(p.yaw_rad));
    const Eigen::Vector2d h(c * p.half_size_m.x() + s * p.half_size_m.y(),
                            s * p.half_size_m.x() + c * p.half_size_m.y());
    lo = lo.cwiseMin(p.center_m.head<2>() - h);
    hi = hi.cwiseMax(p.center_m.head<2>() + h);
  }
  lo += Eigen::Vector2d::Constant(shrink);
  hi -= Eigen::Vector2d::Constant(shrink);
  const Isometry3d& T = o.T_map_object[epoch];
  std::array<Eigen::Vector2d, 4> out;
  const Eigen::Vector2d loc[4] = {{lo.x(), lo.y()}, {hi.x(), lo.y()}, {hi.x(), hi.y()}, {lo.x(), hi.y()}};
  for (int k = 0; k < 4; ++k) out[k] = (T * Eigen::Vector3d(loc[k].x(), loc[k].y(), 0.0)).head<2>();
  return out;
}

// Separating-axis overlap of two convex quadrilaterals.
bool Overlaps(const std::array<Eigen::Vector2d, 4>& a, const std::array<Eigen::Vector2d, 4>& b) {
  for (const auto* poly : {&a, &b})
    for (int k = 0; k < 4; ++k) {
      const Eigen::Vector2d e = (*poly)[(k + 1) % 4] - (*poly)[k];
      const Eigen::Vector2d n(-e.y(), e.x());
      double a0 = 1e18, a1 = -1e18, b0 = 1e18, b1 = -1e18;
      for (const auto& p : a) a0 = std::min(a0, n.dot(p)), a1 = std::max(a1, n.dot(p));
      for (const auto& p : b) b0 = std::min(b0, n.dot(p)), b1 = std::max(b1, n.dot(p));
      if (a1 < b0 || b1 < a0) return false;
    }
  return true;
}

TEST(Town, GenerationIsDeterministicAndSeedsDiffer) {
  const World a = Town(3), b = Town(3), c = Town(4);
  ASSERT_EQ(a.objects.size(), b.objects.size());
  ASSERT_EQ(a.ground.height_m, b.ground.height_m);
  for (size_t i = 0; i < a.objects.size(); ++i) {
    const Object &x = a.objects[i], &y = b.objects[i];
    ASSERT_EQ(x.kind, y.kind);
    ASSERT_EQ(x.parts.size(), y.parts.size());
    ASSERT_EQ(x.exists, y.exists);
    for (int e = 0; e < a.num_epochs; ++e)
      ASSERT_TRUE(x.T_map_object[e].matrix() == y.T_map_object[e].matrix()) << i;
  }
  EXPECT_EQ(a.epoch_route_start_m, b.epoch_route_start_m);
  EXPECT_NE(a.route_xy_m.front(), c.route_xy_m.front());
  EXPECT_EQ(ParseSitePreset("town").value(), SitePreset::kTown);
  EXPECT_STREQ(SitePresetName(SitePreset::kTown), "town");
}

TEST(Town, IrregularStreetNetwork) {
  for (uint64_t seed : {1u, 2u, 3u, 4u, 6u, 7u, 8u}) {
    const World w = Town(seed);
    ASSERT_GE(w.route_xy_m.size(), 15u) << "loop corners + a curved side";
    // Streets of several widths and directions.
    std::set<int> widths, headings;
    for (const Street& s : w.streets) {
      widths.insert(static_cast<int>(std::lround(s.lanes_half_width_m * 10)));
      const Eigen::Vector2d d = s.b_m - s.a_m;
      headings.insert(static_cast<int>(std::lround(std::fmod(std::atan2(d.y(), d.x()) + 2 * M_PI, M_PI) * 12 / M_PI)));
    }
    EXPECT_GE(widths.size(), 4u);
    EXPECT_GE(headings.size(), 6u) << "not a grid";
    // A curved road: at least 8 consecutive route pieces turning by a few degrees each.
    int run = 0, best = 0;
    const size_t n = w.route_xy_m.size();
    for (size_t k = 0; k < n; ++k) {
      const Eigen::Vector2d d0 = w.route_xy_m[(k + 1) % n] - w.route_xy_m[k];
      const Eigen::Vector2d d1 = w.route_xy_m[(k + 2) % n] - w.route_xy_m[(k + 1) % n];
      const double turn = std::abs(std::atan2(d0.x() * d1.y() - d0.y() * d1.x(), d0.dot(d1)));
      run = turn > 0.01 && turn < 0.3 ? run + 1 : 0;
      best = std::max(best, run);
    }
    EXPECT_GE(best, 8);
    // A cul-de-sac: a turning circle whose centre is road, its rim sidewalk.
    int discs = 0, lots = 0;
    for (const PavedArea& a : w.paved) {
      if (a.disc) {
        ++discs;
        EXPECT_EQ(w.GroundClass(a.center_m.x(), a.center_m.y()), sem::kRoad);
        int rim = 0;  // the ring around it is sidewalk except where the spur comes in
        for (int k = 0; k < 8; ++k) {
          const double ang = k * M_PI / 4, r = a.half_m.x() + 1.0;
          rim += w.GroundClass(a.center_m.x() + r * std::cos(ang), a.center_m.y() + r * std::sin(ang)) == sem::kSidewalk;
        }
        EXPECT_GE(rim, 6) << "seed " << seed;
      } else {
        ++lots;
        EXPECT_EQ(w.GroundClass(a.center_m.x(), a.center_m.y()), sem::kParking);
      }
    }
    EXPECT_EQ(discs, 1);
    EXPECT_GE(lots, 1) << "seed " << seed;
  }
}

TEST(Town, ObjectsDoNotOverlapOrSitOnTheStreet) {
  const std::set<ObjectKind> solid = {ObjectKind::kBuilding, ObjectKind::kParkedCar, ObjectKind::kTrailer,
                                      ObjectKind::kContainer, ObjectKind::kStandingPerson};
  for (uint64_t seed : {1u, 3u, 9u}) {
    const World w = Town(seed);
    for (int e = 0; e < w.num_epochs; ++e) {
      std::vector<const Object*> live;
      for (const Object& o : w.objects)
        if (o.ExistsIn(e) && solid.count(o.kind)) live.push_back(&o);
      int overlaps = 0;
      for (size_t i = 0; i < live.size(); ++i)
        for (size_t j = i + 1; j < live.size(); ++j)
          if (Overlaps(Footprint(*live[i], e, 0.05), Footprint(*live[j], e, 0.05))) {
            ++overlaps;
            ADD_FAILURE() << "seed " << seed << " epoch " << e << ": " << ObjectKindName(live[i]->kind)
                          << " " << live[i]->id << " overlaps " << ObjectKindName(live[j]->kind) << " "
                          << live[j]->id;
            if (overlaps > 5) return;
          }
      for (const Object* o : live) {
        const Eigen::Vector3d t = o->T_map_object[e].translation();
        const uint16_t g = w.GroundClass(t.x(), t.y());
        if (o->kind == ObjectKind::kBuilding) {
          for (const auto& q : Footprint(*o, e, 0.05)) {
            const uint16_t gc = w.GroundClass(q.x(), q.y());
            EXPECT_TRUE(gc == sem::kTerrain) << "building " << o->id << " corner on " << sem::ClassName(gc);
          }
        } else if (o->kind == ObjectKind::kParkedCar || o->kind == ObjectKind::kTrailer) {
          EXPECT_EQ(g, sem::kParking) << ObjectKindName(o->kind) << " " << o->id << " seed " << seed;
        }
      }
    }
  }
}

TEST(Town, PersistenceTruthOfEachObjectType) {
  const World w = Town(3);
  std::map<ObjectKind, int> seen;
  int reparked = 0, long_parked = 0;
  for (const Object& o : w.objects) {
    ++seen[o.kind];
    switch (o.kind) {
      case ObjectKind::kContainer:
      case ObjectKind::kTrailer:
        for (int e = 0; e < w.num_epochs; ++e) {
          EXPECT_TRUE(o.ExistsIn(e));
          EXPECT_EQ(o.state[e], State::kStatic) << ObjectKindName(o.kind) << " " << o.id;
        }
        EXPECT_TRUE(sem::IsMovableClass(o.semantic_class)) << "static by persistence, not by class";
        break;
      case ObjectKind::kLeadCar:
        EXPECT_TRUE(o.moving());
        for (int e = 0; e < w.num_epochs; ++e)
          if (o.ExistsIn(e)) {
            EXPECT_EQ(o.state[e], State::kDynamic);
          }
        break;
      case ObjectKind::kStandingPerson: {
        EXPECT_FALSE(o.moving());
        int present = 0;
        for (int e = 0; e < w.num_epochs; ++e)
          if (o.ExistsIn(e)) {
            ++present;
            EXPECT_EQ(o.state[e], State::kQuasiStatic);
          }
        EXPECT_EQ(present, 1) << "present during one epoch, gone in the next";
        break;
      }
      case ObjectKind::kParkedCar: {
        bool all = true;
        double max_move = 0.0;
        for (int e = 0; e < w.num_epochs; ++e) {
          all = all && o.ExistsIn(e);
          max_move = std::max(max_move, (o.T_map_object[e].translation() -
                                         o.T_map_object[0].translation()).head<2>().norm());
        }
        if (all && max_move > 1e-3) {
          ++reparked;
          EXPECT_LT(max_move, 1.0) << "re-parked by less than 1 m";
          for (int e = 0; e < w.num_epochs; ++e) EXPECT_EQ(o.state[e], State::kQuasiStatic);
        } else if (all) {
          ++long_parked;
          for (int e = 0; e < w.num_epochs; ++e) EXPECT_EQ(o.state[e], State::kStatic);
        } else {
          for (int e = 0; e < w.num_epochs; ++e)
            if (o.ExistsIn(e)) {
              EXPECT_EQ(o.state[e], State::kQuasiStatic);
            }
        }
        // Several parts: body, cabin or cargo, wheels.
        EXPECT_GE(o.parts.size(), 6u);
        break;
      }
      default: break;
    }
  }
  EXPECT_GE(seen[ObjectKind::kContainer], 1);
  EXPECT_GE(seen[ObjectKind::kTrailer], 1);
  EXPECT_EQ(seen[ObjectKind::kLeadCar], w.num_epochs);
  EXPECT_GE(seen[ObjectKind::kStandingPerson], w.num_epochs * 3);
  EXPECT_GE(seen[ObjectKind::kBoards], 2);
  EXPECT_GE(reparked, 5);
  EXPECT_GE(long_parked, 2);
  // Structural changes at every epoch after the first.
  for (int e = 1; e < w.num_epochs; ++e) {
    std::set<std::string> what;
    for (const EpochChange& c : w.changes)
      if (c.epoch == e) what.insert(c.what);
    EXPECT_TRUE(what.count("demolished")) << e;
    EXPECT_TRUE(what.count("boards")) << e;
  }
}

TEST(Town, LeadCarStaysAheadOfTheSensor) {
  const World w = Town(6);
  for (int e : {0, 2}) {
    const SimSession s = Session(w, e, 31, 4.0);
    const Object* lead = nullptr;
    for (const Object& o : w.objects)
      if (o.kind == ObjectKind::kLeadCar && o.ExistsIn(e)) lead = &o;
    ASSERT_NE(lead, nullptr);
    size_t lead_points = 0;
    for (size_t i = 0; i < s.scans.size(); ++i) {
      const Isometry3d T = s.T_map_session * s.T_session_scan_true[i];
      const Eigen::Vector2d pos = T.translation().head<2>();
      const Eigen::Vector2d heading = T.linear().col(0).head<2>().normalized();
      const Eigen::Vector2d car = w.ObjectPose(*lead, e, s.times_s[i]).translation().head<2>();
      const double ahead = (car - pos).dot(heading);
      // Along the route (corners and the curve shorten the straight-line gap a little).
      EXPECT_GT((car - pos).norm(), 8.0) << "scan " << i;
      EXPECT_LT((car - pos).norm(), 18.5) << "scan " << i;
      EXPECT_GT(ahead, 0.0) << "scan " << i << ": the lead car is ahead (corners turn it aside)";
      // Along the route it keeps its gap exactly: it starts 11-18 m ahead at the robot's speed.
      const double gap = lead->route_start_m[e] + lead->speed_mps * s.times_s[i] -
                         (w.epoch_route_start_m[e] + i * 4.0);
      EXPECT_GE(gap, 11.0);
      EXPECT_LE(gap, 18.0);
      size_t hits = 0;
      for (size_t k = 0; k < s.scans[i].size(); ++k)
        if (s.scans[i].instance[k] == lead->id) {
          ++hits;
          EXPECT_EQ(s.states[i][k], static_cast<uint8_t>(State::kDynamic));
        }
      lead_points += hits >= 3;
    }
    EXPECT_GE(lead_points, s.scans.size() * 9 / 10) << "the lead car is in view the whole session";
  }
}

TEST(Town, RoutesOfConsecutiveEpochsOverlapInPart) {
  for (uint64_t seed : {7u, 10u}) {
    const World w = Town(seed);
    ASSERT_EQ(w.epoch_route_start_m.size(), 4u);
    std::vector<std::vector<Eigen::Vector3d>> pos;
    LidarParams lp;
    lp.beams = 16;
    for (int e = 0; e < 4; ++e) pos.push_back(Session(w, e, 31, 4.0, lp).SensorPositionsMap());
    for (int e = 1; e < 4; ++e) {
      size_t near = 0;
      for (const auto& p : pos[e]) {
        double best = 1e18;
        for (const auto& q : pos[e - 1]) best = std::min(best, (p - q).head<2>().norm());
        near += best < 2.5;
      }
      const double share = static_cast<double>(near) / pos[e].size();
      EXPECT_GE(share, 0.27) << "seed " << seed << " epoch " << e;
      EXPECT_LE(share, 0.64) << "seed " << seed << " epoch " << e;
    }
  }
}

TEST(SensorModels, NonUniformBeamTablesGiveTheirElevations) {
  // The default stays the even spread (-25 .. +15 deg over 32 beams).
  const std::vector<double> def = LidarParams{}.BeamElevationsRad();
  ASSERT_EQ(def.size(), 32u);
  EXPECT_NEAR(def.front() * 180 / M_PI, -25.0, 1e-12);
  EXPECT_NEAR(def[1] * 180 / M_PI, -25.0 + 40.0 / 31, 1e-12);
  for (const char* name : {"vlp16", "vlp32c", "hdl64e", "os128", "uniform64"}) {
    auto lp = LidarPreset(name);
    ASSERT_TRUE(lp.ok()) << name;
    EXPECT_EQ(static_cast<int>(lp->BeamElevationsRad().size()), lp->beams);
  }
  EXPECT_FALSE(LidarPreset("hdl32").ok());
  const LidarParams vlp = LidarPreset("vlp32c").value();
  EXPECT_DOUBLE_EQ(vlp.FovUpDeg(), 15.0);
  EXPECT_DOUBLE_EQ(vlp.FovDownDeg(), -25.0);
  int near_horizon = 0;
  for (double e : vlp.elevation_deg) near_horizon += std::abs(e) <= 2.0;
  EXPECT_GE(near_horizon, 12) << "denser near the horizon";
  // Every return of a simulated scan lies on one of the table's beams (range noise is along
  // the ray and does not change elevation), and most beams return something.
  const World w = Town(2, 2);
  for (const char* name : {"vlp32c", "hdl64e"}) {
    LidarParams lp = LidarPreset(name).value();
    const SimSession s = Session(w, 0, 2, 4.0, lp);
    const std::vector<double> el = lp.BeamElevationsRad();
    std::set<int> beams_hit;
    for (const auto& p : s.scans[0].points) {
      const double e = std::atan2(p.z(), std::hypot(p.x(), p.y()));
      int best = -1;
      double bd = 1e9;
      for (size_t b = 0; b < el.size(); ++b)
        if (std::abs(el[b] - e) < bd) bd = std::abs(el[b] - e), best = static_cast<int>(b);
      ASSERT_LT(bd, 2e-4) << name << ": elevation " << e * 180 / M_PI << " deg is on no beam";
      beams_hit.insert(best);
    }
    EXPECT_GE(beams_hit.size(), el.size() * 3 / 4) << name;
  }
  // A table of the wrong length is refused with a clear message.
  LidarParams bad = LidarPreset("vlp32c").value();
  bad.beams = 16;
  SessionParams sp;
  auto r = SimulateSession(w, sp, bad);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("32 entries for 16 beams"), std::string::npos);
}

TEST(Town, LabelNoiseAndWholeObjectConfusion) {
  const World w = Town(5, 1);
  SessionParams sp;
  sp.num_scans = 3;
  sp.scan_spacing_m = 4.0;
  sp.label_noise = 0.05;
  sp.object_confusion = 0.3;
  LidarParams lp;
  lp.azimuth_resolution_deg = 1.0;
  auto s = SimulateSession(w, sp, lp);
  ASSERT_TRUE(s.ok());
  size_t wrong = 0, total = 0;
  std::map<uint32_t, std::pair<size_t, size_t>> per_object;  // wrong, total
  for (size_t i = 0; i < s->scans.size(); ++i)
    for (size_t k = 0; k < s->scans[i].size(); ++k) {
      const bool bad = s->scans[i].label[k] != s->true_labels[i][k];
      wrong += bad;
      ++total;
      auto& po = per_object[s->scans[i].instance[k]];
      po.first += bad;
      ++po.second;
    }
  EXPECT_GT(static_cast<double>(wrong) / total, 0.045);
  int confused = 0;
  for (const auto& [id, c] : per_object)
    if (id != 0 && c.second >= 50 && c.first >= 0.95 * c.second) ++confused;
  EXPECT_GE(confused, 2) << "whole objects with a wrong class";
}

}  // namespace
}  // namespace mapkeep::sim
