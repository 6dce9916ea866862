// persistence_bench [--quick] [--preset block|campus] [--epochs K] [--scans N] [--seed S] [--config 0|1|2] [--ours-only]
//                   [--overlap-distance M] [--same-overlap X] [--plane-radius M] [--min-shift M]
//                   [--shift-chi2 X] [--shift-constraints N]        (the identity test, PersistenceParams)
//                   [--pass-ratio X] [--ray-clearance M]   (in-session free space)
//
// Runs the persistence stage (core/persistence) epoch after epoch on a simulated site (core/sim)
// as the pipeline would: the prior of epoch e is the lifelong map so far (static prior + static
// session maps, 0.1 m voxels, labels kept) and the history holds the evidence of every earlier
// session. Alignment is taken as perfect (true T_map_session), so the figures isolate persistence.
// For each label-noise setting it prints, per epoch: points, clusters, SA / QA / DA on the
// session's points (METRICS.md §3, exact per-point masks, and eval::EvaluateStates with
// r_keep = 0.1 m against the static session map), the share of persistent vehicle-class objects
// (static by truth) kept, next to the baselines (naive "delete every vehicle-class point",
// geometry-only = in-session free space without labels, ours without history), and the stage
// times (clustering + observations + inference). --ours-only skips the two baselines (their
// columns then read 0/0); PERSISTENCE_BENCH_DIAG=1|2 prints per-object verdicts by category to
// stderr (2: every wrong one with its cluster's evidence), PERSISTENCE_BENCH_SHAPES=1 the surface
// agreement, point-to-point displacement and point-to-plane motion (shift, significance) of
// every pair of sightings within 1 m (same / moved / other); PERSISTENCE_BENCH_DEBUG=1 the
// static points lost by removal reason and true class, and by kind (LOSTBY: structure, movable
// object seen in an earlier session, first sighting), and the dynamic points kept by class,
// height above the ground and cluster verdict (DYNKEPT).
//
// Recipe: cmake -S . -B build-bench -G Ninja -DCMAKE_BUILD_TYPE=Release -DMAPKEEP_BUILD_BENCH=ON
//         cmake --build build-bench --target persistence_bench
//         build-bench/tests/bench/persistence_bench            (campus, 4 epochs)
//         build-bench/tests/bench/persistence_bench --quick    (block, 4 epochs)

#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "core/common/allocator.h"
#include "core/common/kdtree.h"
#include "core/common/semantic.h"
#include "core/common/voxel_hash.h"
#include "core/eval/metrics.h"
#include "core/persistence/persistence.h"
#include "core/sim/simulator.h"

namespace {

using namespace mapkeep;
namespace sem = semantic;
namespace per = persistence;

constexpr double kDay = 86400.0;

bool IsVehicle(uint16_t c) {
  return c == sem::kCar || c == sem::kTruck || c == sem::kBus || c == sem::kOtherVehicle || c == sem::kMotorcycle ||
         c == sem::kBicycle;
}

struct Score {
  size_t n[3] = {0, 0, 0}, good[3] = {0, 0, 0};
  size_t veh_total = 0, veh_kept = 0;  // persistent vehicle-class objects
  size_t veh_seen_total = 0, veh_seen_kept = 0;  // ... of them seen (>= 30 points) in an earlier session
  void Add(const Score& o) {
    for (int i = 0; i < 3; ++i) { n[i] += o.n[i]; good[i] += o.good[i]; }
    veh_total += o.veh_total;
    veh_kept += o.veh_kept;
    veh_seen_total += o.veh_seen_total;
    veh_seen_kept += o.veh_seen_kept;
  }
  double R(int s) const { return n[s] ? static_cast<double>(good[s]) / n[s] : 1.0; }
  double Veh() const { return veh_total ? static_cast<double>(veh_kept) / veh_total : 1.0; }
};

// Exact per-point scoring plus persistent vehicles (>= 30 session points, kept when >= half kept).
Score ScoreMask(const std::vector<uint8_t>& state, const std::vector<uint32_t>& instance,
                const std::vector<uint8_t>& keep, const sim::World& world, int epoch,
                const std::map<uint32_t, int>& seen_before) {
  Score s;
  std::map<uint32_t, std::pair<size_t, size_t>> per_obj;
  for (size_t i = 0; i < state.size(); ++i) {
    if (state[i] > 2) continue;
    ++s.n[state[i]];
    s.good[state[i]] += state[i] == 0 ? keep[i] : !keep[i];
    if (state[i] == 0 && instance[i] != 0) {
      auto& po = per_obj[instance[i]];
      ++po.first;
      po.second += keep[i];
    }
  }
  for (const auto& [id, cnt] : per_obj) {
    const sim::Object* o = world.FindObject(id);
    if (!o || !IsVehicle(o->semantic_class) || o->state[epoch] != sim::State::kStatic || cnt.first < 30) continue;
    ++s.veh_total;
    s.veh_kept += 2 * cnt.second >= cnt.first;
    if (auto it = seen_before.find(id); it != seen_before.end() && it->second > 0) {
      ++s.veh_seen_total;
      s.veh_seen_kept += 2 * cnt.second >= cnt.first;
    }
  }
  return s;
}

struct Config {
  const char* name;
  double label_noise, object_confusion;
  bool labels = true;  // false: the sessions' labels are removed (label-free operation)
};

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  sim::SitePreset preset = sim::SitePreset::kCampus;
  int epochs = 4, scans = -1;
  uint64_t seed = 1;
  int only_config = -1;
  bool ours_only = false;
  per::PersistenceParams identity;  // --overlap-distance, --same-overlap, --plane-radius
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--ours-only")) { ours_only = true; continue; }
    if (!std::strcmp(argv[i], "--config") && i + 1 < argc) { only_config = std::atoi(argv[++i]); continue; }
    if (!std::strcmp(argv[i], "--quick")) preset = sim::SitePreset::kBlock;
    else if (!std::strcmp(argv[i], "--preset") && i + 1 < argc) {
      auto p = sim::ParseSitePreset(argv[++i]);
      if (!p.ok()) { std::fprintf(stderr, "%s\n", p.status().ToString().c_str()); return 2; }
      preset = *p;
    } else if (!std::strcmp(argv[i], "--epochs") && i + 1 < argc) epochs = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--scans") && i + 1 < argc) scans = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--seed") && i + 1 < argc) seed = std::strtoull(argv[++i], nullptr, 10);
    else if (!std::strcmp(argv[i], "--overlap-distance") && i + 1 < argc) identity.overlap_distance_m = std::strtof(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--same-overlap") && i + 1 < argc) identity.same_object_overlap = std::strtod(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--plane-radius") && i + 1 < argc) identity.surface_plane_radius_m = std::strtof(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--min-shift") && i + 1 < argc) identity.min_object_shift_m = std::strtod(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--shift-chi2") && i + 1 < argc) identity.shift_significance_chi2 = std::strtod(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--shift-constraints") && i + 1 < argc) identity.min_shift_constraints = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--pass-ratio") && i + 1 < argc) identity.dynamic_pass_ratio = std::strtod(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--ray-clearance") && i + 1 < argc) identity.ray_clearance_m = std::strtof(argv[++i], nullptr);
  }
  std::printf("Identity test: overlap_distance_m %.3f, same_object_overlap %.3f, surface_plane_radius_m %.2f\n\n",
              identity.overlap_distance_m, identity.same_object_overlap, identity.surface_plane_radius_m);
  if (scans < 0) scans = preset == sim::SitePreset::kBlock ? 30 : 60;

  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = seed;
  wp.num_epochs = epochs;
  auto world_r = sim::GenerateWorld(wp);
  if (!world_r.ok()) { std::fprintf(stderr, "%s\n", world_r.status().ToString().c_str()); return 1; }
  const sim::World& world = *world_r;
  sim::LidarParams lidar;

  std::printf("## persistence (core/persistence)\n\n");
  std::printf("Site `%s`, seed %llu, %d epochs %.0f days apart, %d scans per session, %d-beam LiDAR; "
              "alignment = truth. Prior of epoch e = lifelong map of epochs < e; history = every earlier "
              "session. SA/QA/DA: exact per-point masks on the session's points; `SA@0.1` etc.: "
              "eval::EvaluateStates (r_keep 0.1 m vs the static session map). `veh`: persistent "
              "vehicle-class objects (static by truth, >= 30 points) kept.\n\n",
              sim::SitePresetName(preset), static_cast<unsigned long long>(seed), epochs,
              wp.days_between_epochs, scans, lidar.beams);

  const Config configs[] = {{"5% label noise", 0.05, 0.0},
                            {"15% label noise + 15% objects confused", 0.15, 0.15},
                            {"no labels", 0.0, 0.0, false}};
  for (const Config& cfg : configs) {
    if (only_config >= 0 && &cfg - configs != only_config) continue;
    std::printf("### %s\n\n", cfg.name);
    std::printf("| epoch | points | clusters P/S | SA | QA | DA | SA@0.1 | QA@0.1 | DA@0.1 | veh ours | veh no-history | veh naive | veh geometry | geometry SA/QA/DA | naive SA/QA/DA | cluster+obs+infer s | dynamic s | ours CPU s |\n");
    std::printf("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    per::PersistenceHistory history;
    PointCloud lifelong, lifelong_nohist;
    if (cfg.labels) lifelong.AddFields(Field::kLabel | Field::kConfidence);
    lifelong_nohist = lifelong;
    Score total, total_nohist, total_naive, total_geo;
    std::map<uint32_t, int> seen_before;
    struct PastShape { uint32_t id; int epoch; Eigen::Vector3f centroid; std::vector<Eigen::Vector3f> pts; };
    std::vector<PastShape> shapes;  // instance -> earlier sessions with >= 30 points of it
    for (int e = 0; e < epochs; ++e) {
      sim::SessionParams sp;
      sp.epoch = e;
      sp.seed = 1000 + 17 * e + static_cast<uint64_t>(cfg.label_noise * 100);
      sp.num_scans = scans;
      sp.label_noise = cfg.label_noise;
      sp.object_confusion = cfg.object_confusion;
      auto ses_r = sim::SimulateSession(world, sp, lidar);
      if (!ses_r.ok()) { std::fprintf(stderr, "%s\n", ses_r.status().ToString().c_str()); return 1; }
      const sim::SimSession& ses = *ses_r;
      std::vector<uint8_t> states;
      PointCloud map = sim::SessionCloudMap(ses, &states);
      map.scan_index.clear();
      for (size_t s = 0; s < ses.scans.size(); ++s) map.scan_index.insert(map.scan_index.end(), ses.scans[s].size(), static_cast<uint32_t>(s));
      std::vector<Isometry3d> T_map_scan;
      for (const auto& T : ses.T_session_scan_true) T_map_scan.push_back(ses.T_map_session * T);
      const double t_session = e * wp.days_between_epochs * kDay;

      // Label-free: the session as a robot without a segmentation network uploads it (the
      // labelled copy stays for the naive baseline and the diagnostics).
      PointCloud unlabelled;
      if (!cfg.labels) {
        unlabelled = map;
        unlabelled.RemoveFields(Field::kLabel | Field::kConfidence);
      }
      per::PersistenceInput in;
      in.prior_map = &lifelong;
      in.prior_time_s = (e - 1) * wp.days_between_epochs * kDay;
      in.session_map = cfg.labels ? &map : &unlabelled;
      in.T_map_scan = T_map_scan;
      in.scan_times_s = ses.times_s;
      in.session_start_s = t_session;
      in.history = &history;
      per::PersistenceParams params = identity;
      const std::clock_t cpu0 = std::clock();
      auto r = per::RunPersistence(in, params);
      const double cpu_s = static_cast<double>(std::clock() - cpu0) / CLOCKS_PER_SEC;
      if (!r.ok()) { std::fprintf(stderr, "%s\n", r.status().ToString().c_str()); return 1; }
      // Ours without history (its own lifelong map).
      PointCloud empty_session;
      empty_session.AddFields(static_cast<FieldMask>(Field::kScanIndex));
      per::PersistenceInput in_nh = in;
      in_nh.prior_map = &lifelong_nohist;
      in_nh.history = nullptr;
      if (ours_only) in_nh.session_map = &empty_session;
      auto rn = per::RunPersistence(in_nh, params);
      if (!rn.ok()) { std::fprintf(stderr, "%s\n", rn.status().ToString().c_str()); return 1; }
      // Geometry-only: no labels, no confidences -> in-session free space only.
      PointCloud geo_map = map;
      geo_map.RemoveFields(Field::kLabel | Field::kConfidence);
      PointCloud empty_prior;
      // What a user without labels had before label-free objects: in-session free space only.
      per::PersistenceParams params_geo = params;
      params_geo.geometric_objects = false;
      per::PersistenceInput in_geo = in;
      in_geo.session_map = &geo_map;
      in_geo.prior_map = &empty_prior;
      in_geo.history = nullptr;
      if (ours_only) in_geo.session_map = &empty_session;
      auto rg = per::RunPersistence(in_geo, params_geo);
      if (!rg.ok()) { std::fprintf(stderr, "%s\n", rg.status().ToString().c_str()); return 1; }
      // Naive: delete every vehicle-class (and every movable-class) point.
      std::vector<uint8_t> naive(map.size());
      for (size_t i = 0; i < map.size(); ++i) naive[i] = !sem::IsMovableClass(map.label[i]);

      if (std::getenv("PERSISTENCE_BENCH_DEBUG")) {
        std::vector<uint16_t> truth;
        for (const auto& t : ses.true_labels) truth.insert(truth.end(), t.begin(), t.end());
        // One pass: static points lost by (reason, class) and by (reason, kind); quasi-static and
        // dynamic points kept by (state, class); dynamic points kept by class, height, cluster.
        std::map<std::pair<int, int>, size_t> lost, missed;
        std::map<std::pair<int, std::string>, size_t> lost_by;
        std::map<std::string, size_t> dyn_kept;
        for (size_t i = 0; i < map.size(); ++i) {
          if (states[i] == 0 && !r->session_keep[i]) {
            ++lost[{r->session_reason[i], truth[i]}];
            std::string g = "structure";
            if (map.instance[i] != 0) {
              const sim::Object* o = world.FindObject(map.instance[i]);
              if (o && sem::IsMovableClass(o->semantic_class)) {
                auto it = seen_before.find(map.instance[i]);
                g = it != seen_before.end() && it->second > 0 ? "movable seen" : "movable first";
              }
            }
            ++lost_by[{r->session_reason[i], g}];
          }
          if (states[i] == 0 || !r->session_keep[i]) continue;
          ++missed[{states[i], truth[i]}];
          if (states[i] == 1) {
            const int c = r->session_cluster[i];
            char key[128];
            std::snprintf(key, sizeof key, "quasi %s %s", sem::ClassName(truth[i]),
                          c < 0 ? "nocluster" : (r->clusters[c].mpe_state == 1 ? "keptcluster" : "remcluster"));
            ++dyn_kept[key];
          }
          if (states[i] != 2) continue;
          const double hz = map.points[i].z() - world.GroundHeight(map.points[i].x(), map.points[i].y());
          const int c = r->session_cluster[i];
          char key[128];
          std::snprintf(key, sizeof key, "%s h%.1f %s", sem::ClassName(truth[i]), std::min(2.0, std::floor(hz / 0.2) * 0.2),
                        c < 0 ? "nocluster" : (r->clusters[c].mpe_state == 1 ? "keptcluster" : "remcluster"));
          ++dyn_kept[key];
        }
        for (const auto& [k, n] : dyn_kept) std::fprintf(stderr, "  DYNKEPT e%d %s: %zu\n", e, k.c_str(), n);
        for (const auto& [k, n] : lost_by) std::fprintf(stderr, "  LOSTBY e%d %s %s: %zu\n", e, per::RemovalReasonName(static_cast<per::RemovalReason>(k.first)), k.second.c_str(), n);
        for (const auto& [k, n] : lost) std::fprintf(stderr, "  static lost: reason %s class %s: %zu\n", per::RemovalReasonName(static_cast<per::RemovalReason>(k.first)), sem::ClassName(k.second), n);
        for (const auto& [k, n] : missed) std::fprintf(stderr, "  kept state %d class %s: %zu\n", k.first, sem::ClassName(k.second), n);
      }
      if (std::getenv("PERSISTENCE_BENCH_DIAG")) {
        // Per object of a movable class with >= 30 points: state, sessions it was seen in before
        // (>= 30 points), kept share, and the session cluster's evidence.
        std::map<uint32_t, std::vector<uint32_t>> pts_of;
        for (size_t i = 0; i < map.size(); ++i)
          if (map.instance[i] != 0) pts_of[map.instance[i]].push_back(static_cast<uint32_t>(i));
        std::map<std::string, std::pair<size_t, size_t>> cat;  // category -> (objects, objects right)
        for (const auto& [id, idx] : pts_of) {
          const sim::Object* o = world.FindObject(id);
          if (!o || !sem::IsMovableClass(o->semantic_class) || idx.size() < 30) continue;
          size_t kept = 0;
          std::map<int, size_t> cl;
          size_t kept_unclustered = 0, dyn_removed = 0;
          for (uint32_t i : idx) {
            kept += r->session_keep[i];
            ++cl[r->session_cluster[i]];
            kept_unclustered += r->session_keep[i] && r->session_cluster[i] < 0;
            dyn_removed += r->session_reason[i] == 1;
          }
          const int st = static_cast<int>(o->state[e]);
          const int seen = seen_before[id];
          const bool right = st == 0 ? 2 * kept >= idx.size() : 2 * kept < idx.size();
          std::string key = std::string(st == 0 ? "static " : st == 1 ? "quasi " : "dynamic ") +
                            (IsVehicle(o->semantic_class) ? "vehicle" : sem::ClassName(o->semantic_class)) +
                            (st == 1 ? (o->note.rfind("moved", 0) == 0 ? " moved" : " other") : "") +
                            " seen_before=" + std::to_string(std::min(seen, 2));
          auto& c = cat[key];
          ++c.first;
          c.second += right;
          if (!right && std::getenv("PERSISTENCE_BENCH_DIAG")[0] == '2') {
            int best = -1;
            size_t bn = 0;
            for (const auto& [k, n] : cl) if (k >= 0 && n > bn) { bn = n; best = k; }
            std::fprintf(stderr, "    wrong: obj %u %s %s state %d seen %d pts %zu kept %zu (unclustered %zu, free-space removed %zu) cluster %d", id, sem::ClassName(o->semantic_class), o->note.c_str(), st, seen, idx.size(), kept, kept_unclustered, dyn_removed, best);
            if (best >= 0) {
              const auto& rc = r->clusters[best];
              std::fprintf(stderr, " at %.2f %.2f", rc.centroid_m.x(), rc.centroid_m.y());
              std::fprintf(stderr, " [cls %s n %zu post %.3f assoc %d ov %.2f hist %d hits %d pass %d none %d obs:", sem::ClassName(rc.semantic_class), rc.num_points, rc.posterior, rc.associated, rc.overlap, rc.history_entries, rc.scan_hits, rc.scan_passes, rc.scan_none);
              for (const auto& ob : rc.observations) std::fprintf(stderr, " %.0fd:%d/%.2f", ob.time_s / kDay, ob.z, ob.p_false);
              std::fprintf(stderr, "]");
            }
            std::fprintf(stderr, "\n");
          }
        }
        for (const auto& [k, c] : cat) std::fprintf(stderr, "  epoch %d %-40s objects %3zu right %3zu\n", e, k.c_str(), c.first, c.second);
        if (std::getenv("PERSISTENCE_BENCH_SHAPES")) {
          // Surface agreement between an object's points now and every earlier sighting within
          // 1 m (xy): same object unmoved, same object moved, another object.
          for (const auto& [id, idx] : pts_of) {
            const sim::Object* o = world.FindObject(id);
            if (!o || !sem::IsMovableClass(o->semantic_class) || idx.size() < 30 || o->moving()) continue;
            PointCloud cur;
            for (uint32_t i : idx) cur.points.push_back(map.points[i]);
            cur = VoxelDownsample(cur, 0.1f);
            Eigen::Vector3f cen = Eigen::Vector3f::Zero();
            for (const auto& q : cur.points) cen += q;
            cen /= static_cast<float>(cur.size());
            KdTree3f tc(cur.points);
            for (const auto& past : shapes) {
              if ((past.centroid - cen).head<2>().norm() > 1.0f) continue;
              KdTree3f tp(past.pts);
              auto share = [](const KdTree3f& t, const std::vector<Eigen::Vector3f>& q, float d) {
                size_t n = 0;
                for (const auto& x : q) n += t.AnyWithin(x, d);
                return static_cast<double>(n) / std::max<size_t>(1, q.size());
              };
              const char* kind = past.id != id ? "other" : (o->T_map_object[past.epoch].translation() - o->T_map_object[e].translation()).norm() > 1e-3 || (o->T_map_object[past.epoch].linear() - o->T_map_object[e].linear()).norm() > 1e-6 ? "moved" : "same";
              std::fprintf(stderr, "SHAPE %s e%d<-e%d n %zu/%zu a15 %.3f b15 %.3f a05 %.3f b05 %.3f a08 %.3f b08 %.3f icp %.3f icp2 %.3f pl %.3f pl2 %.3f sig %.1f sig2 %.1f pa05 %.3f pb05 %.3f pa03 %.3f pb03 %.3f\n", kind, e, past.epoch, cur.size(), past.pts.size(),
                           share(tc, past.pts, 0.15f), share(tp, cur.points, 0.15f), share(tc, past.pts, 0.05f), share(tp, cur.points, 0.05f), share(tc, past.pts, 0.08f), share(tp, cur.points, 0.08f),
                           per::SurfaceDisplacement(past.pts, cur.points), per::SurfaceDisplacement(cur.points, past.pts), per::EstimateSurfaceMotion(past.pts, cur.points).shift_m, per::EstimateSurfaceMotion(cur.points, past.pts).shift_m, per::EstimateSurfaceMotion(past.pts, cur.points).significance, per::EstimateSurfaceMotion(cur.points, past.pts).significance,
                           per::SurfaceAgreement(past.pts, cur.points, tc, 0.05f, 0.3f), per::SurfaceAgreement(cur.points, past.pts, tp, 0.05f, 0.3f),
                           per::SurfaceAgreement(past.pts, cur.points, tc, 0.03f, 0.3f), per::SurfaceAgreement(cur.points, past.pts, tp, 0.03f, 0.3f));
            }
          }
          for (const auto& [id, idx] : pts_of) {
            const sim::Object* o = world.FindObject(id);
            if (!o || !sem::IsMovableClass(o->semantic_class) || idx.size() < 30 || o->moving()) continue;
            PointCloud cur;
            for (uint32_t i : idx) cur.points.push_back(map.points[i]);
            cur = VoxelDownsample(cur, 0.1f);
            Eigen::Vector3f cen = Eigen::Vector3f::Zero();
            for (const auto& q : cur.points) cen += q;
            cen /= static_cast<float>(cur.size());
            shapes.push_back({id, e, cen, cur.points});
          }
        }
      }
      const Score s = ScoreMask(states, map.instance, r->session_keep, world, e, seen_before);
      const Score sn = ours_only ? Score{} : ScoreMask(states, map.instance, rn->session_keep, world, e, seen_before);
      const Score sg = ours_only ? Score{} : ScoreMask(states, map.instance, rg->session_keep, world, e, seen_before);
      const Score sv = ScoreMask(states, map.instance, naive, world, e, seen_before);
      auto ev = eval::EvaluateStates(map.points, states, r->static_session.points, {});
      size_t prior_clusters = 0;
      for (const auto& c : r->clusters) prior_clusters += c.in_prior;
      std::printf("| %d | %zu | %zu/%zu | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %zu/%zu | %zu/%zu | %zu/%zu | %zu/%zu | %.3f/%.3f/%.3f | %.3f/%.3f/%.3f | %.2f+%.2f+%.3f | %.2f | %.1f |\n",
                  e, map.size(), prior_clusters, r->clusters.size() - prior_clusters, s.R(0), s.R(1), s.R(2),
                  ev.ok() ? ev->sa : -1.0, ev.ok() ? ev->qa : -1.0, ev.ok() ? ev->da : -1.0, s.veh_kept, s.veh_total,
                  sn.veh_kept, sn.veh_total, sv.veh_kept, sv.veh_total, sg.veh_kept, sg.veh_total, sg.R(0), sg.R(1),
                  sg.R(2), sv.R(0), sv.R(1), sv.R(2), r->time_clustering_s, r->time_observations_s,
                  r->time_inference_s, r->time_dynamic_s, cpu_s);
      std::fflush(stdout);
      if (e >= 1) {
        total.Add(s);
        total_nohist.Add(sn);
        total_naive.Add(sv);
        total_geo.Add(sg);
      }
      {
        std::map<uint32_t, size_t> count;
        for (uint32_t id : map.instance) if (id) ++count[id];
        for (const auto& [id, n] : count) if (n >= 30) ++seen_before[id];
      }
      // Next epoch's prior: the lifelong map (static prior + static session), and the history.
      per::UpdateHistory(in, *r, history);
      auto next = [](const PointCloud& a, PointCloud b) {
        b.RemoveFields(static_cast<FieldMask>(Field::kScanIndex) | Field::kInstance | Field::kIntensity);
        PointCloud all = a;
        all.Append(b);
        return VoxelDownsample(all, 0.1f);
      };
      lifelong = next(r->static_prior, r->static_session);
      lifelong_nohist = next(rn->static_prior, rn->static_session);
    }
    std::printf("\nEpochs 1..%d (with a prior): ours SA %.4f QA %.4f DA %.4f, persistent vehicles kept %zu/%zu = %.3f "
                "(of those seen in an earlier session: %zu/%zu = %.3f; first sightings: %zu, not static by the model's definition); "
                "without history %zu/%zu = %.3f (SA %.4f QA %.4f); naive %zu/%zu = %.3f (SA %.4f QA %.4f DA %.4f); "
                "geometry-only %zu/%zu = %.3f (SA %.4f QA %.4f DA %.4f).\n\n",
                epochs - 1, total.R(0), total.R(1), total.R(2), total.veh_kept, total.veh_total, total.Veh(),
                total.veh_seen_kept, total.veh_seen_total,
                total.veh_seen_total ? static_cast<double>(total.veh_seen_kept) / total.veh_seen_total : 1.0,
                total.veh_total - total.veh_seen_total,
                total_nohist.veh_kept, total_nohist.veh_total, total_nohist.Veh(), total_nohist.R(0), total_nohist.R(1),
                total_naive.veh_kept, total_naive.veh_total, total_naive.Veh(), total_naive.R(0), total_naive.R(1),
                total_naive.R(2), total_geo.veh_kept, total_geo.veh_total, total_geo.Veh(), total_geo.R(0), total_geo.R(1),
                total_geo.R(2));
    std::printf("Ours, exact counts (right / all points, epochs 1..%d): static %zu/%zu, quasi-static %zu/%zu, dynamic %zu/%zu.\n\n",
                epochs - 1, total.good[0], total.n[0], total.good[1], total.n[1], total.good[2], total.n[2]);
  }
  return 0;
}
