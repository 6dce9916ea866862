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
#include <ctime>
#include <random>
#include <string>
#include <vector>

#include "core/common/allocator.h"
#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/place/locate.h"
#include "core/sim/simulator.h"
#include "tests/bench/scan_context.h"

using namespace mapkeep;

namespace {

double ThreadCpu() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// Scan Context retrieval: the ring-key nearest entries that get the full distance (the
// authors' implementation uses 10).
constexpr int kScanContextCandidates = 10;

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
  mapkeep::TuneAllocator(argv);
  std::setvbuf(stdout, nullptr, _IOLBF, 0);
  std::string preset_name = "campus";
  uint64_t seed = 1;
  int sessions = 50;
  bool quick = false;
  bool verbose = false;
  bool skip_pr = false;
  int other_sessions = -1;
  int first_session = 0;
  place::LocateVerifyParams lvp;  // skip the first sessions (same random draws; for diagnosis)  // default: as many as sessions
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--preset") && i + 1 < argc) preset_name = argv[++i];
    else if (!std::strcmp(argv[i], "--seed") && i + 1 < argc) seed = std::stoull(argv[++i]);
    else if (!std::strcmp(argv[i], "--sessions") && i + 1 < argc) sessions = std::stoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--quick")) quick = true;
    else if (!std::strcmp(argv[i], "--verbose")) verbose = true;
    else if (!std::strcmp(argv[i], "--skip-pr")) skip_pr = true;
    else if (!std::strcmp(argv[i], "--refine-to-0.1")) lvp.refine_schedule_m = {0.5f, 0.25f, 0.1f};
    else if (!std::strcmp(argv[i], "--first-session") && i + 1 < argc) first_session = std::stoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--other-sessions") && i + 1 < argc) other_sessions = std::stoi(argv[++i]);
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
  sp1.num_scans = skip_pr ? 4 : static_cast<int>((quick ? 0.5 : 1.0) * route_len / sp1.scan_spacing_m);
  sp1.write_initial_guess = false;
  auto revisit = sim::SimulateSession(*world, sp1, lidar);
  if (!revisit.ok()) return 1;
  place::DynamicOctreeMap dom(dbp.dom);
  const int kBins = 15;
  std::vector<std::vector<Query>> ours(kBins), ours9(kBins), sc(kBins), sc_all(kBins);
  bench::ScanContextParams scp;
  scp.max_radius_m = dbp.dom.half_extent_m;
  // Scan Context of every database place, from the map points around it (map axes).
  std::vector<bench::ScanContext> db_sc(db.places().size());
  {
    // Map points bucketed in 10 m tiles so that each place reads only its neighbourhood.
    const double tile = 10.0;
    Eigen::AlignedBox3f box = map.Bounds();
    const int tnx = static_cast<int>((box.max().x() - box.min().x()) / tile) + 1;
    const int tny = static_cast<int>((box.max().y() - box.min().y()) / tile) + 1;
    std::vector<std::vector<uint32_t>> tiles(static_cast<size_t>(tnx) * tny);
    auto tile_of = [&](double x, double y, int* tx, int* ty) {
      *tx = std::clamp(static_cast<int>((x - box.min().x()) / tile), 0, tnx - 1);
      *ty = std::clamp(static_cast<int>((y - box.min().y()) / tile), 0, tny - 1);
    };
    for (size_t i = 0; i < map.size(); ++i) {
      int tx, ty;
      tile_of(map.points[i].x(), map.points[i].y(), &tx, &ty);
      tiles[static_cast<size_t>(ty) * tnx + tx].push_back(static_cast<uint32_t>(i));
    }
    for (size_t j = 0; j < db.places().size(); ++j) {
      std::vector<Eigen::Vector3f> local;
      const Eigen::Vector3f c = db.places()[j].position_map.cast<float>();
      int tx0, ty0, tx1, ty1;
      tile_of(c.x() - scp.max_radius_m, c.y() - scp.max_radius_m, &tx0, &ty0);
      tile_of(c.x() + scp.max_radius_m, c.y() + scp.max_radius_m, &tx1, &ty1);
      for (int ty = ty0; ty <= ty1; ++ty)
        for (int tx = tx0; tx <= tx1; ++tx)
          for (uint32_t i : tiles[static_cast<size_t>(ty) * tnx + tx]) {
            const Eigen::Vector3f& p = map.points[i];
            if ((p - c).head<2>().norm() < scp.max_radius_m) local.push_back(p - c);
          }
      db_sc[j] = bench::MakeScanContext(local, scp);
    }
  }
  double t_kf = 0, c_kf = 0;
  int n_kf = 0;
  double travel = 0;
  for (size_t i = 0; i < revisit->scans.size(); ++i) {
    const auto& T = revisit->T_session_scan[i];
    double tk = Now(), tc = ThreadCpu();
    if (i > 0) {
      const auto step = revisit->T_session_scan[i - 1].inverse() * T;
      dom.MotionUpdate(step, T);
      travel += step.translation().norm();
    }
    dom.Integrate(revisit->scans[i].points, T);
    if (i < 3 || travel < 6.0) {
      t_kf += Now() - tk;
      c_kf += ThreadCpu() - tc;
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
        c_kf += ThreadCpu() - tc;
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
      // As locate matches a keyframe: the DOM projected at 3x3 centres 1.35 m apart (robot
      // axes), each against every place; the best pair counts (its place, less the offset).
      {
        const place::KeyframeParams kp;
        int best9 = -1;
        float bd9 = 1e9f;
        Eigen::Vector2d best_off = Eigen::Vector2d::Zero();
        for (int oy = -kp.query_offset_steps; oy <= kp.query_offset_steps; ++oy)
          for (int ox = -kp.query_offset_steps; ox <= kp.query_offset_steps; ++ox) {
            Eigen::Isometry3d Ts = T_rot;
            Ts.translation() += place::YawOnly(T_rot).linear() * Eigen::Vector3d(ox * kp.query_offset_m, oy * kp.query_offset_m, 0);
            const auto d9 = (ox == 0 && oy == 0) ? desc : place::ComputeDescriptor(dom.Project(Ts), dbp.descriptor);
            for (size_t j = 0; j < db.places().size(); ++j) {
              const float d = place::DescriptorDistance(d9, db.places()[j].descriptor);
              if (d < bd9) bd9 = d, best9 = static_cast<int>(j), best_off = Eigen::Vector2d(ox, oy) * kp.query_offset_m;
            }
          }
        const bool ok9 = best9 >= 0 && (db.places()[best9].position_map.head<2>() - xy).norm() < 5.0;
        (void)best_off;
        ours9[b].push_back({xy, bd9, ok9, true_place >= 0});
      }
      // Scan Context on the raw scan, rotated the same way (sensor frame -> rotated frame).
      std::vector<Eigen::Vector3f> pts;
      const Eigen::Matrix3f Rz = Eigen::AngleAxisf(static_cast<float>(-theta), Eigen::Vector3f::UnitZ()).toRotationMatrix();
      const Eigen::Matrix3f R_grav = (T.linear() * place::YawOnly(T).linear().transpose()).cast<float>();
      for (const auto& p : revisit->scans[i].points) pts.push_back(Rz * (R_grav * p));
      const auto q = bench::MakeScanContext(pts, scp);
      float sd = 1e9f;
      const int sbest = bench::ScanContextQuery(q, db_sc, kScanContextCandidates, &sd);
      const bool sok = sbest >= 0 && (db.places()[sbest].position_map.head<2>() - xy).norm() < 5.0;
      sc[b].push_back({xy, sd, sok, true_place >= 0});
      float sda = 1e9f;
      const int sbest_all = bench::ScanContextQuery(q, db_sc, 0, &sda);
      const bool sok_all = sbest_all >= 0 && (db.places()[sbest_all].position_map.head<2>() - xy).norm() < 5.0;
      sc_all[b].push_back({xy, sda, sok_all, true_place >= 0});
    }
  }
  std::fprintf(stderr, "PR part done at %.1f s\n", Now() - t0);
  std::printf("## Precision-recall per heading difference (single keyframe, match within 5 m)\n\n");
  std::printf("%zu query keyframes (epoch 1 vs epoch-0 map), each rotated into every bin.\n\n", ours[0].size());
  std::printf("Polar spectrum: the keyframe's DOM BEV centred on the robot; x9: also at 8 shifted centres (3x3, "
              "1.35 m apart), the best pair counts (as locate matches). Scan Context: the raw scan; top-10: the "
              "ring-key retrieval of the paper; all: every place, shift by the sector key +-3.\n\n");
  std::printf("| heading diff (deg) | polar AUC | R@1 | polar x9 AUC | R@1 | SC top-10 AUC | R@1 | SC all AUC | R@1 |\n"
              "|---|---|---|---|---|---|---|---|---|\n");
  double mean[4] = {0, 0, 0, 0};
  for (int b = 0; b < kBins; ++b) {
    double r[4] = {0, 0, 0, 0};
    const double a[4] = {PrAuc(ours[b], &r[0]), PrAuc(ours9[b], &r[1]), PrAuc(sc[b], &r[2]), PrAuc(sc_all[b], &r[3])};
    for (int m = 0; m < 4; ++m) mean[m] += a[m] / kBins;
    std::printf("| %.1f | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f | %.3f |\n", (b + 1) * 22.5, a[0], r[0], a[1], r[1],
                a[2], r[2], a[3], r[3]);
  }
  std::printf("| mean | %.3f | | %.3f | | %.3f | | %.3f | |\n\n", mean[0], mean[1], mean[2], mean[3]);
  std::printf("Descriptor: %zu bytes (float32 spectrum; +%zu bytes polar grid for the heading). "
              "Per keyframe (DOM integrate + motion update + project + descriptor, the scans between keyframes included): "
              "%.1f ms wall, %.1f ms thread CPU.\n\n",
              db.places().empty() ? size_t{0} : db.places()[0].descriptor.CompactBytes(),
              db.places().empty() ? size_t{0} : db.places()[0].descriptor.polar.size(), 1e3 * t_kf / std::max(1, n_kf),
              1e3 * c_kf / std::max(1, n_kf));

  // ---- end to end: sessions starting anywhere, no guess ----
  std::mt19937_64 rng(seed * 1000 + 7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  int success = 0, accepted_off = 0, refused = 0;  // accepted_off: overlapping, > 0.2 m or 1 deg
  int true_in_candidates = 0, true_first = 0;
  std::vector<double> err_t, err_r;
  double t_place = 0, t_verify = 0;
  for (int s = 0; s < sessions; ++s) {
    const double r_start = u(rng), r_rev = u(rng);
    if (s < first_session) continue;
    sim::SessionParams sp;
    sp.epoch = 1;
    sp.seed = seed * 100000 + s;
    sp.route_start_m = r_start * route_len;
    sp.reverse = r_rev < 0.5;
    sp.num_scans = 14;
    sp.scan_spacing_m = 1.5;
    sp.session_yaw_max_deg = 180.0;
    sp.session_shift_max_m = 20.0;
    sp.write_initial_guess = false;
    auto session = sim::SimulateSession(*world, sp, lidar);
    if (!session.ok()) return 1;
    auto r = place::LocateAndVerify(map, db, session->scans, session->T_session_scan, lvp);
    if (!r.ok()) return 1;
    t_place += r->place_time_s;
    int rank = -1;
    for (size_t c = 0; c < r->candidates.size() && rank < 0; ++c)
      if (TranslationError(r->candidates[c].candidate.T_map_session, session->T_map_session) < 3.5 &&
          RotationErrorDeg(r->candidates[c].candidate.T_map_session, session->T_map_session) < 10.0)
        rank = static_cast<int>(c);
    true_in_candidates += rank >= 0;
    true_first += rank == 0;
    t_verify += r->verify_time_s;
    if (verbose)
      for (const auto& c : r->candidates)
        std::fprintf(stderr, "  cand score %.3f err %.2f m %.1f deg | screen %.2f -> %.2f m %.1f deg | refined %d inl %.2f str %.2f ovl %.2f -> %.3f m %.2f deg %s\n",
                     c.candidate.score, TranslationError(c.candidate.T_map_session, session->T_map_session),
                     RotationErrorDeg(c.candidate.T_map_session, session->T_map_session), c.screen_score,
                     c.refined ? 0.0 : TranslationError(c.alignment.T_map_session, session->T_map_session),
                     c.refined ? 0.0 : RotationErrorDeg(c.alignment.T_map_session, session->T_map_session), c.refined,
                     c.alignment.inlier_ratio, c.alignment.structure_inlier_ratio, c.alignment.overlap,
                     TranslationError(c.alignment.T_map_session, session->T_map_session),
                     RotationErrorDeg(c.alignment.T_map_session, session->T_map_session), c.alignment.rejection_reason.c_str());
    if (!r->accepted()) {
      ++refused;
      std::fprintf(stderr, "session %d REFUSED (place %.2f s verify %.2f s)\n", s, r->place_time_s, r->verify_time_s);
      if (verbose) {
        // Where did place recognition lose it: rank of the true place per keyframe.
        const auto kfs = place::BuildKeyframes(session->scans, session->T_session_scan, place::LocateVerifyParams{}.keyframes);
        for (size_t k = 0; k < kfs.size(); ++k) {
          const Eigen::Isometry3d T = session->T_map_session * kfs[k].T_session_robot;
          const int j = db.Nearest(T.translation().x(), T.translation().y(), 3.0);
          if (j < 0) {
            std::fprintf(stderr, "  kf %zu: no place within 3 m of the truth\n", k);
            continue;
          }
          const float dj = place::DescriptorDistance(kfs[k].descriptor, db.places()[j].descriptor);
          int true_rank = 0;
          float best = 9;
          for (const auto& pl : db.places()) {
            const float d = place::DescriptorDistance(kfs[k].descriptor, pl.descriptor);
            true_rank += d < dj;
            best = std::min(best, d);
          }
          const double yaw_err = place::RelativeYaw(kfs[k].descriptor, db.places()[j].descriptor) -
                                 std::atan2(T.linear()(1, 0), T.linear()(0, 0));
          std::fprintf(stderr, "  kf %zu: true place %d at %.1f m, dist %.3f (best %.3f), rank %d of %zu, yaw err %.1f deg\n", k,
                       j, (db.places()[j].position_map.head<2>() - T.translation().head<2>()).norm(), dj, best, true_rank,
                       db.places().size(), std::remainder(yaw_err, 2 * M_PI) * 180 / M_PI);
        }
      }
      continue;
    }
    const double dt = TranslationError(r->alignment()->T_map_session, session->T_map_session);
    const double dr = RotationErrorDeg(r->alignment()->T_map_session, session->T_map_session);
    err_t.push_back(dt);
    err_r.push_back(dr);
    if (dt < 0.2 && dr < 1.0) ++success;
    else ++accepted_off;
    std::fprintf(stderr, "session %d: accepted cand %d, err %.3f m %.2f deg, place %.2f s verify %.2f s\n", s,
                 r->accepted_index, dt, dr, r->place_time_s, r->verify_time_s);
  }
  // Sessions of another site: must all be refused.
  auto other = sim::GenerateWorld(sim::DifferentSiteParams(wp));
  int other_accepted = 0, other_refused_screen = 0;
  double other_max_share = 0;
  if (other_sessions < 0) other_sessions = sessions;
  for (int s = 0; s < other_sessions; ++s) {
    sim::SessionParams sp;
    sp.epoch = 0;
    sp.seed = seed * 200000 + s;
    sp.route_start_m = u(rng) * RouteLength(other->route_xy_m);
    sp.num_scans = 14;
    sp.scan_spacing_m = 1.5;
    auto session = sim::SimulateSession(*other, sp, lidar);
    if (!session.ok()) return 1;
    auto r = place::LocateAndVerify(map, db, session->scans, session->T_session_scan, lvp);
    if (!r.ok()) return 1;
    if (r->accepted()) ++other_accepted;
    bool any_refined = false;
    double max_share = 0;
    for (const auto& c : r->candidates) {
      any_refined |= c.refined;
      max_share = std::max(max_share, c.screen_score);
    }
    other_refused_screen += !any_refined;
    other_max_share = std::max(other_max_share, max_share);
    if (verbose)
      std::fprintf(stderr, "other-site session %d: accepted %d, refined %d, best screen share %.2f\n", s,
                   r->accepted(), any_refined, max_share);
  }
  std::printf("## End to end: no initial guess, any yaw, shift up to 20 m (14 scans, 1.5 m apart)\n\n");
  // METRICS.md 5: a false accept is a session that does not overlap the map accepted anyway
  // (the other site's); an overlapping session accepted outside 0.2 m / 1 deg is a failure, not
  // a false accept, and is counted apart.
  const int ran = sessions - first_session;
  std::printf("| sessions | success (<0.2 m, <1 deg) | refused | accepted, off (> 0.2 m or 1 deg) | false accept (other site accepted) |\n|---|---|---|---|---|\n");
  std::printf("| %d | %d (%.1f%%) | %d | %d | %d of %d |\n\n", ran, success, 100.0 * success / std::max(1, ran), refused,
              accepted_off, other_accepted, other_sessions);
  std::printf("Other-site sessions: %d of %d refused already at screening (no candidate with %.0f%% of its "
              "structure on the map's; highest share seen %.2f), the rest by the alignment gate.\n\n",
              other_refused_screen, other_sessions, 100 * place::LocateVerifyParams{}.screen_min_share, other_max_share);
  std::sort(err_t.begin(), err_t.end());
  std::sort(err_r.begin(), err_r.end());
  std::printf("Start pose within 3.5 m / 10 deg among the place-recognition candidates: %d of %d sessions "
              "(ranked first: %d). Accepted alignments: median error %.3f m / %.2f deg, max %.3f m / %.2f deg.\n\n",
              true_in_candidates, sessions, true_first, err_t.empty() ? 0.0 : err_t[err_t.size() / 2],
              err_r.empty() ? 0.0 : err_r[err_r.size() / 2], err_t.empty() ? 0.0 : err_t.back(),
              err_r.empty() ? 0.0 : err_r.back());
  std::printf("Mean time per session: place recognition %.2f s, verification (GICP + gate) %.2f s.\n",
              t_place / sessions, t_verify / sessions);
  return 0;
}
