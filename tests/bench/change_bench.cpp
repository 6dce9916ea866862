// change_bench: see tests/bench/change.cmake. Usage:
//   change_bench [--quick] [--preset block|campus|district] [--speed-points N] [--no-speed]
//                [--no-quality]
// Prints a markdown section on stdout (figures quoted in the issue-7 report).
#include <chrono>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>

#include "core/change/image_change.h"
#include "core/change/voxel_change.h"
#include "core/common/kdtree.h"
#include "core/eval/metrics.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/bench/baselines.h"

namespace mapkeep {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

struct Row {
  std::string name;
  size_t points = 0;
  double coverage = 0, ghost = 0, residue = 0, added = 0, unobserved = 0;
  double ac = 0, com = 0, cd = 0, mme = 0, awd = 0;
};

Row Evaluate(const std::string& name, const PointCloud& map, const PointCloud& gt, const eval::ChangeTruth& truth,
             bool mapeval) {
  Row r;
  r.name = name;
  r.points = map.size();
  eval::MapQualityParams mq;
  mq.register_to_gt = false;
  mq.downsample_voxel_m = 0.05f;
  mq.compute_mme = mapeval;
  mq.mme_max_points = 200000;
  mq.compute_awd = mapeval;
  auto q = eval::EvaluateMapQuality(map, gt, mq);
  if (q.ok()) {
    r.coverage = q->per_tau[0].coverage;
    r.ghost = q->per_tau[0].ghost_ratio;
    r.ac = q->per_tau[0].ac_m;
    r.com = q->per_tau[0].com;
    r.cd = q->chamfer_m;
    r.mme = q->mme;
    r.awd = q->awd.awd_m;
  } else {
    std::fprintf(stderr, "%s: %s\n", name.c_str(), q.status().ToString().c_str());
  }
  PointCloud plain = map;
  plain.change.clear();  // the metric counts what is in the map
  auto c = eval::EvaluateChanges(plain, truth);
  if (c.ok()) {
    r.residue = c->removed_residue;
    r.added = c->added_coverage;
    r.unobserved = c->unobserved_kept;
  }
  return r;
}

int Quality(sim::SitePreset preset, bool quick) {
  const auto t0 = Clock::now();
  sim::WorldParams wp;
  wp.preset = preset;
  wp.seed = 7;
  wp.num_epochs = 2;
  auto world = sim::GenerateWorld(wp);
  if (!world.ok()) return std::fprintf(stderr, "%s\n", world.status().ToString().c_str()), 1;
  sim::SessionParams sp;
  sp.num_scans = quick ? 16 : (preset == sim::SitePreset::kBlock ? 30 : 60);
  sp.scan_spacing_m = preset == sim::SitePreset::kBlock ? 2.0 : 4.0;
  sp.seed = 21;
  sp.epoch = 0;
  auto s0 = sim::SimulateSession(*world, sp);
  sp.epoch = 1;
  sp.seed = 22;
  auto s1 = sim::SimulateSession(*world, sp);
  if (!s0.ok() || !s1.ok()) return std::fprintf(stderr, "simulation failed\n"), 1;
  sim::SurfaceParams surf;
  surf.spacing_m = 0.2;
  surf.max_positions = 16;
  const sim::SurfaceSamples g0 = sim::StaticSurface(*world, 0, surf, {&*s0});
  const PointCloud prior = g0.cloud.Filter(g0.observable);
  const sim::SurfaceSamples g1 = sim::StaticSurface(*world, 1, surf, {&*s0, &*s1});
  const PointCloud gt1 = g1.cloud.Filter(g1.observable);
  eval::ChangeTruth truth;
  {
    const sim::SurfaceChange ch = sim::ChangedSurface(*world, 0, 1, surf);
    const sim::SurfaceSamples g1s = sim::StaticSurface(*world, 1, surf, {&*s1});
    const sim::SurfaceSamples g0s = sim::StaticSurface(*world, 0, surf, {&*s1});
    const PointCloud seen1 = g1s.cloud.Filter(g1s.observable), seen0 = g0s.cloud.Filter(g0s.observable);
    KdTree3f t1(seen1.points), t0s(seen0.points);
    for (const auto& p : ch.added.points)
      if (t1.AnyWithin(p, 0.2f)) truth.added_surface.push_back(p);
    for (const auto& p : ch.removed.points)
      if (t0s.AnyWithin(p, 0.2f)) truth.removed_surface.push_back(p);
    for (size_t i = 0; i < g0s.cloud.size(); ++i)
      if (!g0s.observable[i] && g0.observable[i]) truth.prior_unobserved.push_back(g0s.cloud.points[i]);
  }
  const double setup_s = Since(t0);

  // Session as the pipeline sees it: scans in the session frame with drifted poses.
  pipeline::MapInput session;
  session.single_map = false;
  session.initial_guess = s1->initial_guess;
  session.T_frame_scan = s1->T_session_scan;
  session.scan_times_s = s1->times_s;
  for (size_t i = 0; i < s1->scans.size(); ++i) {
    PointCloud sc = s1->scans[i];
    sc.scan_index.assign(sc.size(), static_cast<uint32_t>(i));
    TransformInPlace(sc, s1->T_session_scan[i]);
    session.cloud.Append(sc);
  }
  session.points_read = session.cloud.size();
  const pipeline::MapInput prior_in = pipeline::MapInputFromCloud(prior, "epoch0-survey");

  std::printf("\n## change (issue 7): %s epoch 0 -> 1\n\n", sim::SitePresetName(preset));
  std::printf("Prior: epoch 0's static surface observable by its session (survey-grade, 0.2 m samples, %zu points); "
              "session: epoch 1, %zu scans, %zu points, noisy guess; truth setup %.1f s.\n\n",
              prior.size(), s1->scans.size(), session.cloud.size(), setup_s);
  std::vector<Row> rows;
  pipeline::ProcessOutput voxel_out;
  for (auto det : {pipeline::Detector::kVoxel, pipeline::Detector::kImage}) {
    pipeline::ProcessParams pp;
    pp.detector = det;
    pp.align.prefilter_voxel_m = 0.3f;
    const auto t = Clock::now();
    auto out = pipeline::RunProcess(prior_in, session, pp);
    if (!out.ok()) {
      std::printf("process (%s) failed: %s\n", pipeline::DetectorName(det), out.status().ToString().c_str());
      return 1;
    }
    const auto& rep = out->report;
    std::printf("process, %s detector: %.1f s total, align %s (error %.3f m, %.3f deg), peak RSS %.0f MB\n\n",
                pipeline::DetectorName(det), Since(t), rep.alignment.path.c_str(),
                TranslationError(rep.T_map_session, s1->T_map_session),
                RotationErrorDeg(rep.T_map_session, s1->T_map_session), rep.peak_rss_bytes / 1e6);
    std::printf("| stage | s | points/s |\n|---|---|---|\n");
    for (const auto& st : rep.timings) std::printf("| %s | %.2f | %.3g |\n", st.stage.c_str(), st.seconds, st.points_per_s);
    std::printf("\nCAR %.4f; lifelong %zu points, delta %zu points\n\n", rep.change_area_ratio, rep.lifelong_points,
                rep.delta_points);
    rows.push_back(Evaluate(std::string("mapkeep (") + pipeline::DetectorName(det) + ")", out->lifelong_map, gt1, truth, true));
    if (det == pipeline::Detector::kVoxel) voxel_out = std::move(out).value();
  }
  // Baselines on the same inputs: the session map in the map frame (true-aligned by mapkeep's
  // estimate), raw (union / replace) as LT-mapper's input is a session map.
  PointCloud session_map = Transformed(session.cloud, voxel_out.report.T_map_session);
  bench::ObservedRegion region;
  for (const auto& p : s1->SensorPositionsMap()) region.sensor_positions.push_back(p.cast<float>());
  region.range_m = 30.0f;
  for (const auto& b : {bench::UnionBaseline(prior, session_map), bench::ReplaceBaseline(prior, session_map),
                        bench::SetDifferenceBaseline(prior, session_map, region),
                        bench::OctreeChangeBaseline(prior, session_map, region, 0.2f)})
    rows.push_back(Evaluate(b.name + " (" + std::to_string(b.seconds).substr(0, 5) + " s)", b.map, gt1, truth, true));
  std::printf("Plain metrics (METRICS.md 2, 4; tau 0.2 m; G = epoch 1 static surface observable by either session):\n\n");
  std::printf("| map | points | coverage | ghost_ratio | removed_residue | added_coverage | unobserved_kept |\n|---|---|---|---|---|---|---|\n");
  for (const auto& r : rows)
    std::printf("| %s | %zu | %.4f | %.4f | %.4f | %.4f | %.4f |\n", r.name.c_str(), r.points, r.coverage, r.ghost,
                r.residue, r.added, r.unobserved);
  std::printf("\nMapEval-compatible (METRICS.md 1; 0.05 m downsampling, no registration, tau 0.2 m):\n\n");
  std::printf("| map | AC (m) | COM | CD (m) | MME | AWD (m) |\n|---|---|---|---|---|---|\n");
  for (const auto& r : rows)
    std::printf("| %s | %.4f | %.4f | %.4f | %.3f | %.4f |\n", r.name.c_str(), r.ac, r.com, r.cd, r.mme, r.awd);
  return 0;
}

// Two synthetic static maps of ~n points each: ground with relief + boxes; the session lost 10%
// of the boxes and gained as many.
void SyntheticPair(size_t n, PointCloud& prior, PointCloud& session) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  const float extent = 400.0f;
  struct B { Eigen::Vector3f lo, hi; };
  std::vector<B> boxes, gone, fresh;
  for (int i = 0; i < 600; ++i) {
    const Eigen::Vector3f c(u(rng) * extent, u(rng) * extent, 0);
    const Eigen::Vector3f h(2 + 6 * u(rng), 2 + 6 * u(rng), 2 + 10 * u(rng));
    B b{c - Eigen::Vector3f(h.x(), h.y(), 0), c + h};
    (i % 10 == 0 ? gone : i % 10 == 1 ? fresh : boxes).push_back(b);
  }
  auto fill = [&](PointCloud& c, const std::vector<B>& bs, uint32_t seed) {
    std::mt19937 r(seed);
    std::uniform_real_distribution<float> v(0.0f, 1.0f);
    std::normal_distribution<float> noise(0.0f, 0.02f);
    c.points.reserve(n);
    c.label.reserve(n);
    const size_t ground = n * 6 / 10;
    for (size_t i = 0; i < ground; ++i) {
      const float x = v(r) * extent, y = v(r) * extent;
      c.points.emplace_back(x, y, 0.5f * std::sin(x * 0.02f) * std::cos(y * 0.03f) + noise(r));
      c.label.push_back(40);
    }
    const size_t per_box = (n - ground) / bs.size();
    for (const auto& b : bs)
      for (size_t k = 0; k < per_box; ++k) {
        Eigen::Vector3f p(b.lo.x() + v(r) * (b.hi.x() - b.lo.x()), b.lo.y() + v(r) * (b.hi.y() - b.lo.y()),
                          v(r) * b.hi.z());
        const int face = static_cast<int>(v(r) * 5);
        if (face == 0) p.x() = b.lo.x(); else if (face == 1) p.x() = b.hi.x();
        else if (face == 2) p.y() = b.lo.y(); else if (face == 3) p.y() = b.hi.y(); else p.z() = b.hi.z();
        c.points.push_back(p + Eigen::Vector3f(noise(r), noise(r), noise(r)));
        c.label.push_back(50);
      }
  };
  std::vector<B> pb = boxes, sb = boxes;
  pb.insert(pb.end(), gone.begin(), gone.end());
  sb.insert(sb.end(), fresh.begin(), fresh.end());
  fill(prior, pb, 5);
  fill(session, sb, 6);
}

int Speed(size_t n) {
  PointCloud prior, session;
  auto t = Clock::now();
  SyntheticPair(n, prior, session);
  std::printf("\n## change (issue 7): speed on two synthetic static maps\n\n");
  std::printf("%zu + %zu points (400 m x 400 m ground + 600 boxes, 10%% removed, 10%% added), generated in %.1f s; "
              "observed region: everywhere (detector cost only). Debian 12 VM, 2 cores, 24 GiB.\n\n",
              prior.size(), session.size(), Since(t));
  std::printf("| method | s | points/s (both maps) | obsolete | emerging |\n|---|---|---|---|---|\n");
  const double total = double(prior.size() + session.size());
  const auto every = change::ObservedRegion::Everywhere();
  change::VoxelChangeParams vp;
  vp.voxel_size_m = 0.5f;
  t = Clock::now();
  auto vc = change::DetectVoxelChanges(prior, session, every, every, vp);
  const double tv_detect = Since(t);
  if (!vc.ok()) return std::fprintf(stderr, "%s\n", vc.status().ToString().c_str()), 1;
  auto vu = change::UpdateMap(prior, session, *vc, vp);
  const double tv = Since(t);
  std::printf("| mapkeep voxel 0.5 m (detect) | %.2f | %.3g | %zu vox | %zu vox |\n", tv_detect, total / tv_detect,
              vc->prior_voxel_counts[size_t(ChangeClass::kObsolete)], vc->session_voxel_counts[size_t(ChangeClass::kEmerging)]);
  std::printf("| mapkeep voxel 0.5 m (detect + update) | %.2f | %.3g | %zu pts | %zu pts |\n", tv, total / tv,
              vu.ok() ? vu->delta_point_counts[size_t(ChangeClass::kObsolete)] : 0,
              vu.ok() ? vu->delta_point_counts[size_t(ChangeClass::kEmerging)] : 0);
  vc = Status::Internal("freed");
  vu = Status::Internal("freed");
  change::ImageChangeParams ip;
  ip.resolution_m = 0.25;
  t = Clock::now();
  auto ic = change::DetectImageChanges(prior, session, every, every, ip);
  const double ti = Since(t);
  if (ic.ok()) {
    size_t ob = 0, em = 0;
    for (uint8_t c : ic->prior_class) ob += c == uint8_t(ChangeClass::kObsolete);
    for (uint8_t c : ic->session_class) em += c == uint8_t(ChangeClass::kEmerging);
    std::printf("| mapkeep image 0.25 m px (detect + back-projection) | %.2f | %.3g | %zu pts | %zu pts |\n", ti, total / ti, ob, em);
  }
  ic = Status::Internal("freed");
  bench::ObservedRegion region;
  region.sensor_positions = {{200, 200, 0}};
  region.range_m = 1e6f;
  t = Clock::now();
  const bench::BaselineOutput oc = bench::OctreeChangeBaseline(prior, session, region, 0.5f);
  const double to = Since(t);
  std::printf("| PCL OctreePointCloudChangeDetector 0.5 m, both ways | %.2f | %.3g | %zu pts | %zu pts |\n", to,
              total / to, oc.removed.size(), oc.added.size());
  t = Clock::now();
  const bench::BaselineOutput oc1 = bench::OctreeChangeBaseline(prior, session, region, 0.1f);
  const double to1 = Since(t);
  std::printf("| PCL OctreePointCloudChangeDetector 0.1 m, both ways | %.2f | %.3g | %zu pts | %zu pts |\n", to1,
              total / to1, oc1.removed.size(), oc1.added.size());
  std::printf("\nRatios in this run: PCL octree 0.5 m / mapkeep voxel = %.1fx; mapkeep voxel / image = %.1fx.\n"
              "Peak RSS %.0f MB.\n",
              to / tv, tv / ti, pipeline::PeakRssBytes() / 1e6);
  return 0;
}

}  // namespace
}  // namespace mapkeep

int main(int argc, char** argv) {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // partial sections survive a crash or a timeout
  bool quick = false, speed = true, quality = true;
  size_t n = 10'000'000;
  mapkeep::sim::SitePreset preset = mapkeep::sim::SitePreset::kCampus;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") quick = true;
    else if (a == "--no-speed") speed = false;
    else if (a == "--no-quality") quality = false;
    else if (a == "--speed-points" && i + 1 < argc) n = std::stoull(argv[++i]);
    else if (a == "--preset" && i + 1 < argc) {
      auto p = mapkeep::sim::ParseSitePreset(argv[++i]);
      if (!p.ok()) return std::fprintf(stderr, "%s\n", p.status().ToString().c_str()), 2;
      preset = *p;
    } else {
      std::fprintf(stderr, "usage: change_bench [--quick] [--preset block|campus|district] [--speed-points N] "
                           "[--no-speed] [--no-quality]\n");
      return 2;
    }
  }
  if (quick) {
    preset = mapkeep::sim::SitePreset::kBlock;
    n = std::min<size_t>(n, 1'000'000);
  }
  int rc = 0;
  if (quality) rc |= mapkeep::Quality(preset, quick);
  if (speed) rc |= mapkeep::Speed(n);
  return rc;
}
