// heldout_bench (issue 21): mapkeep on the held-out worlds of the town family (core/sim/README.md:
// seeds 101-105 are for reporting only, never for tuning), with and without labels, beside the
// union / replace / set-difference / ray-carving baselines on the same input.
//
//   heldout_bench [--quick] [--preset town] [--seeds 101,102,103,104,105]
//                 [--sensors vlp32c,hdl64e] [--labels both|yes|no] [--scans N] [--spacing M]
//                 [--azimuth DEG] [--guess-sigma M,DEG]
//
// Per (seed, sensor, labels): 4 epochs months apart are simulated; epoch 0 is the prior (a session
// of scans, as a session directory would be), epochs 1-3 are processed chained by
// pipeline::RunProcess, each on the previous lifelong map with the persistence history, as
// mapkeepd does. Sessions come with a noisy initial guess (1 m / 3 deg), 5 % point label noise
// and 5 % whole-object class confusion; "no labels" runs the same sessions with the label and
// confidence fields removed. Every figure is a core/eval metric (docs/metrics.md).

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <set>
#include <optional>
#include <sstream>
#include <string>
#include <tuple>
#include <vector>

#include "core/common/allocator.h"
#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/common/transform.h"
#include "core/eval/metrics.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/bench/baselines.h"

namespace mapkeep {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

struct Options {
  sim::SitePreset preset = sim::SitePreset::kTown;
  std::vector<uint64_t> seeds = {101, 102, 103, 104, 105};
  std::vector<std::string> sensors = {"vlp32c", "hdl64e"};
  std::vector<bool> labels = {true, false};
  int scans = 31;
  double spacing_m = 4.0;
  double azimuth_deg = 0.4;
  double guess_sigma_m = 1.0, guess_sigma_deg = 3.0;  // noise of the initial guess (per axis)
};

// One simulated epoch and what the pipeline and the metrics need of it.
struct Epoch {
  sim::SimSession sim;
  pipeline::MapInput input;            // session frame, drifted poses, no instance ids
  PointCloud cloud_map;                // map frame, true poses (truth and baselines)
  std::vector<uint8_t> states;         // per point of cloud_map
  std::vector<uint32_t> instance;
  std::vector<Eigen::Vector3f> origins;  // sensor position per point (map frame)
};

Epoch MakeEpoch(const sim::World& world, int e, uint64_t seed, const sim::LidarParams& lidar,
                const Options& o, bool labels) {
  sim::SessionParams sp;
  sp.epoch = e;
  sp.seed = seed * 100 + static_cast<uint64_t>(e);
  sp.num_scans = o.scans;
  sp.scan_spacing_m = o.spacing_m;
  sp.label_noise = 0.05;
  sp.object_confusion = 0.05;
  sp.guess_translation_sigma_m = o.guess_sigma_m;
  sp.guess_yaw_sigma_deg = o.guess_sigma_deg;
  if (e == 0) {
    // The prior's frame is the map frame: epoch 0's session frame is the world's.
    sp.session_frame_at_start = false;
    sp.session_shift_max_m = 0.0;
    sp.session_yaw_max_deg = 0.0;
    sp.write_initial_guess = false;
  }
  Epoch ep;
  ep.sim = sim::SimulateSession(world, sp, lidar).value();
  const sim::SimSession& s = ep.sim;
  ep.input.single_map = false;
  ep.input.source = "epoch " + std::to_string(e);
  ep.input.initial_guess = s.initial_guess;
  ep.input.T_frame_scan = s.T_session_scan;
  ep.input.scan_times_s = s.times_s;
  if (auto t = pipeline::ParseIsoTimeS(s.started_at); t.ok()) ep.input.start_time_s = *t;
  for (size_t i = 0; i < s.scans.size(); ++i) {
    PointCloud sc = s.scans[i];
    const Isometry3d T_map_scan = s.T_map_session * s.T_session_scan_true[i];
    const Eigen::Vector3f origin = T_map_scan.translation().cast<float>();
    PointCloud m = Transformed(sc, T_map_scan);
    ep.cloud_map.points.insert(ep.cloud_map.points.end(), m.points.begin(), m.points.end());
    ep.states.insert(ep.states.end(), s.states[i].begin(), s.states[i].end());
    ep.instance.insert(ep.instance.end(), sc.instance.begin(), sc.instance.end());
    ep.origins.insert(ep.origins.end(), sc.size(), origin);
    sc.instance.clear();  // a recorded session has no instance ids
    if (!labels) {
      sc.label.clear();
      sc.confidence.clear();
    }
    sc.scan_index.assign(sc.size(), static_cast<uint32_t>(i));
    TransformInPlace(sc, s.T_session_scan[i]);
    ep.input.cloud.Append(sc);
  }
  ep.input.points_read = ep.input.cloud.size();
  return ep;
}

// The truth of one processed session (epoch e >= 1) against which every map is measured.
// "Hit" = ray-sampled (docs/metrics.md §2): a sample with a static return of the session(s)
// within kHit; "observable" = the simulator's continuous-beam flag.
constexpr float kHit = 0.2f;
// Coverage, unobserved kept and removed residue ask "does the map hold the surface a beam ended
// on" (at tau 0.2 m): a sample counts as hit when a static return fell in its own cell, within
// half the 0.25 m sample spacing. Within kHit (0.2 m, the
// coverage tau itself) a sample 0.19 m from a return counted, and a registration error of 2-5 cm
// then put the map's copy of that return beyond tau: development seed 2, hdl64e, labelled,
// 1 658 of the 1 688 ground samples session 1 "lost" had the session's point 0.20-0.25 m away
// (the baselines use the true poses). The old reading of coverage is printed beside, in
// parentheses. The class flags and the added samples keep kHit.
constexpr float kHitCoverage = 0.125f;

struct Truth {
  PointCloud gt_observable;                 // epoch e static surface, continuous-beam observable
  PointCloud gt_hit;                        // ... hit by sessions 0..e within kHitCoverage (coverage)
  PointCloud gt_hit_wide;                   // ... within kHit (the coverage before, printed beside)
  std::vector<Eigen::Vector3f> transient;   // quasi-static + dynamic points of sessions 0..e
  std::vector<uint8_t> transient_states;
  std::vector<Eigen::Vector3f> persistent;  // points of static-by-persistence movable objects
  /// ... of those returned by two or more of sessions 0..e: the ones a lifelong map can know are
  /// persistent (one seen once comes and goes, as far as any map can tell, like a parked car).
  std::vector<Eigen::Vector3f> persistent_seen_twice;
  eval::ChangeTruth change;                 // removed/added, unobserved prior, 5-class flags
  /// `change` with every added sample the session hit and every removed sample (observed or
  /// not): precision is judged against it, and the
  /// recall against it is printed beside (in parentheses). `change` keeps only the added samples
  /// whose place the earlier sessions could see in the previous epoch's scene (free then, or
  /// another surface within a change voxel of it): the contract of issue 21, "surface first
  /// reached where the prior's rays never reached is newly explored, not emerging".
  eval::ChangeTruth change_all;
  std::vector<uint32_t> added_instance;     // object of each change_all.added_surface sample
  std::vector<uint8_t> added_seen_place;    // ... and whether it is in change.added_surface
  std::vector<uint32_t> removed_instance;   // object of each change.removed_surface sample
};

// A return of a vehicle that never moves (static by persistence, movable class): what the
// "persistent vehicles" row scores.
bool PersistentVehicleReturn(const sim::World& world, const Epoch& x, size_t i) {
  if (x.states[i] != 0 || x.instance[i] == 0) return false;
  const sim::Object* o = world.FindObject(x.instance[i]);
  return o && semantic::IsMovableClass(o->semantic_class);
}

// One line per persistence cluster whose centroid lies within `radius` (xy) of c; HB_NEAR_M=r
// overrides the radius (a large object's clusters lie metres from its points' centroid).
void PrintClustersNear(const char* prefix, const pipeline::ProcessReport& rep, const Eigen::Vector3f& c, float radius) {
  if (const char* r = std::getenv("HB_NEAR_M")) radius = std::strtof(r, nullptr);
  for (const auto& cl : rep.clusters) {
    if ((cl.centroid_m.head<2>() - c.head<2>()).norm() > radius) continue;
    std::printf("%s cluster %d %s class %u geo %d pts %zu at (%.1f %.1f) post %.3f mpe %d hist %d assoc %d "
                "overlap %.2f shift %.2f scans h/p/n %d/%d/%d obs",
                prefix, cl.id, cl.in_prior ? "prior" : "session", cl.semantic_class, cl.geometric, cl.num_points,
                cl.centroid_m.x(), cl.centroid_m.y(), cl.posterior, cl.mpe_state, cl.history_entries, cl.associated,
                cl.overlap, cl.shift_m, cl.scan_hits, cl.scan_passes, cl.scan_none);
    for (const auto& ob : cl.observations) std::printf(" %.0fd:%d", ob.time_s / 86400.0, ob.z);
    std::printf("\n");
  }
}

Truth MakeTruth(const sim::World& world, const std::vector<Epoch>& ep, int e,
                const std::vector<KdTree3f>& static_returns, const sim::SurfaceSamples& cur_all) {
  Truth t;
  auto hit = [&](const Eigen::Vector3f& p, int from, int to, float radius = kHit) {
    for (int k = from; k <= to; ++k)
      if (static_returns[static_cast<size_t>(k)].AnyWithin(p, radius)) return true;
    return false;
  };
  t.gt_observable = cur_all.cloud.Filter(cur_all.observable);
  for (const auto& p : cur_all.cloud.points) {
    if (hit(p, 0, e)) t.gt_hit_wide.points.push_back(p);
    if (hit(p, 0, e, kHitCoverage)) t.gt_hit.points.push_back(p);
  }
  std::map<uint32_t, std::set<int>> persistent_sessions;  // object -> sessions returning it
  std::vector<uint32_t> persistent_object;
  for (int k = 0; k <= e; ++k) {
    const Epoch& x = ep[static_cast<size_t>(k)];
    for (size_t i = 0; i < x.cloud_map.size(); ++i) {
      if (x.states[i] != 0) {
        t.transient.push_back(x.cloud_map.points[i]);
        t.transient_states.push_back(x.states[i]);
      } else if (PersistentVehicleReturn(world, x, i)) {
        t.persistent.push_back(x.cloud_map.points[i]);
        persistent_object.push_back(x.instance[i]);
        persistent_sessions[x.instance[i]].insert(k);
      }
    }
  }
  for (size_t j = 0; j < t.persistent.size(); ++j)
    if (persistent_sessions[persistent_object[j]].size() >= 2) t.persistent_seen_twice.push_back(t.persistent[j]);
  sim::SurfaceParams surf;
  surf.spacing_m = 0.25;
  const sim::SimSession* s = &ep[static_cast<size_t>(e)].sim;
  const sim::SurfaceSamples prev_by_s = sim::StaticSurface(world, e - 1, surf, {s});
  const sim::SurfaceChange ch = sim::ChangedSurface(world, e - 1, e, surf);
  const KdTree3f t_removed(ch.removed.points);
  // Removed: in the prior (hit by an earlier session) and where the session could look.
  // Observable in epoch e's scene, the one the session's beams crossed: the place of a
  // demolished house's back wall is open to them now, the ground a new shed stands on is not
  // (inside the shed, no beam reaches it).
  const std::vector<uint8_t> removed_visible = sim::VisibleFrom(world, e, ch.removed.points, surf, {s});
  for (size_t i = 0; i < ch.removed.size(); ++i) {
    const Eigen::Vector3f& p = ch.removed.points[i];
    if (removed_visible[i] != 1 || !hit(p, 0, e - 1, kHitCoverage)) continue;
    t.change.removed_surface.push_back(p);
    t.removed_instance.push_back(ch.removed.instance.empty() ? 0 : ch.removed.instance[i]);
  }
  // Added: hit by the session; for the recall and the classes, also where the prior could see.
  std::vector<Eigen::Vector3f> added_hit;
  for (size_t i = 0; i < ch.added.size(); ++i)
    if (hit(ch.added.points[i], e, e)) {
      added_hit.push_back(ch.added.points[i]);
      t.added_instance.push_back(ch.added.instance.empty() ? 0 : ch.added.instance[i]);
    }
  std::vector<const sim::SimSession*> earlier;
  for (int k = 0; k < e; ++k) earlier.push_back(&ep[static_cast<size_t>(k)].sim);
  sim::SurfaceParams vis = surf;
  vis.max_positions = 64;       // every 4th scan position of up to three 16-scan sessions
  vis.los_tolerance_m = 0.5f;   // the change detector's voxel: "another surface there"
  // The objects removed from epoch e - 1 to e (their removal may expose the place).
  std::vector<uint32_t> removed_ids(ch.removed.instance.begin(), ch.removed.instance.end());
  std::sort(removed_ids.begin(), removed_ids.end());
  removed_ids.erase(std::unique(removed_ids.begin(), removed_ids.end()), removed_ids.end());
  std::erase(removed_ids, 0u);
  const std::vector<uint8_t> seen_place = sim::VisibleFrom(world, e - 1, added_hit, vis, earlier, removed_ids);
  t.change_all.added_surface = added_hit;
  t.added_seen_place = seen_place;
  for (size_t i = 0; i < added_hit.size(); ++i)
    if (seen_place[i]) t.change.added_surface.push_back(added_hit[i]);  // seen, or exposed by a removal
  // Prior surface (hit by earlier sessions) the session could not observe, not removed: stays.
  for (size_t i = 0; i < prev_by_s.cloud.size(); ++i) {
    const Eigen::Vector3f& p = prev_by_s.cloud.points[i];
    if (!prev_by_s.observable[i] && hit(p, 0, e - 1, kHitCoverage) && !t_removed.AnyWithin(p, 0.05f))
      t.change.prior_unobserved.push_back(p);
  }
  // Five-class truth on the epoch's static samples: hit by this session / by the earlier ones.
  t.change.static_surface = cur_all.cloud.points;
  t.change.observed_by_session.resize(cur_all.cloud.size());
  t.change.observed_by_prior.resize(cur_all.cloud.size());
  for (size_t i = 0; i < cur_all.cloud.size(); ++i) {
    t.change.observed_by_session[i] = hit(cur_all.cloud.points[i], e, e);
    t.change.observed_by_prior[i] = hit(cur_all.cloud.points[i], 0, e - 1);
  }
  // Precision judges claims: an obsolete point on any removed surface is right, whether or not
  // the recall's truth counts that sample as observed (the removed samples of the prior's
  // epoch, in the changed regions, as ChangedSurface gives them).
  t.change_all.removed_surface = ch.removed.points;
  t.change_all.prior_unobserved = t.change.prior_unobserved;
  t.change_all.static_surface = t.change.static_surface;
  t.change_all.observed_by_session = t.change.observed_by_session;
  t.change_all.observed_by_prior = t.change.observed_by_prior;
  return t;
}

struct Row {
  std::string method;
  double parked = 0, moving = 0, residue = 0, ghost = 0, coverage = 0, coverage_wide = 0, removed = 0,
         unobserved = 0, persistent = 0, persistent_seen_twice = -1;  // -1: no such vehicle
  std::optional<eval::DeltaResult> delta;
  double recall_all_added = 0;  // delta recall over every added sample the session hit
  std::optional<eval::ChangeResult> change;
  std::string align;  // mapkeep only
  size_t points = 0;
};

Row Measure(const std::string& method, const PointCloud& map, const Truth& t) {
  Row r;
  r.method = method;
  r.points = map.size();
  eval::MapQualityParams mq;
  mq.register_to_gt = false;
  mq.compute_mme = false;
  mq.compute_awd = false;
  mq.downsample_voxel_m = 0.05f;
  mq.taus_m = {0.2f};
  if (auto q = eval::EvaluateMapQuality(map, t.gt_observable, mq); q.ok()) r.ghost = q->per_tau[0].ghost_ratio;
  if (auto q = eval::EvaluateMapQuality(map, t.gt_hit, mq); q.ok()) r.coverage = q->per_tau[0].coverage;
  if (auto q = eval::EvaluateMapQuality(map, t.gt_hit_wide, mq); q.ok()) r.coverage_wide = q->per_tau[0].coverage;
  if (auto s = eval::EvaluateStates(t.transient, t.transient_states, map.points, {.r_keep_m = 0.1f}); s.ok()) {
    r.parked = 1.0 - s->qa;
    r.moving = 1.0 - s->da;
    r.residue = 1.0 - s->da_all;
  }
  if (auto s = eval::EvaluateStates(t.persistent, std::vector<uint8_t>(t.persistent.size(), 0), map.points,
                                    {.r_keep_m = 0.1f});
      s.ok())
    r.persistent = s->sa;
  if (!t.persistent_seen_twice.empty()) {
    const std::vector<uint8_t> static_state(t.persistent_seen_twice.size(), 0);
    if (auto s = eval::EvaluateStates(t.persistent_seen_twice, static_state, map.points, {.r_keep_m = 0.1f}); s.ok())
      r.persistent_seen_twice = s->sa;
  }
  if (auto c = eval::EvaluateChanges(map, t.change, {.tau_m = 0.2f, .truth_radius_m = 0.2f}); c.ok()) {
    r.removed = c->removed_residue;
    r.unobserved = c->unobserved_kept;
    r.change = *c;
  }
  return r;
}

// HB_DIAG=1 (development seeds only): where the parked (quasi-static) points the lifelong map
// keeps come from. Per epoch of origin: the share kept in the lifelong map, in persistence's
// static prior / static session (r_keep 0.1 m); per parked object of the session with more than
// half its points kept: the nearest session cluster's decision (class, posterior, observations).
void Diagnose(const sim::World& world, const std::vector<Epoch>& ep, int e, const pipeline::ProcessOutput& out) {
  const KdTree3f life(out.lifelong_map.points), sp(out.static_prior.points), ss(out.static_session.points);
  const float r = 0.1f;
  for (int k = 0; k <= e; ++k) {
    const Epoch& x = ep[static_cast<size_t>(k)];
    size_t n = 0, in_life = 0, in_sp = 0, in_ss = 0, life_not_persist = 0;
    for (size_t i = 0; i < x.cloud_map.size(); ++i) {
      if (x.states[i] != 1) continue;
      const Eigen::Vector3f& q = x.cloud_map.points[i];
      ++n;
      const bool l = life.AnyWithin(q, r), a = sp.AnyWithin(q, r), b = ss.AnyWithin(q, r);
      in_life += l;
      in_sp += a;
      in_ss += b;
      life_not_persist += l && !a && !b;
    }
    std::printf("DIAG session %d: parked points of epoch %d: %zu, in lifelong %.3f, static prior %.3f, "
                "static session %.3f, lifelong but in neither %.3f\n",
                e, k, n, n ? double(in_life) / n : 0.0, n ? double(in_sp) / n : 0.0, n ? double(in_ss) / n : 0.0,
                n ? double(life_not_persist) / n : 0.0);
  }
  // The session's own parked points kept in the static session, by their (noisy) input label.
  {
    const Epoch& x = ep[static_cast<size_t>(e)];
    std::map<uint16_t, std::array<size_t, 2>> by_label;  // label -> {parked points, kept}
    if (x.input.cloud.has_label() && x.input.cloud.size() == x.cloud_map.size())
      for (size_t i = 0; i < x.cloud_map.size(); ++i) {
        if (x.states[i] != 1) continue;
        auto& n = by_label[x.input.cloud.label[i]];
        ++n[0];
        n[1] += ss.AnyWithin(x.cloud_map.points[i], r);
      }
    std::printf("DIAG session %d: own parked points kept in the static session by input label:", e);
    for (const auto& [l, n] : by_label)
      if (n[1] >= 50) std::printf(" %u: %zu/%zu", l, n[1], n[0]);
    std::printf("\n");
  }
  // The prior session's cleaning (CleanPriorSession = FirstSession's persistence): why the
  // persistent vehicles' points of epoch 0 go (removal reasons per object).
  if (e == 1 && std::getenv("HB_DIAG_CLEAN")) {
    pipeline::ProcessParams p;
    p.session_start_s = p.prior_time_s = ep[0].input.start_time_s.value_or(0.0);
    auto sm = pipeline::SessionInMapFrame(ep[0].input, Isometry3d::Identity());
    PointCloud empty;
    auto pr = sm.ok() ? pipeline::PersistenceStage(empty, *sm, p) : Result<persistence::PersistenceResult>(sm.status());
    if (pr.ok() && pr->session_reason.size() == ep[0].cloud_map.size()) {
      std::map<uint32_t, std::array<size_t, 6>> per;
      for (size_t i = 0; i < ep[0].cloud_map.size(); ++i) {
        if (ep[0].states[i] != 0 || ep[0].instance[i] == 0) continue;
        const sim::Object* o = world.FindObject(ep[0].instance[i]);
        if (!o || !semantic::IsMovableClass(o->semantic_class)) continue;
        ++per[ep[0].instance[i]][std::min<size_t>(pr->session_reason[i], 4)];
        ++per[ep[0].instance[i]][5];
      }
      for (const auto& [id, n] : per) {
        const sim::Object* o = world.FindObject(id);
        std::printf("DIAG clean: persistent object %u (%s) %zu pts: kept %zu, free space %zu, moving class %zu, "
                    "quasi-static %zu, isolated %zu\n",
                    id, o->note.c_str(), n[5], n[0], n[1], n[2], n[3], n[4]);
      }
      for (const auto& cl : pr->clusters)
        if (cl.mpe_state == 0 && cl.num_points >= 50)
          std::printf("DIAG clean: removed cluster %d class %u pts %zu at (%.1f %.1f) post %.3f scans h/p/n %d/%d/%d nobs %zu\n",
                      cl.id, cl.semantic_class, cl.num_points, cl.centroid_m.x(), cl.centroid_m.y(), cl.posterior,
                      cl.scan_hits, cl.scan_passes, cl.scan_none, cl.observations.size());
    }
  }
  // Per object of the session (and of the previous epochs): kept share and the nearest cluster.
  // Parked objects (state 1) printed when mostly kept, persistent vehicles (state 0, movable
  // class) when mostly removed.
  for (int k = 0; k <= e; ++k)
    for (int parked = 1; parked >= 0; --parked) {
    const Epoch& x = ep[static_cast<size_t>(k)];
    std::map<uint32_t, std::vector<Eigen::Vector3f>> objects;
    for (size_t i = 0; i < x.cloud_map.size(); ++i) {
      if (x.instance[i] == 0) continue;
      if (parked ? x.states[i] == 1 : PersistentVehicleReturn(world, x, i))
        objects[x.instance[i]].push_back(x.cloud_map.points[i]);
    }
    for (const auto& [id, pts] : objects) {
      size_t kept = 0, kept_ss = 0, kept_sp = 0;
      Eigen::Vector3f c = Eigen::Vector3f::Zero();
      for (const auto& q : pts) {
        kept += life.AnyWithin(q, r);
        kept_ss += ss.AnyWithin(q, r);
        kept_sp += sp.AnyWithin(q, r);
        c += q;
      }
      c /= static_cast<float>(pts.size());
      if (pts.size() < 30 || (parked ? 2 * kept <= pts.size() : 2 * kept > pts.size())) continue;
      const sim::Object* o = world.FindObject(id);
      std::printf("DIAG   s%d epoch %d %s object %u (%s, class %u, %s) %zu pts at (%.1f %.1f): kept %.2f (static session %.2f, "
                  "static prior %.2f)\n",
                  e, k, parked ? "parked" : "PERSISTENT", id, o ? o->note.c_str() : "?", o ? o->semantic_class : 0,
                  o ? (o->ExistsIn(e) ? "exists now" : "gone now") : "?", pts.size(), c.x(), c.y(),
                  double(kept) / pts.size(), double(kept_ss) / pts.size(), double(kept_sp) / pts.size());
      PrintClustersNear("DIAG     ", out.report, c, 2.5f);
    }
  }
}

// HB_DIAG_ADDED=1 (development seeds only): per added object, its samples the session hit, how
// many of them the truth counts for the recall (the prior could see the place), how many a delta
// point reports (emerging, within 0.2 m) and the lifelong map's class near the rest; the delta's
// emerging points far from any true change, per 5 m cell; the world's changes of the epoch.
// HB_DIAG_PTS=1 also prints those samples (DIAGPT) and false emerging points (DIAGFE) one a line.
void DiagnoseAdded(const sim::World& world, const Truth& t, int e, const pipeline::ProcessOutput& out) {
  const bool points = std::getenv("HB_DIAG_PTS") != nullptr;
  const PointCloud& d = out.delta_map;
  std::vector<Eigen::Vector3f> emg;
  for (size_t i = 0; i < d.size(); ++i)
    if (d.change.size() == d.size() && d.change[i] == static_cast<uint8_t>(ChangeClass::kEmerging)) emg.push_back(d.points[i]);
  const KdTree3f te(emg), tl(out.lifelong_map.points);
  std::map<uint32_t, std::array<size_t, 10>> per;  // hit, seen place, reported, seen&reported, life class x6
  for (size_t i = 0; i < t.change_all.added_surface.size(); ++i) {
    const Eigen::Vector3f& p = t.change_all.added_surface[i];
    auto& n = per[t.added_instance[i]];
    ++n[0];
    const bool seen = t.added_seen_place[i], rep = te.AnyWithin(p, 0.2f);
    n[1] += seen;
    n[2] += rep;
    n[3] += seen && rep;
    uint32_t j = 0;
    float d2 = 0;
    if (seen && !rep && tl.size() && tl.Nearest(p, &j, &d2) && d2 <= 0.04f && out.lifelong_map.change.size() > j)
      ++n[4 + std::min<size_t>(out.lifelong_map.change[j], 5)];
    if (seen && points) std::printf("DIAGPT s%d %u %.2f %.2f %.2f %d\n", e, t.added_instance[i], p.x(), p.y(), p.z(), int(rep));
  }
  {
    std::vector<Eigen::Vector3f> truth = t.change_all.added_surface;
    truth.insert(truth.end(), t.change_all.removed_surface.begin(), t.change_all.removed_surface.end());
    const KdTree3f tt(truth);
    std::map<std::pair<int, int>, std::array<size_t, 2>> bins;  // 5 m cells: emerging, false
    for (const auto& q : emg) {
      auto& b = bins[{static_cast<int>(std::floor(q.x() / 5)) * 5, static_cast<int>(std::floor(q.y() / 5)) * 5}];
      const bool wrong = !tt.AnyWithin(q, 0.2f);
      ++b[0];
      b[1] += wrong;
      if (points && wrong) std::printf("DIAGFE s%d %.2f %.2f %.2f\n", e, q.x(), q.y(), q.z());
    }
    for (const auto& [k, b] : bins)
      if (b[1] >= 50) std::printf("DIAG false emerging s%d cell (%d %d): %zu of %zu\n", e, k.first, k.second, b[1], b[0]);
  }
  for (const auto& c : world.changes)
    if (c.epoch == e) {
      const sim::Object* o = world.FindObject(c.object_id);
      std::printf("DIAG change s%d %s object %u at (%.1f %.1f)\n", e, c.what.c_str(), c.object_id,
                  o ? o->T_map_object[0].translation().x() : 0.0, o ? o->T_map_object[0].translation().y() : 0.0);
    }
  for (const auto& [id, n] : per) {
    const sim::Object* o = world.FindObject(id);
    const Eigen::Vector3d at = o ? Eigen::Vector3d(o->T_map_object[e].translation()) : Eigen::Vector3d::Zero();
    std::printf("DIAG added s%d object %u (%s, at %.1f %.1f): hit %zu, prior saw %zu, reported %zu (of seen %zu); "
                "seen, not reported, lifelong class unk/prev/new/co/obs/emg %zu/%zu/%zu/%zu/%zu/%zu\n",
                e, id, o ? o->note.c_str() : "ground/none", at.x(), at.y(), n[0], n[1], n[2], n[3], n[4], n[5], n[6],
                n[7], n[8], n[9]);
  }
}

// HB_DIAG_REMOVED=1 (development seeds only): per removed object, its observable samples, those
// the lifelong map still holds (a point within 0.2 m) by that point's change class, those whose
// nearest map point lies on the epoch's true surface (within 0.1 m of a hit sample: a neighbour
// that stays, not residue of the object), and the residue's height range.
void DiagnoseRemoved(const sim::World& world, const Truth& t, int e, const pipeline::ProcessOutput& out,
                     const Epoch& x) {
  const bool points = std::getenv("HB_DIAG_PTS") != nullptr;
  const PointCloud& life = out.lifelong_map;
  // Per sample (HB_DIAG_PTS only): the session's sight lines at it and the return nearest it.
  const pipeline::ProcessParams pp;
  Result<pipeline::SessionMap> sm = Status::InvalidArgument("not asked");
  if (points) sm = pipeline::BuildSessionMap(x.input, out.report.T_map_session, pp, &t.change.removed_surface);
  const std::vector<Eigen::Vector3f> none;
  const KdTree3f tx(points ? x.cloud_map.points : none);  // both lvalues: the tree refers to the points
  const KdTree3f tl(life.points), tg(t.gt_hit.points);
  std::map<uint32_t, std::array<double, 13>> per;  // n, kept, class x6, on truth, zmin, zmax, kept x, y sums
  for (size_t i = 0; i < t.change.removed_surface.size(); ++i) {
    const Eigen::Vector3f& p = t.change.removed_surface[i];
    auto& n = per.try_emplace(t.removed_instance[i], std::array<double, 13>{0, 0, 0, 0, 0, 0, 0, 0, 0, 1e9, -1e9, 0, 0}).first->second;
    ++n[0];
    uint32_t j = 0;
    float d2 = 0;
    const bool kept = tl.size() && tl.Nearest(p, &j, &d2) && d2 <= 0.04f;
    if (sm.ok()) {
      const change::SightTally st = sm->views.Look(p, Eigen::Vector3f::Zero());
      uint32_t jx = 0;
      float d2x = 0;
      const bool any = tx.size() && tx.Nearest(p, &jx, &d2x);
      std::printf("DIAGRM s%d %u %.2f %.2f %.2f observed %d through %d hit %d occluded %d kept %d class %d map point "
                  "%.2f m away; nearest return %.2f m, object %u state %d\n", e,
                  t.removed_instance[i], p.x(), p.y(), p.z(), int(sm->observed.Contains(p)), st.through, st.hit,
                  st.occluded, int(kept), kept && life.change.size() == life.size() ? int(life.change[j]) : -1,
                  kept ? std::sqrt(d2) : -1.0f, any ? std::sqrt(d2x) : -1.0f, any ? x.instance[jx] : 0u,
                  any ? int(x.states[jx]) : -1);
    }
    if (!kept) continue;
    ++n[1];
    if (life.change.size() == life.size()) ++n[2 + std::min<size_t>(life.change[j], 5)];
    n[8] += tg.AnyWithin(life.points[j], 0.1f);
    n[9] = std::min<double>(n[9], p.z());
    n[10] = std::max<double>(n[10], p.z());
    n[11] += p.x();
    n[12] += p.y();
  }
  for (const auto& [id, n] : per) {
    const sim::Object* o = world.FindObject(id);
    std::printf("DIAG removed s%d object %u (%s, class %u, at %.1f %.1f): observable %.0f, kept %.0f "
                "(class unk/prev/new/co/obs/emg %.0f/%.0f/%.0f/%.0f/%.0f/%.0f, on true surface %.0f, z %.2f..%.2f, kept centred at %.1f %.1f)\n",
                e, id, o ? o->note.c_str() : "?", o ? o->semantic_class : 0u,
                o ? o->T_map_object[e - 1].translation().x() : 0.0, o ? o->T_map_object[e - 1].translation().y() : 0.0,
                n[0], n[1], n[2], n[3], n[4], n[5], n[6], n[7], n[8], n[1] ? n[9] : 0.0, n[1] ? n[10] : 0.0,
                n[1] ? n[11] / n[1] : 0.0, n[1] ? n[12] / n[1] : 0.0);
  }
}

// HB_DIAG_PERSIST=1 (development seeds only): per persistent vehicle (never moves) of sessions
// 0..e, its returns the lifelong map lost (no point within 0.1 m), by the stage that lost them:
// not in static_prior nor static_session (persistence), or in either but not in the lifelong map
// (the change stage). For the change stage's losses, the session's sight lines at the static
// prior's point (through / hit / occluded scans), the distance to the session's nearest return
// and its height above the object's lowest return.
void DiagnosePersistent(const sim::World& world, const std::vector<Epoch>& ep, int e,
                        const pipeline::ProcessOutput& out) {
  const pipeline::ProcessParams pp;
  const Epoch& x = ep[static_cast<size_t>(e)];
  auto sm = pipeline::BuildSessionMap(x.input, out.report.T_map_session, pp, &out.static_prior.points);
  const KdTree3f tl(out.lifelong_map.points), tp(out.static_prior.points), ts(out.static_session.points);
  const KdTree3f tx(x.cloud_map.points);
  const bool points = std::getenv("HB_DIAG_PTS") != nullptr;
  for (int k = 0; k <= e; ++k) {
    const Epoch& y = ep[static_cast<size_t>(k)];
    std::map<uint32_t, std::vector<Eigen::Vector3f>> objects;
    for (size_t i = 0; i < y.cloud_map.size(); ++i)
      if (PersistentVehicleReturn(world, y, i)) objects[y.instance[i]].push_back(y.cloud_map.points[i]);
    for (const auto& [id, pts] : objects) {
      size_t lost_p = 0, lost_c = 0, thr = 0, hitless = 0;
      float zmin = 1e9f;
      for (const auto& q : pts) zmin = std::min(zmin, q.z());
      for (const auto& q : pts) {
        if (tl.AnyWithin(q, 0.1f)) continue;
        uint32_t j = 0;
        float d2 = 0;
        const bool in_p = tp.size() && tp.Nearest(q, &j, &d2) && d2 <= 0.01f;
        if (!in_p && !ts.AnyWithin(q, 0.1f)) {
          ++lost_p;
          continue;
        }
        ++lost_c;
        if (!in_p || !sm.ok()) continue;
        const Eigen::Vector3f& sp = out.static_prior.points[j];
        std::vector<Eigen::Vector3f> occ;
        const change::SightTally st = sm->views.Look(sp, Eigen::Vector3f::Zero(), points ? &occ : nullptr);
        thr += st.through > 0;
        hitless += st.hit == 0;
        if (!points) continue;
        std::string occ_d;
        for (const auto& o : occ) {
          char b[16];
          std::snprintf(b, sizeof b, " %.2f", (o - sp).norm());
          occ_d += b;
        }
        uint32_t jx = 0;
        float d2x = 0;
        const bool any = tx.size() && tx.Nearest(sp, &jx, &d2x);
        std::printf("DIAGPV s%d epoch %d object %u %.2f %.2f %.2f (h %.2f) through %d hit %d occluded %d; nearest "
                    "return %.2f m, object %u; occluders at%s m\n", e, k, id, sp.x(), sp.y(), sp.z(), sp.z() - zmin,
                    st.through, st.hit, st.occluded, any ? std::sqrt(d2x) : -1.0f, any ? x.instance[jx] : 0u,
                    occ_d.c_str());
      }
      if (lost_p + lost_c == 0) continue;
      if (std::getenv("HB_DIAG_TRUEICP") && k == e) {
        // The object's true-pose views of every earlier epoch against this one's: what the views
        // differ by without any registration error.
        PointCloud mine;
        mine.points = pts;
        const std::vector<Eigen::Vector3f> md = VoxelDownsample(mine, 0.1f).points;
        for (int k2 = 0; k2 < e; ++k2) {
          const Epoch& y2 = ep[static_cast<size_t>(k2)];
          PointCloud other;
          for (size_t i = 0; i < y2.cloud_map.size(); ++i)
            if (y2.instance[i] == id) other.points.push_back(y2.cloud_map.points[i]);
          if (other.empty()) continue;
          const std::vector<Eigen::Vector3f> od = VoxelDownsample(other, 0.1f).points;
          std::printf("DIAG trueicp s%d object %u epoch %d (%zu) vs %d (%zu): %.3f / %.3f\n", e, id, k2, od.size(), e, md.size(),
                      persistence::SurfaceDisplacement(od, md), persistence::SurfaceDisplacement(md, od));
        }
      }
      Eigen::Vector3f c = Eigen::Vector3f::Zero();
      for (const auto& q : pts) c += q;
      c /= static_cast<float>(pts.size());
      char prefix[32];
      std::snprintf(prefix, sizeof prefix, "DIAG persistent s%d  ", e);
      PrintClustersNear(prefix, out.report, c, 3.0f);
      const sim::Object* o = world.FindObject(id);
      std::printf("DIAG persistent s%d epoch %d object %u (%s) %zu pts: lost %zu by persistence, %zu by the change "
                  "stage (%zu seen through, %zu never hit)\n", e, k, id, o ? o->note.c_str() : "?", pts.size(), lost_p,
                  lost_c, thr, hitless);
    }
  }
}

// HB_DIAG_DELTA=1 (development seeds only): the delta map's points that no true change is
// within 0.2 m of, by their class and by what the truth holds there (first match): a static
// return of session e (a surface that stands and this session hit; split by whether an earlier
// session hit it too), of an earlier session only (stands, hit before), a parked or moving
// return of any session (transient), none (off every surface). Per 5 m cell with 50 or more.
// HB_DIAG_PTS=1 also prints each wrong point (DIAGDE: session, class, kind 1-4 in that order,
// 1 when an earlier session hit it too, x y z, distance to the nearest true change).
void DiagnoseDelta(const std::vector<Epoch>& ep, const Truth& t, int e, const pipeline::ProcessOutput& out,
                   const change::ScanViews* prior_views) {
  std::vector<Eigen::Vector3f> truth = t.change_all.added_surface, now, before, transient;
  truth.insert(truth.end(), t.change_all.removed_surface.begin(), t.change_all.removed_surface.end());
  for (int k = 0; k <= e; ++k) {
    const Epoch& y = ep[static_cast<size_t>(k)];
    for (size_t i = 0; i < y.cloud_map.size(); ++i)
      (y.states[i] != 0 ? transient : k == e ? now : before).push_back(y.cloud_map.points[i]);
  }
  // Wrong emerging on surface first hit now, by what the prior's carried sight lines say there
  // (session 1: the prior session's own; zero normal): a beam through, stopped in front, nothing.
  std::array<size_t, 3> first{};
  const KdTree3f tt(truth), tn(now), tb(before), tr(transient);
  const PointCloud& d = out.delta_map;
  const bool points = std::getenv("HB_DIAG_PTS") != nullptr;
  std::array<std::array<size_t, 5>, 2> n{};  // [obsolete, emerging][right, now, before, transient, none]
  std::array<std::array<size_t, 2>, 2> now_first{};  // "now": [class][an earlier session hit it too, or not]
  std::map<std::tuple<int, int, int>, std::array<size_t, 4>> cells;  // class, x, y -> wrong by kind
  for (size_t i = 0; i < d.size(); ++i) {
    const bool emg = d.change.size() == d.size() && d.change[i] == static_cast<uint8_t>(ChangeClass::kEmerging);
    const Eigen::Vector3f& p = d.points[i];
    const int kind = tt.AnyWithin(p, 0.2f)   ? 0
                     : tn.AnyWithin(p, 0.2f) ? 1
                     : tb.AnyWithin(p, 0.2f) ? 2
                     : tr.AnyWithin(p, 0.2f) ? 3
                                             : 4;
    ++n[emg][static_cast<size_t>(kind)];
    if (points && kind) {
      uint32_t j = 0;
      float d2 = -1;
      tt.Nearest(p, &j, &d2);
      std::printf("DIAGDE s%d %s %d %d %.3f %.3f %.3f %.2f\n", e, emg ? "emerging" : "obsolete", kind,
                  kind == 1 && tb.AnyWithin(p, 0.2f) ? 1 : 0, p.x(), p.y(), p.z(), d2 >= 0 ? std::sqrt(d2) : -1.0f);
    }
    if (kind == 1) {
      const bool earlier = tb.AnyWithin(p, 0.2f);
      ++now_first[emg][earlier ? 0 : 1];
      if (emg && !earlier && prior_views) {
        const change::SightTally st = prior_views->Look(p, Eigen::Vector3f::Zero());
        ++first[st.through ? 0 : st.occluded ? 1 : 2];
      }
    }
    if (kind)
      ++cells[{int(emg), static_cast<int>(std::floor(p.x() / 5)) * 5, static_cast<int>(std::floor(p.y() / 5)) * 5}]
             [static_cast<size_t>(kind - 1)];
  }
  for (int c = 0; c < 2; ++c)
    std::printf("DIAG delta s%d %s: %zu points, right %zu; wrong on a surface session %d hit %zu (an earlier session "
                "too %zu, first hit now %zu), hit before only %zu, transient %zu, off every surface %zu\n", e,
                c ? "emerging" : "obsolete", n[c][0] + n[c][1] + n[c][2] + n[c][3] + n[c][4], n[c][0], e, n[c][1],
                now_first[c][0], now_first[c][1], n[c][2], n[c][3], n[c][4]);
  // HB_DIAG_LOOKAT=x,y,z,r: the prior's beams counted through at the wrong emerging points near
  // there (angle between the beam and the line to the point: 0 = a no-return pixel's).
  if (const char* la = std::getenv("HB_DIAG_LOOKAT"); la && prior_views) {
    float x = 0, y = 0, z = 0, rr = 0;
    if (std::sscanf(la, "%f,%f,%f,%f", &x, &y, &z, &rr) == 4) {
      int shown = 0;
      for (size_t i = 0; i < d.size() && shown < 40; ++i) {
        const Eigen::Vector3f& p = d.points[i];
        if ((p - Eigen::Vector3f(x, y, z)).norm() > rr || tt.AnyWithin(p, 0.2f)) continue;
        std::vector<change::SightBeam> beams;
        const change::SightTally st = prior_views->Look(p, Eigen::Vector3f::Zero(), nullptr, &beams);
        ++shown;
        std::printf("DIAGLOOK s%d %.2f %.2f %.2f: through %u hit %u occluded %u\n", e, p.x(), p.y(), p.z(), st.through,
                    st.hit, st.occluded);
        for (const auto& b : beams) {
          const Eigen::Vector3f u = p - b.origin;
          const float ang = std::acos(std::clamp(u.normalized().dot(b.dir), -1.0f, 1.0f)) * 180.0f / 3.14159265f;
          std::printf("DIAGLOOK   beam from %.1f %.1f %.1f, range to point %.1f m, %.3f deg off\n", b.origin.x(),
                      b.origin.y(), b.origin.z(), u.norm(), ang);
        }
      }
    }
  }
  if (prior_views)
    std::printf("DIAG delta s%d emerging first hit now, by the prior's sight lines: through %zu, stopped in front "
                "%zu, nothing %zu\n", e, first[0], first[1], first[2]);
  for (const auto& [k, m] : cells)
    if (m[0] + m[1] + m[2] + m[3] >= 50)
      std::printf("DIAG delta s%d %s cell (%d %d): now %zu, before %zu, transient %zu, none %zu\n", e,
                  std::get<0>(k) ? "emerging" : "obsolete", std::get<1>(k), std::get<2>(k), m[0], m[1], m[2], m[3]);
}

// HB_DIAG_GHOST=1: the lifelong map's ghost points (0.05 m voxels farther than 0.2 m from the
// epoch's observable static surface), by the map's change class and by what the truth holds
// there (first match): a transient return of any session, a static return of an earlier
// session only, a static return of this session, nothing.
void DiagnoseGhost(const sim::World& world, const std::vector<Epoch>& ep, const Truth& t, int e, const pipeline::ProcessOutput& out) {
  std::vector<Eigen::Vector3f> now, before;
  std::vector<uint32_t> before_id;
  for (int k = 0; k <= e; ++k) {
    const Epoch& y = ep[static_cast<size_t>(k)];
    for (size_t i = 0; i < y.cloud_map.size(); ++i)
      if (y.states[i] == 0) {
        (k == e ? now : before).push_back(y.cloud_map.points[i]);
        if (k != e) before_id.push_back(y.instance[i]);
      }
  }
  const KdTree3f tg(t.gt_observable.points), tt(t.transient), tn(now), tb(before);
  const PointCloud m = VoxelDownsample(out.lifelong_map, 0.05f);
  const bool points = std::getenv("HB_DIAG_PTS") != nullptr;
  std::array<std::array<size_t, 4>, kNumChangeClasses> n{};
  size_t ghosts = 0;
  for (size_t i = 0; i < m.size(); ++i) {
    const Eigen::Vector3f& p = m.points[i];
    if (tg.AnyWithin(p, 0.2f)) continue;
    ++ghosts;
    const int kind = tt.AnyWithin(p, 0.2f) ? 0 : tb.AnyWithin(p, 0.2f) ? 1 : tn.AnyWithin(p, 0.2f) ? 2 : 3;
    const int c = m.change.size() == m.size() ? m.change[i] : 0;
    ++n[static_cast<size_t>(c)][static_cast<size_t>(kind)];
    if (points) {
      uint32_t j = 0;
      float d2 = 0;
      const uint32_t id = kind == 1 && tb.Nearest(p, &j, &d2) ? before_id[j] : 0u;
      const sim::Object* o = id ? world.FindObject(id) : nullptr;
      std::printf("DIAGGH s%d %d %d %.2f %.2f %.2f object %u %s\n", e, c, kind, p.x(), p.y(), p.z(), id,
                  o ? o->note.c_str() : "");
    }
  }
  std::printf("DIAG ghost s%d: %zu of %zu points\n", e, ghosts, m.size());
  for (int c = 0; c < kNumChangeClasses; ++c) {
    const auto& a = n[static_cast<size_t>(c)];
    if (a[0] + a[1] + a[2] + a[3] == 0) continue;
    std::printf("DIAG ghost s%d %s: transient %zu, earlier static only %zu, static now %zu, nothing %zu\n", e,
                ChangeClassName(static_cast<ChangeClass>(c)), a[0], a[1], a[2], a[3]);
  }
}

// HB_DIAG_UNOBS=1 (development seeds only): the prior surface session e could not observe that
// the lifelong map lost, by where it went: not in the prior map given to the job (lost by an
// earlier session, or never added), dropped by persistence (not in static_prior), or by the
// change stage (in static_prior, not in the lifelong map), per 5 m cell with 30 or more; and the
// session's own hit static surface the lifelong map does not hold, by the distance of the
// nearest static_session point (0.2-0.25 m: the sample was hit at the edge of kHit and the
// registration error moved the return beyond tau; farther: persistence dropped it) and by
// whether the ground or an object was hit there.
void DiagnoseUnobserved(const sim::World& world, const std::vector<Epoch>& ep, const Epoch& x, const Truth& t, int e,
                        const pipeline::ProcessOutput& out, const PointCloud& prior_map) {
  const KdTree3f tl(out.lifelong_map.points), tp(prior_map.points), ts(out.static_prior.points);
  std::map<std::pair<int, int>, std::array<size_t, 3>> cells;
  std::array<size_t, 3> all{0, 0, 0};
  size_t kept = 0;
  std::map<uint32_t, size_t> by_object;
  const Epoch& pe = ep[static_cast<size_t>(e - 1)];
  const KdTree3f tpe(pe.cloud_map.points);
  for (const auto& p : t.change.prior_unobserved) {
    if (tl.AnyWithin(p, 0.2f)) {
      ++kept;
      continue;
    }
    const int why = !tp.AnyWithin(p, 0.2f) ? 0 : !ts.AnyWithin(p, 0.2f) ? 1 : 2;
    ++all[why];
    if (why == 1) {  // the truth object the sample lies on (the prior epoch's nearest return)
      uint32_t j = 0;
      float d2 = 0;
      uint32_t id = 0;
      if (pe.cloud_map.size() && tpe.Nearest(p, &j, &d2) && d2 < 0.09f) id = pe.instance[j];
      ++by_object[id];
    }
    ++cells[{static_cast<int>(std::floor(p.x() / 5)) * 5, static_cast<int>(std::floor(p.y() / 5)) * 5}][why];
  }
  std::printf("DIAG unobserved s%d: %zu samples, kept %zu; lost: not in the prior map %zu, by persistence %zu, "
              "by the change stage %zu\n", e, t.change.prior_unobserved.size(), kept, all[0], all[1], all[2]);
  for (const auto& [id, n] : by_object) {
    const sim::Object* o = id ? world.FindObject(id) : nullptr;
    std::printf("DIAG unobserved s%d by persistence on object %u (kind %d %s, class %u): %zu\n", e, id,
                o ? static_cast<int>(o->kind) : -1, o ? o->note.c_str() : "ground/none", o ? o->semantic_class : 0u, n);
  }
  for (const auto& [k, n] : cells)
    if (n[0] + n[1] + n[2] >= 30) {
      std::printf("DIAG unobserved s%d cell (%d %d): prior map %zu, persistence %zu, change %zu\n", e, k.first,
                  k.second, n[0], n[1], n[2]);
      if (n[1] >= 30) {
        char prefix[48];
        std::snprintf(prefix, sizeof prefix, "DIAG unobserved s%d  ", e);
        PrintClustersNear(prefix, out.report, Eigen::Vector3f(k.first + 2.5f, k.second + 2.5f, 0.0f), 4.0f);
      }
    }
  const KdTree3f tss(out.static_session.points), tx(x.cloud_map.points);
  std::array<std::array<size_t, 4>, 2> lost{};  // [ground, object][nearest static_session <=0.2/0.25/0.3/more]
  size_t hit = 0;
  for (size_t i = 0; i < t.change.static_surface.size(); ++i) {
    if (!t.change.observed_by_session[i]) continue;
    ++hit;
    const Eigen::Vector3f& p = t.change.static_surface[i];
    if (tl.AnyWithin(p, 0.2f)) continue;
    uint32_t j = 0, js = 0;
    float d2 = 0, d2s = 1e9f;
    const bool object = tx.size() && tx.Nearest(p, &j, &d2) && x.instance[j] != 0;
    if (tss.size()) tss.Nearest(p, &js, &d2s);
    const float d = std::sqrt(d2s);
    ++lost[object][d <= 0.2f ? 0 : d <= 0.25f ? 1 : d <= 0.3f ? 2 : 3];
  }
  std::printf("DIAG own surface s%d: %zu hit samples not in the lifelong map, nearest static_session point "
              "<=0.2/<=0.25/<=0.3/farther m: ground %zu/%zu/%zu/%zu, objects %zu/%zu/%zu/%zu (of %zu hit)\n", e,
              lost[0][0] + lost[1][0] + lost[0][1] + lost[1][1] + lost[0][2] + lost[1][2] + lost[0][3] + lost[1][3],
              lost[0][0], lost[0][1], lost[0][2], lost[0][3], lost[1][0], lost[1][1], lost[1][2], lost[1][3], hit);
}

std::vector<std::string> Split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  for (std::string x; std::getline(ss, x, ',');)
    if (!x.empty()) out.push_back(x);
  return out;
}

int Run(const Options& o, uint64_t seed, const std::string& sensor, bool labels) {
  const auto t0 = Clock::now();
  sim::WorldParams wp;
  wp.preset = o.preset;
  wp.seed = seed;
  wp.num_epochs = 4;
  wp.planned_session_m = (o.scans - 1) * o.spacing_m;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return std::fprintf(stderr, "%s\n", world.status().ToString().c_str()), 1;
  auto lidar = sim::LidarPreset(sensor);
  if (!lidar.ok()) return std::fprintf(stderr, "%s\n", lidar.status().ToString().c_str()), 1;
  lidar->azimuth_resolution_deg = o.azimuth_deg;
  std::vector<Epoch> ep;
  for (int e = 0; e < 4; ++e) ep.push_back(MakeEpoch(*world, e, seed, *lidar, o, labels));
  sim::SurfaceParams surf;
  surf.spacing_m = 0.25;
  std::vector<sim::SurfaceSamples> all;  // epoch e's static surface, observability by sessions 0..e
  for (int e = 0; e < 4; ++e) {
    std::vector<const sim::SimSession*> ss;
    for (int k = 0; k <= e; ++k) ss.push_back(&ep[static_cast<size_t>(k)].sim);
    all.push_back(sim::StaticSurface(*world, e, surf, ss));
  }
  std::vector<std::vector<Eigen::Vector3f>> static_pts(4);
  for (int e = 0; e < 4; ++e)
    for (size_t i = 0; i < ep[static_cast<size_t>(e)].cloud_map.size(); ++i)
      if (ep[static_cast<size_t>(e)].states[i] == 0) static_pts[static_cast<size_t>(e)].push_back(ep[static_cast<size_t>(e)].cloud_map.points[i]);
  std::vector<KdTree3f> static_returns;
  for (const auto& v : static_pts) static_returns.emplace_back(v);
  std::printf("\n### %s seed %llu, %s, %s\n\n", sim::SitePresetName(o.preset),
              static_cast<unsigned long long>(seed), sensor.c_str(), labels ? "labelled" : "no labels");
  std::printf("%d scans x %.1f m per session, azimuth %.2f deg; points per session:", o.scans, o.spacing_m,
              o.azimuth_deg);
  for (const Epoch& x : ep) std::printf(" %zu", x.input.cloud.size());
  std::printf("; simulation + truth %.0f s.\n\n", Since(t0));
  std::printf("| session | method | parked+moving residue | parked / moving | ghost_ratio | coverage (hit in 0.125 m; in 0.2 m) | "
              "removed residue (obs.) | unobserved kept | persistent vehicles (of those seen in 2+ sessions) | delta P / R (R of all added) | alignment | points |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  // mapkeep, chained as mapkeepd does.
  pipeline::MapInput prior = ep[0].input;
  persistence::PersistenceHistory history;
  bool have_history = false;
  // What the lifelong map's sessions saw (step 7), carried as mapkeepd carries its
  // "sight_lines" attachment. HB_NO_SIGHT=1: without (step 7 guesses from the map's points).
  change::ScanViews sight_lines;
  const bool use_sight = !std::getenv("HB_NO_SIGHT");
  PointCloud mapkeep_map = ep[0].input.cloud;  // the prior (map frame = epoch 0's frame)
  // Baselines, each on its own chain, on the session in the map frame (true poses).
  const char* names[4] = {"union", "replace", "set difference", "ray carving"};
  PointCloud base_map[4];
  for (auto& m : base_map) m.points = ep[0].cloud_map.points;
  std::vector<std::string> confusion_lines;
  for (int e = 1; e < 4; ++e) {
    const Epoch& x = ep[static_cast<size_t>(e)];
    const Truth truth = MakeTruth(*world, ep, e, static_returns, all[static_cast<size_t>(e)]);
    pipeline::ProcessParams pp;
    // Experiments with change step 7 (VoxelChangeParams::emerging_behind_m / emerging_origins).
    if (const char* ev = std::getenv("HB_BEHIND_M")) pp.voxel.emerging_behind_m = std::strtof(ev, nullptr);
    if (const char* ev = std::getenv("HB_BEHIND_K")) pp.voxel.emerging_origins = std::atoi(ev);
    if (std::getenv("HB_NO_PRIOR_CLEAN")) pp.clean_prior_session = false;  // isolate the cleaning
    persistence::PersistenceHistory next;
    pp.history = have_history ? &history : nullptr;
    pp.history_out = &next;
    pp.prior_sight_lines = use_sight && !sight_lines.empty() ? &sight_lines : nullptr;
    pp.output_sight_lines = use_sight;
    if (const char* ev = std::getenv("HB_SIGHT_SPACING")) pp.sight_line_spacing_m = std::strtof(ev, nullptr);
    if (std::getenv("HB_DIAG_SIGHT") && !sight_lines.empty()) {
      // What the carried sight lines say at each added object's samples whose place the prior
      // could see: a beam through (emerging by step 7), else stopped in front, else hit, else
      // nothing; and how far the nearest view was.
      std::map<uint32_t, std::array<size_t, 5>> per;
      const std::vector<Eigen::Vector3f> origins = sight_lines.Origins();
      for (size_t i = 0; i < truth.change_all.added_surface.size(); ++i) {
        if (!truth.added_seen_place[i]) continue;
        const Eigen::Vector3f& p = truth.change_all.added_surface[i];
        const change::SightTally t = sight_lines.Look(p, Eigen::Vector3f::Zero());
        auto& c = per[truth.added_instance[i]];
        ++c[t.through ? 0 : t.occluded ? 1 : t.hit ? 2 : 3];
        float best = 1e9f;
        for (const auto& q : origins) best = std::min(best, (q - p).norm());
        c[4] += static_cast<size_t>(best);
      }
      for (const auto& [id, c] : per) {
        const size_t n = c[0] + c[1] + c[2] + c[3];
        std::printf("DIAG sight s%d object %u: %zu samples, through %zu, stopped in front %zu, hit %zu, nothing %zu; "
                    "nearest view %.1f m (mean); %zu views\n", e, id, n, c[0], c[1], c[2], c[3],
                    n ? double(c[4]) / n : 0.0, origins.size());
      }
    }
    const auto tp = Clock::now();
    auto out = pipeline::RunProcess(prior, x.input, pp);
    const double process_s = Since(tp);
    Row r;
    if (out.ok()) {
      mapkeep_map = out->lifelong_map;
      r = Measure("mapkeep", mapkeep_map, truth);
      const eval::AlignResult a = eval::EvaluateAlignment(out->report.T_map_session, x.sim.T_map_session);
      char buf[160];
      std::snprintf(buf, sizeof buf, "accepted, %.3f m / %.3f deg, %.0f s", a.translation_error_m,
                    a.rotation_error_deg, process_s);
      r.align = buf;
      // HB_DIAG_ERRAT=x,y,z: where the session's registration puts a map point off its true place.
      if (const char* ea = std::getenv("HB_DIAG_ERRAT")) {
        Eigen::Vector3d q = Eigen::Vector3d::Zero();
        std::sscanf(ea, "%lf,%lf,%lf", &q.x(), &q.y(), &q.z());
        const Eigen::Vector3d d = out->report.T_map_session * (x.sim.T_map_session.inverse() * q) - q;
        std::printf("DIAG errat s%d (%.1f %.1f %.1f): %.3f %.3f %.3f\n", e, q.x(), q.y(), q.z(), d.x(), d.y(), d.z());
        const Isometry3d E = out->report.T_map_session * x.sim.T_map_session.inverse();
        const Eigen::Matrix2d A = E.linear().topLeftCorner<2, 2>() - Eigen::Matrix2d::Identity();
        const Eigen::Vector2d piv = -A.fullPivLu().solve(E.translation().head<2>());
        const Eigen::AngleAxisd aa(E.linear());
        Eigen::Vector3d traj = Eigen::Vector3d::Zero();
        for (const auto& T : x.input.T_frame_scan) traj += (out->report.T_map_session * T).translation();
        if (!x.input.T_frame_scan.empty()) traj /= static_cast<double>(x.input.T_frame_scan.size());
        const Eigen::Vector3d so = out->report.T_map_session.translation();
        std::printf("DIAG errat s%d yaw %.4f deg axis (%.2f %.2f %.2f) angle %.4f deg; t (%.3f %.3f %.3f) pivot (%.1f %.1f); "
                    "session origin (%.1f %.1f) trajectory mean (%.1f %.1f); error at the trajectory mean %.3f\n", e,
                    std::atan2(E.linear()(1, 0), E.linear()(0, 0)) * 180 / M_PI, aa.axis().x(), aa.axis().y(), aa.axis().z(),
                    aa.angle() * 180 / M_PI, E.translation().x(), E.translation().y(), E.translation().z(), piv.x(), piv.y(),
                    so.x(), so.y(), traj.x(), traj.y(), ((E * traj) - traj).head<2>().norm());
      }
      if (auto d = eval::EvaluateDeltaMap(out->delta_map, truth.change, truth.change_all, {.tau_m = 0.2f}); d.ok())
        r.delta = *d;
      if (auto d = eval::EvaluateDeltaMap(out->delta_map, truth.change_all, {.tau_m = 0.2f}); d.ok())
        r.recall_all_added = d->recall_added;
      if (std::getenv("HB_DIAG")) Diagnose(*world, ep, e, *out);
      if (std::getenv("HB_DIAG_ADDED")) DiagnoseAdded(*world, truth, e, *out);
      if (std::getenv("HB_DIAG_REMOVED")) DiagnoseRemoved(*world, truth, e, *out, x);
      if (std::getenv("HB_DIAG_DELTA")) {
        // Session 1's prior is epoch 0's session of scans: its own sight lines, as the job built them.
        Result<change::ScanViews> own = e == 1 ? pipeline::ViewsOfScans(prior.cloud, prior.T_frame_scan, pp)
                                               : Result<change::ScanViews>(change::ScanViews{});
        DiagnoseDelta(ep, truth, e, *out, e == 1 ? (own.ok() ? &*own : nullptr) : pp.prior_sight_lines);
      }
      if (std::getenv("HB_DIAG_PERSIST")) DiagnosePersistent(*world, ep, e, *out);
      if (std::getenv("HB_DIAG_GHOST")) DiagnoseGhost(*world, ep, truth, e, *out);
      if (std::getenv("HB_DIAG_UNOBS")) DiagnoseUnobserved(*world, ep, x, truth, e, *out, prior.cloud);
      prior = pipeline::MapInputFromCloud(out->lifelong_map, "lifelong");
      prior.start_time_s = x.input.start_time_s;
      history = std::move(next);
      have_history = true;
      if (Status st = sight_lines.AppendThinned(std::move(out->sight_lines), pp.sight_line_spacing_m); !st.ok())
        std::fprintf(stderr, "sight lines: %s\n", st.ToString().c_str());
    } else {
      // Rejected: the map stays as it was (mapkeepd commits nothing).
      r = Measure("mapkeep", mapkeep_map, truth);
      r.align = "REJECTED: " + out.status().message();
    }
    auto cell = [](double v) {
      char b[32];
      std::snprintf(b, sizeof b, "%.3f", v);
      return std::string(b);
    };
    auto print = [&](const Row& row) {
      std::printf("| %d | %s | %s | %s / %s | %s | %s | %s | %s | %s | %s | %s | %zu |\n", e, row.method.c_str(),
                  cell(row.residue).c_str(), cell(row.parked).c_str(), cell(row.moving).c_str(), cell(row.ghost).c_str(),
                  (cell(row.coverage) + " (" + cell(row.coverage_wide) + ")").c_str(), cell(row.removed).c_str(),
                  cell(row.unobserved).c_str(),
                  (cell(row.persistent) + " (" +
                   (row.persistent_seen_twice < 0 ? std::string("none") : cell(row.persistent_seen_twice)) + ")").c_str(),
                  row.delta ? (cell(row.delta->precision) + " / " + cell(row.delta->recall_added) + " (" +
                               cell(row.recall_all_added) + ")").c_str() : "",
                  row.align.c_str(), row.points);
    };
    print(r);
    if (r.change && r.change->has_confusion) {
      std::ostringstream c;
      c << "session " << e << " (rows truth, columns predicted: unknown prev new co obs emg):";
      for (int tr = 1; tr < kNumChangeClasses; ++tr) {
        c << " " << ChangeClassName(static_cast<ChangeClass>(tr)) << " [";
        for (int p = 0; p < kNumChangeClasses; ++p) c << (p ? " " : "") << r.change->confusion[tr][p];
        c << "]";
      }
      c << "; accuracy " << cell(r.change->accuracy);
      if (r.delta)
        c << "; delta " << r.delta->delta_points << " points: emerging " << r.delta->emerging_points << " ("
          << r.delta->emerging_true << " near added), obsolete " << r.delta->obsolete_points << " ("
          << r.delta->obsolete_true << " near removed), removed recall " << cell(r.delta->recall_removed)
          << ", observable added samples " << r.delta->added_samples;
      confusion_lines.push_back(c.str());
    }
    bench::ObservedRegion region;
    for (const auto& p : x.sim.SensorPositionsMap()) region.sensor_positions.push_back(p.cast<float>());
    for (int b = 0; b < 4; ++b) {
      bench::BaselineOutput bo;
      if (b == 0) bo = bench::UnionBaseline(base_map[b], x.cloud_map);
      if (b == 1) bo = bench::ReplaceBaseline(base_map[b], x.cloud_map);
      if (b == 2) bo = bench::SetDifferenceBaseline(base_map[b], x.cloud_map, region);
      if (b == 3) bo = bench::RayCarvingBaseline(base_map[b], x.cloud_map, x.origins);
      base_map[b] = std::move(bo.map);
      print(Measure(names[b], base_map[b], truth));
    }
    std::fflush(stdout);
  }
  std::printf("\nChange classes of mapkeep's lifelong map against the truth (points):\n\n");
  for (const auto& l : confusion_lines) std::printf("- %s\n", l.c_str());
  std::printf("\nrun time %.0f s\n", Since(t0));
  return 0;
}

}  // namespace
}  // namespace mapkeep

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  using namespace mapkeep;
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--quick") {
      o.seeds = {101};
      o.sensors = {"vlp32c"};
      o.scans = 16;
      o.azimuth_deg = 0.8;
    } else if (a == "--preset") {
      auto p = sim::ParseSitePreset(next());
      if (!p.ok()) return std::fprintf(stderr, "%s\n", p.status().message().c_str()), 2;
      o.preset = *p;
    } else if (a == "--seeds") {
      o.seeds.clear();
      for (const auto& s : Split(next())) o.seeds.push_back(std::strtoull(s.c_str(), nullptr, 10));
    } else if (a == "--sensors") {
      o.sensors = Split(next());
    } else if (a == "--labels") {
      const std::string v = next();
      if (v == "both") o.labels = {true, false};
      else if (v == "yes") o.labels = {true};
      else if (v == "no") o.labels = {false};
      else return std::fprintf(stderr, "--labels: expected both, yes or no, got '%s'\n", v.c_str()), 2;
    } else if (a == "--scans") {
      o.scans = std::atoi(next().c_str());
    } else if (a == "--spacing") {
      o.spacing_m = std::atof(next().c_str());
    } else if (a == "--azimuth") {
      o.azimuth_deg = std::atof(next().c_str());
    } else if (a == "--guess-sigma") {
      const std::string v = next();
      const size_t comma = v.find(',');
      o.guess_sigma_m = std::atof(v.substr(0, comma).c_str());
      o.guess_sigma_deg = comma == std::string::npos ? 3.0 * o.guess_sigma_m : std::atof(v.substr(comma + 1).c_str());
    } else {
      std::fprintf(stderr,
                   "usage: heldout_bench [--quick] [--preset town] [--seeds 101,...] [--sensors vlp32c,hdl64e] "
                   "[--labels both|yes|no] [--scans N] [--spacing M] [--azimuth DEG] [--guess-sigma M,DEG]\n");
      return 2;
    }
  }
  if (o.scans < 2 || o.spacing_m <= 0 || o.azimuth_deg <= 0 || o.guess_sigma_m < 0 || o.guess_sigma_deg < 0)
    return std::fprintf(stderr, "--scans must be >= 2, --spacing and --azimuth > 0, --guess-sigma >= 0\n"), 2;
  std::printf("\n## Held-out worlds (issue 21)\n");
  int rc = 0;
  for (uint64_t seed : o.seeds)
    for (const auto& sensor : o.sensors)
      for (bool labels : o.labels) rc |= Run(o, seed, sensor, labels);
  return rc;
}
