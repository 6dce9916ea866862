// mapkeep_bench sections (issue 3): evaluation speed (10M vs 10M), real recordings, the
// baselines on simulated worlds with every quality metric, and the scale sweep. Each section
// prints markdown on `out`. Stages whose module is not in this build print
// "skipped: not built".

#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "core/common/kdtree.h"
#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/eval/metrics.h"
#include "tests/bench/baselines.h"

#ifdef MAPKEEP_BENCH_HAVE_IO
#include "core/io/cloud_io.h"
#endif
#ifdef MAPKEEP_BENCH_HAVE_SIM
#include "core/sim/simulator.h"
#endif

namespace mapkeep::bench {

namespace {

struct BenchOptions {
  bool quick = false;
  std::string source_dir;  // repository root (for tests/data/real)
};


double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// CPU seconds of this process (user + system, all threads): independent of machine load.
double CpuSeconds() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + ru.ru_stime.tv_sec + ru.ru_stime.tv_usec * 1e-6;
}

double PeakRssMb() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_maxrss / 1024.0;  // Linux: kilobytes
}

std::string F(double v, int prec = 3) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.*f", prec, v);
  return buf;
}

std::string Mps(double points, double seconds) {
  return seconds > 0 ? F(points / seconds / 1e6, 2) + " M/s" : "-";
}

std::string Count(double n) {
  char buf[32];
  if (n >= 1e6) std::snprintf(buf, sizeof(buf), "%.2f M", n / 1e6);
  else if (n >= 1e3) std::snprintf(buf, sizeof(buf), "%.1f k", n / 1e3);
  else std::snprintf(buf, sizeof(buf), "%.0f", n);
  return buf;
}

// Points on a synthetic town: a ground plane with relief and box buildings (walls), so that
// neighbourhoods look like LiDAR maps (surfaces, not volumes).
std::vector<Eigen::Vector3f> SyntheticSurface(size_t n, uint32_t seed, float extent_m) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<Eigen::Vector3f> p(n);
  const int blocks = 20;
  const float cell = extent_m / blocks;
  for (size_t i = 0; i < n; ++i) {
    const float a = u(rng), b = u(rng), c = u(rng);
    if (i % 3 != 0) {  // ground
      const float x = a * extent_m, y = b * extent_m;
      p[i] = {x, y, 0.5f * std::sin(x * 0.05f) * std::cos(y * 0.07f)};
    } else {  // a wall of the building in a random block
      const int bx = static_cast<int>(a * blocks) % blocks, by = static_cast<int>(b * blocks) % blocks;
      const float x0 = bx * cell + 0.2f * cell, side = 0.6f * cell;
      const float t = c * 4.f;
      const int face = static_cast<int>(t);
      const float s = (t - face) * side, h = u(rng) * 12.f;
      const float y0 = by * cell + 0.2f * cell;
      switch (face) {
        case 0: p[i] = {x0 + s, y0, h}; break;
        case 1: p[i] = {x0 + side, y0 + s, h}; break;
        case 2: p[i] = {x0 + side - s, y0 + side, h}; break;
        default: p[i] = {x0, y0 + side - s, h}; break;
      }
    }
  }
  return p;
}

void PrintQualityRow(std::ostream& out, const std::string& name, const eval::MapQualityResult& r) {
  const auto& t = r.per_tau[0];
  out << "| " << name << " | " << Count(r.map_points) << " | " << F(t.ac_m, 4) << " | " << F(t.com)
      << " | " << F(r.chamfer_m, 4) << " | " << F(r.mme, 2) << " | " << F(r.awd.awd_m, 4) << " | "
      << F(r.awd.scs) << " | " << F(t.coverage) << " | " << F(t.ghost_ratio) << " | " << F(t.rmse_m, 4)
      << " |\n";
}
const char* kQualityHeader =
    "| map | points | AC_0.2 (m) | COM_0.2 | CD (m) | MME | AWD (m) | SCS | coverage_0.2 | "
    "ghost_ratio_0.2 | RMSE_0.2 (m) |\n|---|---|---|---|---|---|---|---|---|---|---|\n";

}  // namespace

// ----------------------------------------------------------------------- eval speed --

void BenchEvalSpeed(bool quick, std::ostream& out) {
  const BenchOptions o{quick, ""};
  const size_t n = o.quick ? 1'000'000 : 10'000'000;
  out << "## Evaluation speed: " << Count(n) << " vs " << Count(n) << " points\n\n";
  const float extent = o.quick ? 300.f : 1000.f;
  double t0 = Now();
  const std::vector<Eigen::Vector3f> G = SyntheticSurface(n, 1, extent);
  std::vector<Eigen::Vector3f> E = G;
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.f, 0.03f);
  for (auto& p : E) p += Eigen::Vector3f(noise(rng), noise(rng), noise(rng));
  const double t_gen = Now() - t0;
#ifdef MAPKEEP_BENCH_HAVE_IO
  // MAPKEEP_BENCH_EVAL_PAIR_DIR=DIR: also write the pair (DIR/E.pcd, DIR/G.pcd) so that the CLI
  // (`mapkeep evaluate --map DIR/E.pcd --gt DIR/G.pcd`) can be timed on the same input.
  if (const char* dir = std::getenv("MAPKEEP_BENCH_EVAL_PAIR_DIR"); dir && *dir) {
    PointCloud ce, cg;
    ce.points = E;
    cg.points = G;
    const Status se = io::WriteCloud(std::string(dir) + "/E.pcd", ce);
    const Status sg = io::WriteCloud(std::string(dir) + "/G.pcd", cg);
    out << "Pair written to " << dir << "/{E,G}.pcd: " << (se.ok() && sg.ok() ? "ok" : (se.ok() ? sg : se).ToString())
        << ".\n\n";
  }
#endif
  out << "Inputs: synthetic town surfaces (ground with relief + building walls), " << F(extent, 0)
      << " m square; E = G + 3 cm Gaussian noise per axis. Generated in "
      << F(t_gen, 2) << " s.\n\n";

  eval::MapQualityParams p;
  p.register_to_gt = false;
  p.downsample_voxel_m = 0.01f;
  p.mme_max_points = o.quick ? 200'000 : 1'000'000;
  t0 = Now();
  const double cpu0 = CpuSeconds();
  auto r = eval::EvaluateMapQuality(E, G, p);
  const double total = Now() - t0;
  const double total_cpu = CpuSeconds() - cpu0;
  if (!r.ok()) {
    out << "failed: " << r.status().ToString() << "\n\n";
    return;
  }
  out << "| step | seconds | points/s |\n|---|---|---|\n";
  out << "| downsample both at 0.01 m | " << F(r->seconds_prepare, 2) << " | " << Mps(2.0 * n, r->seconds_prepare) << " |\n";
  out << "| KD-trees + nearest distances both ways (AC, COM, CD, coverage, ghost, RMSE) | "
      << F(r->seconds_distances, 2) << " | " << Mps(double(r->map_points + r->gt_points), r->seconds_distances) << " |\n";
  out << "| MME on " << Count(double(std::min(r->map_points, p.mme_max_points))) << " points of E | "
      << F(r->seconds_mme, 2) << " | " << Mps(double(std::min(r->map_points, p.mme_max_points)), r->seconds_mme) << " |\n";
  out << "| AWD + SCS (3 m voxels) | " << F(r->seconds_awd, 2) << " | " << Mps(2.0 * n, r->seconds_awd) << " |\n";
  out << "| **total** (no registration) | **" << F(total, 2) << "** | " << Mps(2.0 * n, total) << " |\n\n";
  out << "CPU time of the whole evaluation (user + system, both threads): " << F(total_cpu, 1)
      << " s (wall " << F(total, 1) << " s; wall > CPU/2 means other processes took the cores).\n\n";
  out << "Peak RSS so far: " << F(PeakRssMb(), 0) << " MB. Quality of the synthetic pair: AC_0.2 "
      << F(r->per_tau[0].ac_m, 4) << " m, COM_0.2 " << F(r->per_tau[0].com) << ", CD " << F(r->chamfer_m, 4)
      << " m, AWD " << F(r->awd.awd_m, 4) << " m over " << r->awd.voxels << " voxels.\n\n";

  // Brute-force-free cross-check of the timing baseline: PCL-free nanoflann NearestDistances
  // alone, one direction (what a plain KD-tree evaluation costs).
  t0 = Now();
  const KdTree3f tree(G);
  const double t_build = Now() - t0;
  t0 = Now();
  const auto d = NearestDistances(E, tree);
  const double t_query = Now() - t0;
  out << "Reference: KdTree3f build on " << Count(n) << " points " << F(t_build, 2) << " s, " << Count(n)
      << " nearest-neighbour queries " << F(t_query, 2) << " s (" << Mps(n, t_query) << ", 2 threads).\n\n";
  (void)d;
}

// ------------------------------------------------------------------------ real data --

void BenchRealData(const std::string& source_dir, std::ostream& out) {
  const BenchOptions o{false, source_dir};
  out << "## Real recordings (tests/data/real)\n\n";
#ifndef MAPKEEP_BENCH_HAVE_IO
  (void)o;
  out << "skipped: not built (mapkeep_io)\n\n";
#else
  const std::string root = o.source_dir + "/tests/data/real/";
  out << kQualityHeader;
  // Velodyne pair: source registered to target by GICP (the pair's true transform is known).
  auto src = io::ReadCloud(root + "velodyne_pair/source.pcd");
  auto tgt = io::ReadCloud(root + "velodyne_pair/target.pcd");
  std::string notes;
  if (src.ok() && tgt.ok()) {
    eval::MapQualityParams p;
    p.register_to_gt = eval::RegistrationAvailable();
    const double t0 = Now();
    auto r = eval::EvaluateMapQuality(*src, *tgt, p);
    const double sec = Now() - t0;
    if (r.ok()) {
      PrintQualityRow(out, "velodyne source vs target" + std::string(p.register_to_gt ? " (GICP)" : " (unregistered)"), *r);
      notes += "- velodyne pair: " + Count(src->size()) + " vs " + Count(tgt->size()) + " points, " + F(sec, 2) +
               " s including registration.\n";
    } else {
      notes += "- velodyne pair: " + r.status().ToString() + "\n";
    }
  }
  // Ouster: three scans put into the map frame by poses.txt, against map.ply.
  auto map = io::ReadCloud(root + "ouster_os1_128/map.ply");
  auto poses = io::ReadKittiPoses(root + "ouster_os1_128/poses.txt");
  if (map.ok() && poses.ok()) {
    PointCloud scans;
    for (size_t i = 0; i < 3 && i < poses->size(); ++i) {
      char name[64];
      std::snprintf(name, sizeof(name), "ouster_os1_128/scan_%06zu.pcd", i);
      auto s = io::ReadCloud(root + name);
      if (!s.ok()) continue;
      for (const auto& q : s->points) {
        const Eigen::Vector3f pm = ((*poses)[i] * q.cast<double>()).cast<float>();
        if (q.norm() > 1.0f) scans.points.push_back(pm);  // drop returns on the vehicle
      }
    }
    for (bool reg : {false, true}) {
      if (reg && !eval::RegistrationAvailable()) continue;
      eval::MapQualityParams p;
      p.register_to_gt = reg;
      const double t0 = Now();
      auto r = eval::EvaluateMapQuality(scans, *map, p);
      const double sec = Now() - t0;
      if (r.ok()) {
        PrintQualityRow(out, std::string("ouster 3 scans vs map.ply") + (reg ? " (GICP)" : " (poses only)"), *r);
        notes += "- ouster: " + Count(scans.size()) + " scan points vs " + Count(map->size()) + " map points, " +
                 F(sec, 2) + " s" + (reg ? " including registration" : "") + ".\n";
      }
    }
  }
  out << "\n" << notes << "\n";
#endif
}

// ------------------------------------------------------------- simulated baselines --

#ifdef MAPKEEP_BENCH_HAVE_SIM
namespace {

struct SimCase {
  sim::World world;
  sim::SimSession s0, s1;
  PointCloud prior, session;          // map frame, downsampled (0.05 m)
  std::vector<uint8_t> session_states_raw;
  PointCloud session_raw;             // map frame, every point (for SA/QA/DA)
  std::vector<Eigen::Vector3f> gt_observable;  // epoch-1 static surface the sessions could see
  eval::ChangeTruth truth;
  ObservedRegion region;
};

PointCloud Down(const PointCloud& c, float v) {
  PointCloud p;
  p.points = c.points;
  return VoxelDownsample(p, v);
}

}  // namespace
#endif

void BenchSimulated(bool quick, std::ostream& out, const std::string& preset_name,
                    const std::function<void(const std::string&, const PointCloud&, const PointCloud&,
                                             const ObservedRegion&)>& scale_sweep) {
  const BenchOptions o{quick, ""};
  out << "## Simulated site: preset " << preset_name << ", epoch 0 = prior, epoch 1 = session\n\n";
#ifndef MAPKEEP_BENCH_HAVE_SIM
  (void)o;
  (void)scale_sweep;
  out << "skipped: not built (mapkeep_sim)\n\n";
#else
  auto preset = sim::ParseSitePreset(preset_name);
  if (!preset.ok()) {
    out << "failed: " << preset.status().ToString() << "\n\n";
    return;
  }
  SimCase c;
  out << "| stage | seconds | output | points/s |\n|---|---|---|---|\n";
  double t0 = Now();
  sim::WorldParams wp;
  wp.preset = *preset;
  wp.seed = 7;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) {
    out << "failed: " << world.status().ToString() << "\n\n";
    return;
  }
  c.world = std::move(*world);
  out << "| generate world | " << F(Now() - t0, 2) << " | " << c.world.objects.size() << " objects | - |\n";
  sim::LidarParams lidar;
  lidar.beams = 32;
  // On the larger presets the automatic route placement rarely passes the structures that
  // change between epochs 0 and 1: centre both sessions on the route point nearest to the first
  // such change instead (session 0 a quarter length before it, session 1 a quarter after).
  const int num_scans = *preset == sim::SitePreset::kBlock ? 30 : (o.quick ? 40 : 80);
  double change_s = -1.0;
  if (*preset != sim::SitePreset::kBlock) {
    for (const auto& ch : c.world.changes) {
      const sim::Object* obj = c.world.FindObject(ch.object_id);
      if (ch.epoch != 1 || !obj) continue;
      const int e = obj->ExistsIn(0) ? 0 : 1;
      const Eigen::Vector2d xy = c.world.ObjectPose(*obj, e, 0.0).translation().head<2>();
      double best = 1e300, acc = 0.0;
      const auto& r = c.world.route_xy_m;
      for (size_t i = 0; i + 1 < r.size(); ++i) {
        const Eigen::Vector2d d = r[i + 1] - r[i];
        const double len = d.norm();
        const double t = len > 0 ? std::clamp((xy - r[i]).dot(d) / (len * len), 0.0, 1.0) : 0.0;
        const double dist = (r[i] + t * d - xy).norm();
        if (dist < best) best = dist, change_s = acc + t * len;
        acc += len;
      }
      break;
    }
  }
  for (int epoch = 0; epoch < 2; ++epoch) {
    sim::SessionParams sp;
    sp.epoch = epoch;
    sp.seed = 11 + epoch;
    sp.num_scans = num_scans;
    if (change_s >= 0.0) {
      const double length = num_scans * sp.scan_spacing_m;
      sp.route_start_m = std::max(0.0, change_s - length / 2 + (epoch == 0 ? -0.25 : 0.25) * length);
    }
    t0 = Now();
    auto s = sim::SimulateSession(c.world, sp, lidar);
    if (!s.ok()) {
      out << "failed: " << s.status().ToString() << "\n\n";
      return;
    }
    const double sec = Now() - t0;
    out << "| simulate session epoch " << epoch << " (" << sp.num_scans << " scans, 32 beams) | " << F(sec, 2)
        << " | " << Count(s->num_points()) << " points | " << Mps(s->num_points(), sec) << " |\n";
    (epoch == 0 ? c.s0 : c.s1) = std::move(*s);
  }
  t0 = Now();
  const PointCloud raw0 = sim::SessionCloudMap(c.s0);
  c.session_raw = sim::SessionCloudMap(c.s1, &c.session_states_raw);
  c.prior = Down(raw0, 0.05f);
  c.session = Down(c.session_raw, 0.05f);
  out << "| session clouds to map frame + 0.05 m downsampling | " << F(Now() - t0, 2) << " | prior "
      << Count(c.prior.size()) << ", session " << Count(c.session.size()) << " | - |\n";

  sim::SurfaceParams sp;
  sp.spacing_m = *preset == sim::SitePreset::kBlock ? 0.1 : 0.2;
  t0 = Now();
  sp.max_positions = *preset == sim::SitePreset::kBlock ? 24 : 16;
  // Observability per session (the sampling is deterministic: same samples in both calls).
  const sim::SurfaceSamples by_s1 = sim::StaticSurface(c.world, 1, sp, {&c.s1});
  const sim::SurfaceSamples by_s0 = sim::StaticSurface(c.world, 1, sp, {&c.s0});
  const sim::SurfaceChange change = sim::ChangedSurface(c.world, 0, 1, sp);
  out << "| ground truth: epoch-1 static surface with observability per session (x2) + changed "
         "surface | " << F(Now() - t0, 2) << " | " << Count(by_s1.cloud.size()) << " samples | - |\n\n";
  const bool same_samples = by_s0.cloud.size() == by_s1.cloud.size();
  for (size_t i = 0; i < by_s1.cloud.size(); ++i)
    if (by_s1.observable[i] || (same_samples && by_s0.observable[i]))
      c.gt_observable.push_back(by_s1.cloud.points[i]);
  c.truth.removed_surface = change.removed.points;
  c.truth.added_surface = change.added.points;
  c.truth.static_surface = by_s1.cloud.points;
  c.truth.observed_by_session = by_s1.observable;
  if (by_s0.cloud.size() == by_s1.cloud.size()) c.truth.observed_by_prior = by_s0.observable;
  {  // prior points on static surface the session could not observe
    const KdTree3f tree(c.truth.static_surface);
    for (const auto& p : c.prior.points) {
      uint32_t j;
      float d2;
      if (tree.Nearest(p, &j, &d2) && d2 <= 0.2f * 0.2f && !c.truth.observed_by_session[j])
        c.truth.prior_unobserved.push_back(p);
    }
  }
  for (const auto& q : c.s1.SensorPositionsMap()) c.region.sensor_positions.push_back(q.cast<float>());
  c.region.range_m = 30.0f;

  out << "Inputs: prior " << Count(c.prior.size()) << " points (epoch-0 session, raw: dynamic and parked "
      << "objects included), session " << Count(c.session.size()) << " points; G = the epoch-1 static surface "
      << "observable by the two sessions (" << Count(c.gt_observable.size()) << " samples at " << F(sp.spacing_m, 2)
      << " m); removed surface " << Count(c.truth.removed_surface.size()) << ", added surface "
      << Count(c.truth.added_surface.size()) << " samples; " << Count(c.truth.prior_unobserved.size())
      << " prior points outside the session's observed region.\n\n";

  std::vector<BaselineOutput> outs;
  std::vector<double> cpu;
  auto run = [&](const std::function<BaselineOutput()>& fn) {
    const double c0 = CpuSeconds();
    outs.push_back(fn());
    cpu.push_back(CpuSeconds() - c0);
  };
  run([&] { return UnionBaseline(c.prior, c.session); });
  run([&] { return ReplaceBaseline(c.prior, c.session); });
  run([&] { return SetDifferenceBaseline(c.prior, c.session, c.region); });
  run([&] { return OctreeChangeBaseline(c.prior, c.session, c.region, 0.2f); });

  out << "| method | seconds | CPU s | points/s | map points | coverage_0.2 | ghost_ratio_0.2 | removed_residue | "
         "added_coverage | unobserved_kept | SA | QA | DA |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  out << "| mapkeep (pipeline) | skipped: not built | | | | | | | | | | | |\n";
  std::vector<eval::MapQualityResult> quality;
  for (size_t bi = 0; bi < outs.size(); ++bi) {
    const BaselineOutput& b = outs[bi];
    eval::MapQualityParams qp;
    qp.register_to_gt = false;
    qp.downsample_voxel_m = 0.0f;
    qp.mme_max_points = 200'000;
    auto q = eval::EvaluateMapQuality(b.map.points, c.gt_observable, qp);
    auto ch = eval::EvaluateChanges(b.map, c.truth, {.tau_m = 0.2f});
    auto st = eval::EvaluateStates(c.session_raw.points, c.session_states_raw, b.map.points, {});
    if (!q.ok() || !ch.ok() || !st.ok()) {
      out << "| " << b.name << " | evaluation failed | | | | | | | | | | | |\n";
      continue;
    }
    out << "| " << b.name << " | " << F(b.seconds, 2) << " | " << F(cpu[bi], 2) << " | " << Mps(double(c.prior.size() + c.session.size()), b.seconds)
        << " | " << Count(b.map.size()) << " | " << F(q->per_tau[0].coverage) << " | " << F(q->per_tau[0].ghost_ratio)
        << " | " << F(ch->removed_residue) << " | " << F(ch->added_coverage) << " | " << F(ch->unobserved_kept)
        << " | " << F(st->sa) << " | " << F(st->qa) << " | " << F(st->da) << " |\n";
    quality.push_back(std::move(*q));
  }
  out << "\nMapEval-compatible metrics of the same maps against G (no registration: shared frame, "
         "no downsampling; MME on <= 200 k points):\n\n" << kQualityHeader;
  for (size_t i = 0; i < quality.size(); ++i) PrintQualityRow(out, outs[i].name, quality[i]);
  out << "\nSA/QA/DA: the session's raw points with their true states against each output map, "
         "r_keep 0.1 m. Peak RSS so far: " << F(PeakRssMb(), 0) << " MB.\n\n";
  if (scale_sweep) scale_sweep(preset_name, c.prior, c.session, c.region);
#endif
}

// ---------------------------------------------------------------------- scale sweep --

void BenchScaleSweep(const std::string& preset, const PointCloud& prior, const PointCloud& session,
                     const ObservedRegion& region, std::ostream& out) {
  out << "## Scale sweep (" << preset << "): the same session against maps 1x, 4x, 16x larger\n\n";
  out << "The larger maps tile copies of the prior beside the original (the session overlaps only "
         "the original tile). mapkeep's store-backed path (reads only the tiles the session touches) "
         "needs the storage engine and the pipeline: skipped: not built. The in-memory baselines "
         "below touch the whole map, which is what the store is meant to avoid.\n\n";
  const Eigen::AlignedBox3f box = prior.Bounds();
  const Eigen::Vector3f ext = box.sizes() + Eigen::Vector3f(50.f, 50.f, 0.f);
  out << "| map | points | set difference (s) | ratio vs 1x | evaluate vs map (s) | ratio vs 1x |\n|---|---|---|---|---|---|\n";
  double base_sd = 0, base_ev = 0;
  for (int k : {1, 2, 4}) {  // k x k tiles: 1x, 4x, 16x
    PointCloud big;
    big.points.reserve(prior.size() * k * k);
    for (int i = 0; i < k; ++i)
      for (int j = 0; j < k; ++j)
        for (const auto& p : prior.points) big.points.push_back(p + Eigen::Vector3f(i * ext.x(), j * ext.y(), 0.f));
    const BaselineOutput sd = SetDifferenceBaseline(big, session, region);
    eval::MapQualityParams qp;
    qp.register_to_gt = false;
    qp.downsample_voxel_m = 0.0f;
    qp.compute_mme = false;
    qp.compute_awd = false;
    const double t0 = Now();
    auto r = eval::EvaluateMapQuality(session.points, big.points, qp);
    const double ev = Now() - t0;
    if (k == 1) base_sd = sd.seconds, base_ev = ev;
    out << "| " << k * k << "x | " << Count(big.size()) << " | " << F(sd.seconds, 2) << " | "
        << F(sd.seconds / base_sd, 2) << " | " << F(ev, 2) << " | " << F(ev / base_ev, 2) << " |\n";
    (void)r;
  }
  out << "\nPeak RSS so far: " << F(PeakRssMb(), 0) << " MB.\n\n";
}

}  // namespace mapkeep::bench
