// Place recognition benchmark (issue 9): precision-recall and AUC per heading-difference bin
// (22.5 .. 337.5 deg, seed 002 Fig. 5-6) for the default polar-spectrum descriptor and a Scan
// Context baseline on simulated revisits; end-to-end location of sessions that start anywhere
// with no initial guess; descriptor size and per-keyframe time.
//
//   place_bench [--preset campus|block] [--seed N] [--sessions 50] [--quick]
// Prints a markdown report on stdout.

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/place/locate.h"
#include "core/sim/simulator.h"
#include "tests/bench/scan_context.h"

using namespace mapkeep;

namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

double RouteLength(const std::vector<Eigen::Vector2d>& r) {
  double L = 0;
  for (size_t i = 0; i < r.size(); ++i) L += (r[(i + 1) % r.size()] - r[i]).norm();
  return L;
}

struct Query {
  Eigen::Vector2d true_xy;
  double best_score;
  bool correct;
  bool has_true_place;
};

// Area under the precision-recall curve (queries sorted by score; trapezoids over recall).
double PrAuc(std::vector<Query> q, double* recall_at_1) {
  std::sort(q.begin(), q.end(), [](const Query& a, const Query& b) { return a.best_score < b.best_score; });
  size_t positives = 0;
  for (const auto& x : q) positives += x.has_true_place;
  if (positives == 0) return 0;
  double auc = 0, prev_r = 0, prev_p = 1;
  size_t tp = 0;
  for (size_t i = 0; i < q.size(); ++i) {
    tp += q[i].correct;
    const double r = static_cast<double>(tp) / positives, p = static_cast<double>(tp) / (i + 1);
    auc += (r - prev_r) * 0.5 * (p + prev_p);
    prev_r = r;
    prev_p = p;
  }
  if (recall_at_1) *recall_at_1 = static_cast<double>(tp) / positives;
  return auc;
}

}  // namespace

int main(int argc, char** argv) {
  std::string preset_name = "campus";
  uint64_t seed = 1;
  int sessions = 50;
  bool quick = false;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--preset") && i + 1 < argc) preset_name = argv[++i];
    else if (!std::strcmp(argv[i], "--seed") && i + 1 < argc) seed = std::stoull(argv[++i]);
    else if (!std::strcmp(argv[i], "--sessions") && i + 1 < argc) sessions = std::stoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--quick")) quick = true;
  }
  if (quick) {
    preset_name = "block";
    sessions = std::min(sessions, 10);
  }
  auto preset = sim::ParseSitePreset(preset_name);
  if (!preset.ok()) {
    std::fprintf(stderr, "%s\n", preset.status().ToString().c_str());
    return 2;
  }
  sim::WorldParams wp;
  wp.preset = *preset;
  wp.seed = seed;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return 1;
  const double route_len = RouteLength(world->route_xy_m);
  sim::LidarParams lidar;
  lidar.beams = 32;
  lidar.azimuth_resolution_deg = 0.8;

  // ---- prior map: a whole loop of epoch 0 ----
  double t0 = Now();
  sim::SessionParams sp0;
  sp0.epoch = 0;
  sp0.seed = seed * 13 + 5;
  sp0.route_start_m = 0;
  sp0.scan_spacing_m = 4.0;
  sp0.num_scans = static_cast<int>(route_len / sp0.scan_spacing_m);
  auto prior = sim::SimulateSession(*world, sp0, lidar);
  if (!prior.ok()) return 1;
  // The map holds the static world only (what a lifelong map keeps).
  std::vector<uint8_t> states;
  const PointCloud all = sim::SessionCloudMap(*prior, &states);
  for (auto& st : states) st = st == 0 ? 1 : 0;
  const PointCloud map = VoxelDownsample(all.Filter(states), 0.1f);
  const double t_sim = Now() - t0;
  t0 = Now();
  place::PlaceDbParams dbp;
  const place::PlaceDatabase db = place::PlaceDatabase::Build(map, dbp);
  const double t_db = Now() - t0;
  std::printf("# Place recognition benchmark (issue 9)\n\n");
  std::printf("World: preset %s, seed %llu, route %.0f m; prior map %zu points from %d scans (sim %.1f s); "
              "place database %zu places at %.0f m spacing, built in %.2f s (%.1f KB).\n\n",
              preset_name.c_str(), static_cast<unsigned long long>(seed), route_len, map.size(), sp0.num_scans,
              t_sim, db.places().size(), dbp.grid_spacing_m, t_db, db.Serialize().size() / 1024.0);

  // ---- revisits: an epoch-1 loop, a keyframe every 6 m, each rotated into 15 heading bins ----
  sim::SessionParams sp1;
  sp1.epoch = 1;
  sp1.seed = seed * 17 + 3;
  sp1.route_start_m = 2.0;
  sp1.scan_spacing_m = 1.5;
  sp1.num_scans = static_cast<int>((quick ? 0.5 : 1.0) * route_len / sp1.scan_spacing_m);
  sp1.write_initial_guess = false;
  auto revisit = sim::SimulateSession(*world, sp1, lidar);
  if (!revisit.ok()) return 1;
  place::DynamicOctreeMap dom(dbp.dom);
  const int kBins = 15;
  std::vector<std::vector<Query>> ours(kBins), sc(kBins);
  bench::ScanContextParams scp;
  scp.max_radius_m = dbp.dom.half_extent_m;
  // Scan Context of every database place, from the map points around it (map axes).
  std::vector<bench::ScanContext> db_sc(db.places().size());
  for (size_t j = 0; j < db.places().size(); ++j) {
    std::vector<Eigen::Vector3f> local;
    const Eigen::Vector3f c = db.places()[j].position_map.cast<float>();
    for (const auto& p : map.points)
      if ((p - c).head<2>().norm() < scp.max_radius_m) local.push_back(p - c);
    db_sc[j] = bench::MakeScanContext(local, scp);
  }
  double t_kf = 0;
  int n_kf = 0;
  double travel = 0;
  for (size_t i = 0; i < revisit->scans.size(); ++i) {
    const auto& T = revisit->T_session_scan[i];
    double tk = Now();
    if (i > 0) {
      const auto step = revisit->T_session_scan[i - 1].inverse() * T;
      dom.MotionUpdate(step, T);
      travel += step.translation().norm();
    }
    dom.Integrate(revisit->scans[i].points, T);
    if (i < 3 || travel < 6.0) {
      t_kf += Now() - tk;
      continue;
    }
    travel = 0;
    const Eigen::Isometry3d T_map_robot = revisit->T_map_session * revisit->T_session_scan_true[i];
    const Eigen::Vector2d xy = T_map_robot.translation().head<2>();
    const int true_place = db.Nearest(xy.x(), xy.y(), 5.0);
    for (int b = 0; b < kBins; ++b) {
      const double theta = (b + 1) * 22.5 * M_PI / 180.0;
      const Eigen::Isometry3d T_rot = T * MakeTransform(0, 0, 0, theta);
      const auto desc = place::ComputeDescriptor(dom.Project(T_rot), dbp.descriptor);
      if (b == 0) {
        t_kf += Now() - tk;
        ++n_kf;
      }
      int best = -1;
      float bd = 1e9f;
      for (size_t j = 0; j < db.places().size(); ++j) {
        const float d = place::DescriptorDistance(desc, db.places()[j].descriptor);
        if (d < bd) bd = d, best = static_cast<int>(j);
      }
      const bool ok = best >= 0 && (db.places()[best].position_map.head<2>() - xy).norm() < 5.0;
      ours[b].push_back({xy, bd, ok, true_place >= 0});
      // Scan Context on the raw scan, rotated the same way (sensor frame -> rotated frame).
      std::vector<Eigen::Vector3f> pts;
      const Eigen::Matrix3f Rz = Eigen::AngleAxisf(static_cast<float>(-theta), Eigen::Vector3f::UnitZ()).toRotationMatrix();
      const Eigen::Matrix3f R_grav = (T.linear() * place::YawOnly(T).linear().transpose()).cast<float>();
      for (const auto& p : revisit->scans[i].points) pts.push_back(Rz * (R_grav * p));
      const auto q = bench::MakeScanContext(pts, scp);
      int sbest = -1;
      float sd = 1e9f;
      for (size_t j = 0; j < db_sc.size(); ++j) {
        const float d = bench::ScanContextDistance(q, db_sc[j]);
        if (d < sd) sd = d, sbest = static_cast<int>(j);
      }
      const bool sok = sbest >= 0 && (db.places()[sbest].position_map.head<2>() - xy).norm() < 5.0;
      sc[b].push_back({xy, sd, sok, true_place >= 0});
    }
  }
  std::printf("## Precision-recall per heading difference (single keyframe, match within 5 m)\n\n");
  std::printf("%zu query keyframes (epoch 1 vs epoch-0 map), each rotated into every bin.\n\n", ours[0].size());
  std::printf("| heading diff (deg) | polar-spectrum AUC | recall@1 | Scan Context AUC | recall@1 |\n|---|---|---|---|---|\n");
  double mean_ours = 0, mean_sc = 0;
  for (int b = 0; b < kBins; ++b) {
    double r1 = 0, r2 = 0;
    const double a1 = PrAuc(ours[b], &r1), a2 = PrAuc(sc[b], &r2);
    mean_ours += a1 / kBins;
    mean_sc += a2 / kBins;
    std::printf("| %.1f | %.3f | %.3f | %.3f | %.3f |\n", (b + 1) * 22.5, a1, r1, a2, r2);
  }
  std::printf("| mean | %.3f | | %.3f | |\n\n", mean_ours, mean_sc);
  std::printf("Descriptor: %zu bytes (float32 spectrum; +%zu bytes polar grid for the heading). "
              "Per keyframe (DOM integrate + motion update + project + descriptor): %.1f ms.\n\n",
              db.places().empty() ? size_t{0} : db.places()[0].descriptor.CompactBytes(),
              db.places().empty() ? size_t{0} : db.places()[0].descriptor.polar.size(), 1e3 * t_kf / std::max(1, n_kf));

  // ---- end to end: sessions starting anywhere, no guess ----
  std::mt19937_64 rng(seed * 1000 + 7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  int success = 0, false_accept = 0, refused = 0;
  double t_place = 0, t_verify = 0;
  for (int s = 0; s < sessions; ++s) {
    sim::SessionParams sp;
    sp.epoch = 1;
    sp.seed = seed * 100000 + s;
    sp.route_start_m = u(rng) * route_len;
    sp.reverse = u(rng) < 0.5;
    sp.num_scans = 14;
    sp.scan_spacing_m = 1.5;
    sp.session_yaw_max_deg = 180.0;
    sp.session_shift_max_m = 20.0;
    sp.write_initial_guess = false;
    auto session = sim::SimulateSession(*world, sp, lidar);
    if (!session.ok()) return 1;
    auto r = place::LocateAndVerify(map, db, session->scans, session->T_session_scan);
    if (!r.ok()) return 1;
    t_place += r->place_time_s;
    t_verify += r->verify_time_s;
    if (!r->accepted()) {
      ++refused;
      continue;
    }
    const double dt = TranslationError(r->alignment()->T_map_session, session->T_map_session);
    const double dr = RotationErrorDeg(r->alignment()->T_map_session, session->T_map_session);
    if (dt < 0.2 && dr < 1.0) ++success;
    else ++false_accept;
  }
  // Sessions of another site: must all be refused.
  auto other = sim::GenerateWorld(sim::DifferentSiteParams(wp));
  int other_accepted = 0;
  const int other_sessions = sessions;
  for (int s = 0; s < other_sessions; ++s) {
    sim::SessionParams sp;
    sp.epoch = 0;
    sp.seed = seed * 200000 + s;
    sp.route_start_m = u(rng) * RouteLength(other->route_xy_m);
    sp.num_scans = 14;
    sp.scan_spacing_m = 1.5;
    auto session = sim::SimulateSession(*other, sp, lidar);
    if (!session.ok()) return 1;
    auto r = place::LocateAndVerify(map, db, session->scans, session->T_session_scan);
    if (r.ok() && r->accepted()) ++other_accepted;
  }
  std::printf("## End to end: no initial guess, any yaw, shift up to 20 m (14 scans, 1.5 m apart)\n\n");
  std::printf("| sessions | success (<0.2 m, <1 deg) | refused | false accept | other-site sessions accepted |\n|---|---|---|---|---|\n");
  std::printf("| %d | %d (%.0f%%) | %d | %d | %d of %d |\n\n", sessions, success, 100.0 * success / sessions, refused,
              false_accept, other_accepted, other_sessions);
  std::printf("Mean time per session: place recognition %.2f s, verification (GICP + gate) %.2f s.\n",
              t_place / sessions, t_verify / sessions);
  return 0;
}
