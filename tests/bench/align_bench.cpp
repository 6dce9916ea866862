// align_bench (issue 5): acceptance figures and speed of core/align. Prints a markdown section.
//   align_bench [--quick] [--seeds N] [--map-points N] [--session-points N] [--skip-speed] [--prefilter M]
//               [--no-full-res] [--full-res-cap N] [--full-res-cell M]
// --prefilter M: AlignParams::prefilter_voxel_m for every mapkeep run (default: the library's).
// --no-full-res: AlignParams::full_resolution_fine = false (stages finer than the prefilter run
// on the prefiltered clouds); --full-res-cap N / --full-res-cell M: full_resolution_max_source_points
// and full_resolution_crop_cell_m.

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>

#include <pcl/features/fpfh_omp.h>
#include <pcl/features/normal_3d_omp.h>
#include <pcl/point_types.h>
#include <pcl/registration/sample_consensus_prerejective.h>

#include "core/common/allocator.h"
#include "core/align/aligner.h"
#include "core/common/voxel_hash.h"
#include "core/sim/simulator.h"

using namespace mapkeep;
using Clock = std::chrono::steady_clock;

namespace {

double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

struct Pair {
  PointCloud map, session;
  Isometry3d T_map_session = Isometry3d::Identity();
  bool ok = false;
};

// Same recipe as tests/align (block world, map = epoch-0 pass, session = epoch-1 pass in its own
// frame turned by any yaw and shifted up to 20 m).
Pair MakePair(uint64_t seed, bool other_site, int map_scans = 24, int session_scans = 10,
              double session_start_m = 20.0, sim::SitePreset preset = sim::SitePreset::kBlock) {
  Pair out;
  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = seed;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return out;
  sim::LidarParams lidar;
  lidar.beams = 16;
  lidar.azimuth_resolution_deg = 0.8;
  lidar.max_range_m = 60.0;
  sim::SessionParams mp;
  mp.seed = seed * 7 + 1;
  mp.num_scans = map_scans;
  mp.scan_spacing_m = 5.0;
  mp.route_start_m = 0.0;
  auto ms = sim::SimulateSession(*world, mp, lidar);
  if (!ms.ok()) return out;
  out.map = VoxelDownsample(sim::SessionCloudMap(*ms), 0.1f);
  sim::World other;
  const sim::World* sw = &*world;
  if (other_site) {
    auto w2 = sim::GenerateWorld(sim::DifferentSiteParams(wp));
    if (!w2.ok()) return out;
    other = std::move(w2).value();
    sw = &other;
  }
  sim::SessionParams sp;
  sp.epoch = 1;
  sp.seed = seed * 7 + 2;
  sp.num_scans = session_scans;
  sp.scan_spacing_m = 4.0;
  sp.route_start_m = session_start_m;
  sp.session_frame_at_start = false;
  sp.session_yaw_max_deg = 180.0;
  sp.session_shift_max_m = 20.0;
  auto ss = sim::SimulateSession(*sw, sp, lidar);
  if (!ss.ok()) return out;
  PointCloud acc;
  for (size_t i = 0; i < ss->scans.size(); ++i) {
    const Eigen::Isometry3f T = ss->T_session_scan[i].cast<float>();
    for (const auto& p : ss->scans[i].points) acc.points.push_back(T * p);
  }
  out.session = VoxelDownsample(acc, 0.1f);
  if (other_site) {
    Eigen::Vector3f mean = Eigen::Vector3f::Zero();
    for (const auto& p : out.session.points) mean += p;
    mean /= static_cast<float>(out.session.size());
    mean.z() = 0;
    for (auto& p : out.session.points) p -= mean;
  }
  out.T_map_session = ss->T_map_session;
  out.ok = true;
  return out;
}

// Densify to n points: copies jittered by N(0, 3 cm) (same geometry, realistic density).
PointCloud Densify(const PointCloud& c, size_t n, uint64_t seed) {
  PointCloud out;
  out.points.reserve(n);
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> g(0.f, 0.03f);
  while (out.points.size() < n)
    for (const auto& p : c.points) {
      if (out.points.size() >= n) break;
      out.points.push_back(p + Eigen::Vector3f(g(rng), g(rng), g(rng)));
    }
  return out;
}

bool Success(const Isometry3d& a, const Isometry3d& b) {
  return TranslationError(a, b) < 0.2 && RotationErrorDeg(a, b) < 1.0;
}

using PclCloud = pcl::PointCloud<pcl::PointXYZ>;
PclCloud::Ptr ToPcl(const PointCloud& c) {
  PclCloud::Ptr out(new PclCloud);
  for (const auto& p : c.points) out->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  return out;
}

// PCL's FPFH + SampleConsensusPrerejective (Buch et al.) on 0.5 m voxel-filtered clouds.
Isometry3d FpfhPrerejective(const PointCloud& map, const PointCloud& session, bool* converged) {
  const float voxel = 0.5f;
  auto m = ToPcl(VoxelDownsample(map, voxel)), s = ToPcl(VoxelDownsample(session, voxel));
  pcl::NormalEstimationOMP<pcl::PointXYZ, pcl::Normal> ne;
  pcl::PointCloud<pcl::Normal>::Ptr nm(new pcl::PointCloud<pcl::Normal>), ns(new pcl::PointCloud<pcl::Normal>);
  ne.setRadiusSearch(1.5);
  ne.setInputCloud(m);
  ne.compute(*nm);
  ne.setInputCloud(s);
  ne.compute(*ns);
  pcl::FPFHEstimationOMP<pcl::PointXYZ, pcl::Normal, pcl::FPFHSignature33> fe;
  pcl::PointCloud<pcl::FPFHSignature33>::Ptr fm(new pcl::PointCloud<pcl::FPFHSignature33>),
      fs(new pcl::PointCloud<pcl::FPFHSignature33>);
  fe.setRadiusSearch(3.0);
  fe.setInputCloud(m);
  fe.setInputNormals(nm);
  fe.compute(*fm);
  fe.setInputCloud(s);
  fe.setInputNormals(ns);
  fe.compute(*fs);
  pcl::SampleConsensusPrerejective<pcl::PointXYZ, pcl::PointXYZ, pcl::FPFHSignature33> scp;
  scp.setInputSource(s);
  scp.setSourceFeatures(fs);
  scp.setInputTarget(m);
  scp.setTargetFeatures(fm);
  scp.setMaximumIterations(50000);
  scp.setNumberOfSamples(3);
  scp.setCorrespondenceRandomness(5);
  scp.setSimilarityThreshold(0.9f);
  scp.setMaxCorrespondenceDistance(1.25f);
  scp.setInlierFraction(0.25f);
  PclCloud aligned;
  scp.align(aligned);
  *converged = scp.hasConverged();
  Isometry3d T = Isometry3d::Identity();
  T.matrix() = scp.getFinalTransformation().cast<double>();
  return Orthonormalized(T);
}

}  // namespace

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  bool quick = false, skip_speed = false;
  int seeds = 50;
  float prefilter_m = align::AlignParams{}.prefilter_voxel_m;
  bool full_res = align::AlignParams{}.full_resolution_fine;
  int full_res_cap = align::AlignParams{}.full_resolution_max_source_points;
  float full_res_cell_m = align::AlignParams{}.full_resolution_crop_cell_m;
  size_t map_points = 10'000'000, session_points = 1'000'000;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) { quick = true; seeds = 10; map_points = 2'000'000; session_points = 200'000; }
    else if (!std::strcmp(argv[i], "--seeds") && i + 1 < argc) seeds = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--map-points") && i + 1 < argc) map_points = std::strtoull(argv[++i], nullptr, 10);
    else if (!std::strcmp(argv[i], "--session-points") && i + 1 < argc) session_points = std::strtoull(argv[++i], nullptr, 10);
    else if (!std::strcmp(argv[i], "--skip-speed")) skip_speed = true;
    else if (!std::strcmp(argv[i], "--prefilter") && i + 1 < argc) prefilter_m = std::strtof(argv[++i], nullptr);
    else if (!std::strcmp(argv[i], "--no-full-res")) full_res = false;
    else if (!std::strcmp(argv[i], "--full-res-cap") && i + 1 < argc) full_res_cap = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--full-res-cell") && i + 1 < argc) full_res_cell_m = std::strtof(argv[++i], nullptr);
  }
  auto set_params = [&](align::AlignParams& ap) {
    ap.prefilter_voxel_m = prefilter_m;
    ap.full_resolution_fine = full_res;
    ap.full_resolution_max_source_points = full_res_cap;
    ap.full_resolution_crop_cell_m = full_res_cell_m;
  };
  std::printf("## align (core/align, issue 5)%s, prefilter %.2f m, GICP stages below it at full resolution: ",
              quick ? " — quick" : "", prefilter_m);
  if (full_res)
    std::printf("yes (source cap %d, crop cell %.2f m)\n\n", full_res_cap, full_res_cell_m);
  else
    std::printf("no\n\n");
  // ---- acceptance: simulated sessions without guess, other sites ----
  int ok = 0, n = 0, false_accept = 0, rejected = 0, m = 0;
  double t_sum = 0, worst_t = 0, worst_r = 0;
  double other_max_structure = 0, other_max_inlier = 0, other_max_overlap = 0, other_max_matched = 0;
  for (int s = 1; s <= seeds; ++s) {
    Pair p = MakePair(static_cast<uint64_t>(s), false);
    if (!p.ok) continue;
    align::AlignParams ap;
    ap.fine.voxel_schedule_m = {1.0f, 0.5f, 0.25f};
    set_params(ap);
    const auto t0 = Clock::now();
    auto r = align::AlignSession(p.map, p.session, ap);
    t_sum += Since(t0);
    ++n;
    if (r.ok() && r->accepted && Success(r->T_map_session, p.T_map_session)) {
      ++ok;
      worst_t = std::max(worst_t, TranslationError(r->T_map_session, p.T_map_session));
      worst_r = std::max(worst_r, RotationErrorDeg(r->T_map_session, p.T_map_session));
    } else {
      std::fprintf(stderr, "seed %d failed: %s\n", s, r.ok() ? r->rejection_reason.c_str() : r.status().ToString().c_str());
    }
    Pair q = MakePair(static_cast<uint64_t>(s), true);
    if (!q.ok) continue;
    auto rq = align::AlignSession(q.map, q.session, ap);
    ++m;
    if (rq.ok() && rq->accepted) ++false_accept; else ++rejected;
    if (rq.ok()) {  // how far the other site's best candidate was from the gate
      other_max_structure = std::max(other_max_structure, rq->structure_inlier_ratio);
      other_max_inlier = std::max(other_max_inlier, rq->inlier_ratio);
      other_max_overlap = std::max(other_max_overlap, rq->overlap_area_m2);
      other_max_matched = std::max(other_max_matched, rq->structure_inlier_area_m2);
      std::fprintf(stderr, "other site seed %d: %s; structure %.3f (session %.3f), inlier %.3f (session %.3f), "
                   "overlap %.2f / %.0f m^2, matched %.1f m^2\n", s, rq->accepted ? "ACCEPTED" : rq->rejection_reason.c_str(),
                   rq->structure_inlier_ratio, rq->session_structure_inlier_ratio, rq->inlier_ratio,
                   rq->session_inlier_ratio, rq->overlap, rq->overlap_area_m2, rq->structure_inlier_area_m2);
    }
  }
  std::printf("| test | result |\n|---|---|\n");
  std::printf("| simulated sessions, no guess, any yaw, shift <= 20 m: success (< 0.2 m, < 1 deg) | %d / %d (%.0f%%), worst success %.3f m / %.3f deg, mean %.2f s per session |\n",
              ok, n, n ? 100.0 * ok / n : 0.0, worst_t, worst_r, n ? t_sum / n : 0.0);
  std::printf("| sessions of another site rejected | %d / %d (false accepts: %d) |\n", rejected, m, false_accept);
  const align::QualityGate gate;
  std::printf("| another site's best candidate, highest over the sessions | structure inlier ratio %.3f, inlier ratio "
              "%.3f (both on the overlap), overlap %.0f m^2, matched structure %.1f m^2 (gate: >= %.2f, >= %.2f, "
              ">= %.0f m^2, >= %.1f m^2) |\n\n", other_max_structure, other_max_inlier, other_max_overlap,
              other_max_matched, gate.min_structure_inlier_ratio, gate.min_inlier_ratio, gate.min_overlap_area_m2,
              gate.min_structure_inlier_area_m2);
  std::fflush(stdout);
  // ---- partial overlap (issue 21): the right pose, or a guess 2 m / 5 deg off, must pass ----
  // Campus site: the map is the epoch-0 pass over route [0, 120 m]; the session is an epoch-1
  // pass of 20 scans x 4 m starting further and further along, so that it shares less and less.
  std::printf("Partial overlap (campus site): map = epoch-0 pass over route 0-120 m; session = 20 scans x 4 m of epoch 1 "
              "from the start shown; guess = the true pose, or 2 m / 5 deg off (GICP from it, no coarse "
              "fallback).\n\n");
  std::printf("| seed | start | guess | accepted | error | overlap share / area | inlier ratio overlap / session "
              "| structure ratio overlap / session | matched structure |\n|---|---|---|---|---|---|---|---|---|\n");
  int partial_ok = 0, partial_n = 0;
  for (int s = 1; s <= std::max(1, seeds / 5); ++s)
    for (double start : {100.0, 140.0, 180.0, 220.0}) {
      Pair pp = MakePair(static_cast<uint64_t>(s), false, 24, 20, start, sim::SitePreset::kCampus);
      if (!pp.ok) continue;
      for (int g = 0; g < 2; ++g) {
        align::AlignParams ap;
        set_params(ap);
        ap.coarse_if_guess_fails = false;
        const Isometry3d guess = g == 0 ? pp.T_map_session
                                        : pp.T_map_session * MakeTransform(2.0 * std::cos(0.7), 2.0 * std::sin(0.7),
                                                                           0.0, 5.0 * M_PI / 180.0);
        auto r = align::AlignSession(pp.map, pp.session, ap, guess);
        if (!r.ok()) continue;
        const double te = TranslationError(r->T_map_session, pp.T_map_session);
        const double re = RotationErrorDeg(r->T_map_session, pp.T_map_session);
        const bool good = r->accepted && te < 0.2 && re < 1.0;
        ++partial_n;
        partial_ok += good ? 1 : 0;
        std::printf("| %d | %.0f m | %s | %s | %.3f m / %.3f deg | %.2f / %.0f m^2 | %.2f / %.2f | %.2f / %.2f | %.1f m^2 |\n",
                    s, start, g == 0 ? "true" : "2 m / 5 deg", r->accepted ? "yes" : ("no: " + r->rejection_reason).c_str(),
                    te, re, r->overlap, r->overlap_area_m2, r->inlier_ratio, r->session_inlier_ratio,
                    r->structure_inlier_ratio, r->session_structure_inlier_ratio, r->structure_inlier_area_m2);
        std::fflush(stdout);
      }
    }
  std::printf("\nPartial overlap: right pose accepted (< 0.2 m, < 1 deg) %d / %d.\n\n", partial_ok, partial_n);
  std::fflush(stdout);
  if (skip_speed) return 0;
  // ---- speed: 1M-point session vs 10M-point map region ----
  Pair p = MakePair(3, false, 40, 16);
  const PointCloud map = Densify(p.map, map_points, 1), session = Densify(p.session, session_points, 2);
  std::printf("Speed: session %zu points vs map region %zu points (simulated block site, densified).\n\n",
              session.size(), map.size());
  std::printf("| method | success | T error | time (s) |\n|---|---|---|---|\n");
  {
    const auto t0 = Clock::now();
    align::AlignParams ap;
    set_params(ap);
    auto r = align::AlignSession(map, session, ap);
    const double t = Since(t0);
    if (r.ok())
      std::printf("| mapkeep: LLMF BEV ORB + RANSAC (coarse) + GICP (fine) | %s | %.3f m / %.3f deg | %.2f (coarse %.2f, fine %.2f, rest prefilter/overlap) |\n",
                  r->accepted && Success(r->T_map_session, p.T_map_session) ? "yes" : "no",
                  TranslationError(r->T_map_session, p.T_map_session), RotationErrorDeg(r->T_map_session, p.T_map_session),
                  t, r->coarse_time_s, r->fine_time_s);
  }
  std::fflush(stdout);
  {
    // Plain GICP from identity on the same (0.2 m prefiltered, as mapkeep does) data.
    PointCloud mf = VoxelDownsample(map, 0.2f), sf = VoxelDownsample(session, 0.2f);
    const auto t0 = Clock::now();
    auto r = align::RunGicp(sf.points, mf.points, Isometry3d::Identity());
    const double t = Since(t0);
    if (r.ok())
      std::printf("| plain GICP from identity (PCL, same schedule) | %s | %.3f m / %.3f deg | %.2f |\n",
                  Success(r->T_target_source, p.T_map_session) ? "yes" : "no",
                  TranslationError(r->T_target_source, p.T_map_session), RotationErrorDeg(r->T_target_source, p.T_map_session), t);
  }
  std::fflush(stdout);
  {
    const auto t0 = Clock::now();
    bool conv = false;
    const Isometry3d T = FpfhPrerejective(map, session, &conv);
    const double t = Since(t0);
    std::printf("| PCL FPFH + SampleConsensusPrerejective (0.5 m voxels, 50k iterations) | %s | %.3f m / %.3f deg | %.2f |\n",
                conv && TranslationError(T, p.T_map_session) < 0.5 && RotationErrorDeg(T, p.T_map_session) < 2.0 ? "yes (coarse, < 0.5 m / 2 deg)" : "no",
                TranslationError(T, p.T_map_session), RotationErrorDeg(T, p.T_map_session), t);
  }
  return 0;
}
