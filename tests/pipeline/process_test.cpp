// The whole offline pipeline on a small simulated block world: epoch 0's observable static
// surface as a survey-grade prior, epoch 1's session (scans, drifted poses, noisy labels,
// pedestrians and moving cars, a noisy initial guess) as the session.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <tuple>

#include <gtest/gtest.h>

#include "core/common/kdtree.h"
#include "core/eval/metrics.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/common/block_site.h"
#include "tests/common/test_support.h"

namespace mapkeep::pipeline {
namespace {

struct Fixture {
  sim::World world;
  sim::SimSession s0, s1;
  PointCloud prior;                      // epoch 0 observable static surface, labelled
  std::string session_dir;
  testing::TempDir tmp;
  eval::ChangeTruth truth;
  PointCloud gt1;                        // epoch 1 static surface observable by s0 or s1
};

Fixture* MakeFixture() {
  auto* f = new Fixture;
  auto w = testing::MakeBlockWorld(5);
  if (!w) return f;
  f->world = std::move(*w);
  sim::SessionParams sp;
  sp.num_scans = 16;
  sp.epoch = 0;
  sp.seed = 11;
  auto s0 = sim::SimulateSession(f->world, sp);
  EXPECT_TRUE(s0.ok()) << s0.status().ToString();
  f->s0 = std::move(s0).value();
  sp.epoch = 1;
  sp.seed = 12;
  auto s1 = sim::SimulateSession(f->world, sp);
  EXPECT_TRUE(s1.ok()) << s1.status().ToString();
  f->s1 = std::move(s1).value();

  sim::SurfaceParams surf;
  surf.spacing_m = 0.25;
  surf.max_positions = 12;
  const sim::SurfaceSamples g0 = sim::StaticSurface(f->world, 0, surf, {&f->s0});
  f->prior = g0.cloud.Filter(g0.observable);
  f->prior.RemoveFields(static_cast<FieldMask>(Field::kInstance));
  f->session_dir = f->tmp.File("session1");
  sim::WriteParams wr;
  wr.write_static_map = false;
  wr.write_changed_surfaces = false;
  Status st = sim::WriteSimulatedSession(f->session_dir, f->world, f->s1, wr);
  EXPECT_TRUE(st.ok()) << st.ToString();

  const sim::SurfaceSamples g1 = sim::StaticSurface(f->world, 1, surf, {&f->s0, &f->s1});
  f->gt1 = g1.cloud.Filter(g1.observable);
  const sim::SurfaceChange ch = sim::ChangedSurface(f->world, 0, 1, surf);
  // Only what the session could see can be asked of it.
  const sim::SurfaceSamples g1s = sim::StaticSurface(f->world, 1, surf, {&f->s1});
  const PointCloud seen1 = g1s.cloud.Filter(g1s.observable);
  KdTree3f seen_tree(seen1.points);
  for (const auto& p : ch.added.points)
    if (seen_tree.AnyWithin(p, 0.2f)) f->truth.added_surface.push_back(p);
  const sim::SurfaceSamples g0s = sim::StaticSurface(f->world, 0, surf, {&f->s1});
  const PointCloud seen0 = g0s.cloud.Filter(g0s.observable);
  KdTree3f seen0_tree(seen0.points);
  for (const auto& p : ch.removed.points)
    if (seen0_tree.AnyWithin(p, 0.2f)) f->truth.removed_surface.push_back(p);
  for (size_t i = 0; i < g0s.cloud.size(); ++i)
    if (!g0s.observable[i] && g0.observable[i]) f->truth.prior_unobserved.push_back(g0s.cloud.points[i]);
  return f;
}

const Fixture& Get() {
  static Fixture* f = [] {
    const auto t0 = std::chrono::steady_clock::now();
    Fixture* x = MakeFixture();
    std::printf("fixture %.1f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return x;
  }();
  return *f;
}

TEST(ProcessTest, SimulatedBlockWorldEpoch0To1) {
  const Fixture& f = Get();
  auto session = LoadMapInput(f.session_dir);
  ASSERT_TRUE(session.ok()) << session.status().ToString();
  EXPECT_FALSE(session->single_map);
  ASSERT_TRUE(session->start_time_s.has_value()) << "session.json started_at";
  EXPECT_EQ(session->T_frame_scan.size(), f.s1.scans.size());
  ASSERT_TRUE(session->initial_guess.has_value());
  const MapInput prior = MapInputFromCloud(f.prior, "epoch0");
  std::vector<std::string> stages;
  double last = -1;
  ProcessParams params;
  params.align.prefilter_voxel_m = 0.4f;
  auto out = RunProcess(prior, *session, params, [&](double frac, const char* stage) {
    EXPECT_GE(frac, last);
    last = frac;
    stages.emplace_back(stage);
  });
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  const ProcessReport& rep = out->report;
  EXPECT_EQ(last, 1.0);
  EXPECT_GE(stages.size(), 5u);
  EXPECT_TRUE(rep.alignment.accepted) << rep.alignment.rejection_reason;
  EXPECT_LT(TranslationError(rep.T_map_session, f.s1.T_map_session), 0.2);
  EXPECT_LT(RotationErrorDeg(rep.T_map_session, f.s1.T_map_session), 1.0);
  EXPECT_EQ(rep.session_observed_region, "rays");
  EXPECT_GE(rep.timings.size(), 4u);
  EXPECT_GT(rep.peak_rss_bytes, 0u);
  ASSERT_EQ(out->lifelong_map.change.size(), out->lifelong_map.size());
  ASSERT_TRUE(out->lifelong_map.has_label());
  EXPECT_EQ(out->lifelong_map.size(), rep.lifelong_points);

  // Contract (issue 21): a point the persistence stage removed never re-enters the lifelong map
  // through change detection, object completion or the co-existing merge: every lifelong point
  // is a point of the static prior or of the static session, exactly.
  {
    auto key = [](const Eigen::Vector3f& p) {
      return std::make_tuple(p.x(), p.y(), p.z());
    };
    std::set<std::tuple<float, float, float>> kept;
    for (const auto& p : out->static_prior.points) kept.insert(key(p));
    for (const auto& p : out->static_session.points) kept.insert(key(p));
    size_t foreign = 0;
    for (const auto& p : out->lifelong_map.points) foreign += kept.count(key(p)) == 0;
    EXPECT_EQ(foreign, 0u) << foreign << " lifelong points are in neither static map";
    EXPECT_LT(out->static_session.size(), session->cloud.size());  // persistence removed some
  }

  eval::MapQualityParams mq;
  mq.register_to_gt = false;
  mq.downsample_voxel_m = 0.05f;
  mq.compute_mme = false;
  mq.compute_awd = false;
  auto q = eval::EvaluateMapQuality(out->lifelong_map, f.gt1, mq);
  ASSERT_TRUE(q.ok()) << q.status().ToString();
  auto c = eval::EvaluateChanges(out->lifelong_map, f.truth);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  std::printf("block: coverage %.4f ghost %.4f removed_residue %.4f (%zu) added_coverage %.4f (%zu) "
              "unobserved_kept %.4f (%zu) lifelong %zu delta %zu CAR %.4f\n",
              q->per_tau[0].coverage, q->per_tau[0].ghost_ratio, c->removed_residue, c->removed_samples,
              c->added_coverage, c->added_samples, c->unobserved_kept, c->unobserved_samples,
              out->lifelong_map.size(), out->delta_map.size(), rep.change_area_ratio);
  for (const auto& t : rep.timings) std::printf("  %-14s %.2f s %.2f Mpts/s\n", t.stage.c_str(), t.seconds, t.points_per_s * 1e-6);
  std::printf("  prior %zu static %zu | session %zu static %zu | dyn %zu moving %zu qs %zu/%zu\n", rep.prior_points,
              rep.static_prior_points, rep.session_points, rep.static_session_points, rep.dynamic_removed,
              rep.moving_class_removed, rep.prior_quasi_static_removed, rep.session_quasi_static_removed);
  for (int k = 0; k < kNumChangeClasses; ++k)
    std::printf("  %-20s prior vox %zu session vox %zu lifelong pts %zu delta pts %zu\n", ChangeClassName(ChangeClass(k)),
                rep.prior_voxel_counts[k], rep.session_voxel_counts[k], rep.lifelong_point_counts[k], rep.delta_point_counts[k]);
  std::printf("  align error %.3f m %.3f deg path %s\n", TranslationError(rep.T_map_session, f.s1.T_map_session),
              RotationErrorDeg(rep.T_map_session, f.s1.T_map_session), rep.alignment.path.c_str());
  for (const PointCloud* m : {&out->static_prior, &out->static_session, &out->delta_map}) {
    auto qq = eval::EvaluateMapQuality(*m, f.gt1, mq);
    if (qq.ok()) std::printf("  part: %zu pts coverage %.4f ghost %.4f\n", m->size(), qq->per_tau[0].coverage, qq->per_tau[0].ghost_ratio);
  }
  if (std::getenv("MAPKEEP_DIAG")) {
    // Which class holds the residue / what did unobserved points become.
    KdTree3f lt(out->lifelong_map.points);
    KdTree3f prt(out->static_prior.points);
    auto pcls = [&](const std::vector<Eigen::Vector3f>& pts, const char* name) {
      std::array<size_t, 7> h{};
      for (const auto& p : pts) {
        uint32_t i; float d2;
        if (!lt.Nearest(p, &i, &d2) || d2 > 0.04f) { ++h[6]; continue; }
        ++h[out->lifelong_map.change[i]];
      }
      std::printf("  %s:", name);
      for (int k = 0; k < 7; ++k) std::printf(" %zu", h[k]);
      std::printf("  (classes 0..5 of nearest lifelong point within tau, then 'not within')\n");
    };
    pcls(f.truth.removed_surface, "removed");
    {
      const auto pos = f.s1.SensorPositionsMap();
      std::array<size_t, 8> dh{}, zh{};
      for (const auto& p : f.truth.removed_surface) {
        double best = 1e9;
        for (const auto& o : pos) best = std::min(best, (o - p.cast<double>()).norm());
        dh[std::min<size_t>(7, size_t(best / 10))]++;
        zh[std::min<size_t>(7, size_t(std::max(0.0f, p.z() - float(f.world.GroundHeight(p.x(), p.y())))))]++;
      }
      std::printf("  removed dist hist (10 m bins):");
      for (auto v : dh) std::printf(" %zu", v);
      std::printf("\n  removed height-above-ground hist (1 m):");
      for (auto v : zh) std::printf(" %zu", v);
      std::printf("\n");
      for (const auto& wc : f.world.changes) std::printf("  change epoch %d obj %u %s\n", wc.epoch, wc.object_id, wc.what.c_str());
    }
    pcls(f.truth.added_surface, "added");
    pcls(f.truth.prior_unobserved, "unobserved");
    size_t in_prior = 0;
    for (const auto& p : f.truth.prior_unobserved) in_prior += prt.AnyWithin(p, 0.2f);
    KdTree3f sst(out->static_session.points);
    size_t add_in_ss = 0;
    for (const auto& p : f.truth.added_surface) add_in_ss += sst.AnyWithin(p, 0.2f);
    std::printf("  added within tau of static session: %zu / %zu\n", add_in_ss, f.truth.added_surface.size());
    std::printf("  unobserved within tau of static prior: %zu / %zu; clusters %zu\n", in_prior, f.truth.prior_unobserved.size(), rep.clusters.size());
  }
  // Regression guards at the level measured on this block world (coverage 0.88, ghost 0.084,
  // unobserved_kept 0.985, removed_residue 0.63, added_coverage 0.53 on 2026-12-13); the
  // issue's acceptance figures (METRICS.md 2, 4) are measured by tests/bench/change_bench on
  // the campus preset and are NOT all met yet (see the issue-7 report).
  EXPECT_GE(q->per_tau[0].coverage, 0.8);
  EXPECT_LE(q->per_tau[0].ghost_ratio, 0.12);
  EXPECT_GE(c->unobserved_kept, 0.97);
  if (c->removed_samples > 50) {
    EXPECT_LE(c->removed_residue, 0.8);
  }
  if (c->added_samples > 50) {
    EXPECT_GE(c->added_coverage, 0.4);
  }
}

TEST(ProcessTest, StagesRedoChangeOnANewHead) {
  const Fixture& f = Get();
  auto session = LoadMapInput(f.session_dir);
  ASSERT_TRUE(session.ok());
  ProcessParams params;
  params.T_map_session = f.s1.T_map_session;  // alignment given: path "given"
  const MapInput prior = MapInputFromCloud(f.prior, "epoch0");
  auto al = AlignStage(prior, *session, params);
  ASSERT_TRUE(al.ok());
  EXPECT_EQ(al->path, "given");
  auto sm = BuildSessionMap(*session, al->T_map_session, params);
  ASSERT_TRUE(sm.ok()) << sm.status().ToString();
  auto pr = PersistenceStage(prior.cloud, *sm, params);
  ASSERT_TRUE(pr.ok()) << pr.status().ToString();
  auto ch = ChangeAndUpdateStage(pr->static_prior, pr->static_session, *sm, params);
  ASSERT_TRUE(ch.ok()) << ch.status().ToString();
  // The head moved (here: it became our own result); redoing change + update on it with the
  // same session finds (almost) nothing obsolete any more.
  auto pr2 = PersistenceStage(ch->lifelong_map, *sm, params);
  ASSERT_TRUE(pr2.ok());
  auto ch2 = ChangeAndUpdateStage(pr2->static_prior, pr2->static_session, *sm, params);
  ASSERT_TRUE(ch2.ok());
  const size_t ob1 = ch->prior_voxel_counts[size_t(ChangeClass::kObsolete)];
  const size_t ob2 = ch2->prior_voxel_counts[size_t(ChangeClass::kObsolete)];
  EXPECT_LT(ob2, ob1 / 2 + 5) << ob1 << " -> " << ob2;
  // The image detector runs through the same stage.
  params.detector = Detector::kImage;
  auto chi = ChangeAndUpdateStage(pr->static_prior, pr->static_session, *sm, params);
  ASSERT_TRUE(chi.ok()) << chi.status().ToString();
  EXPECT_GT(chi->lifelong_map.size(), pr->static_prior.size() / 2);
  EXPECT_GT(chi->change_area_ratio, 0.0);
}

// The first session of a map: in-session dynamic points go before version 1, static ones stay.
TEST(ProcessTest, FirstSessionRemovesInSessionDynamicPoints) {
  const Fixture& f = Get();
  auto session = LoadMapInput(f.session_dir);
  ASSERT_TRUE(session.ok()) << session.status().ToString();
  ProcessParams params;
  params.T_map_session = f.s1.T_map_session;  // the map frame of the truth, for the check
  auto out = FirstSession(*session, params);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  EXPECT_EQ(out->report.session_observed_region, "none");
  EXPECT_EQ(out->lifelong_map.size(), out->static_session.size());
  EXPECT_GT(out->report.dynamic_removed + out->report.moving_class_removed, 0u);
  std::vector<uint8_t> states;
  const PointCloud truth = sim::SessionCloudMap(f.s1, &states);
  ASSERT_EQ(states.size(), truth.size());
  KdTree3f kept(out->static_session.points);
  size_t dyn = 0, dyn_kept = 0, stat = 0, stat_kept = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    const bool k = kept.AnyWithin(truth.points[i], 0.05f);
    if (states[i] == static_cast<uint8_t>(sim::State::kDynamic)) ++dyn, dyn_kept += k;
    if (states[i] == static_cast<uint8_t>(sim::State::kStatic)) ++stat, stat_kept += k;
  }
  ASSERT_GT(dyn, 100u);
  // The raw session keeps all of them; "kept" counts a dynamic point within 5 cm of any kept
  // point, so feet and wheels on the road count as kept (measured ~0.6 on this world).
  EXPECT_LT(double(dyn_kept) / dyn, 0.8) << dyn_kept << " / " << dyn << " dynamic points kept";
  EXPECT_GT(double(stat_kept) / stat, 0.97) << stat_kept << " / " << stat << " static points kept";
}

// A map prior with the sight lines of the session it was built from is treated as that session
// of scans: the same session classes (step 7 asks the same beams whether they reached a new
// surface's space), where without them step 7 can only guess from the map's points.
TEST(ProcessTest, AMapPriorWithItsSessionsSightLinesIsTreatedAsItsScans) {
  const Fixture& f = Get();
  const std::string dir0 = f.tmp.File("session0");
  sim::WriteParams wr;
  wr.write_static_map = false;
  wr.write_changed_surfaces = false;
  ASSERT_TRUE(sim::WriteSimulatedSession(dir0, f.world, f.s0, wr).ok());
  auto scans0 = LoadMapInput(dir0);
  auto session = LoadMapInput(f.session_dir);
  ASSERT_TRUE(scans0.ok() && session.ok());
  ProcessParams params;
  params.T_map_session = f.s0.T_map_session.inverse() * f.s1.T_map_session;  // map frame = session 0's
  params.output_sight_lines = true;
  params.sight_line_spacing_m = 0.0f;  // every scan: the prior of scans uses them all
  auto as_scans = RunProcess(*scans0, *session, params);
  ASSERT_TRUE(as_scans.ok()) << as_scans.status().ToString();
  // Version 1 of a store: session 0 alone, cleaned, with its sight lines.
  ProcessParams first_params = params;
  first_params.T_map_session = Isometry3d::Identity();
  auto first = FirstSession(*scans0, first_params);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  ASSERT_EQ(first->sight_lines.num_scans(), f.s0.scans.size());
  MapInput map = MapInputFromCloud(first->lifelong_map, "version 1");
  map.cloud.RemoveFields(static_cast<FieldMask>(Field::kChange));
  map.start_time_s = scans0->start_time_s;
  ProcessParams with = params;
  with.prior_sight_lines = &first->sight_lines;
  auto as_map = RunProcess(map, *session, with);
  ASSERT_TRUE(as_map.ok()) << as_map.status().ToString();
  const auto& a = as_scans->report, &b = as_map->report;
  EXPECT_EQ(a.static_prior_points, b.static_prior_points);
  EXPECT_EQ(a.session_voxel_counts, b.session_voxel_counts);
  EXPECT_EQ(a.delta_point_counts, b.delta_point_counts);
  EXPECT_EQ(a.emerging_without_prior_behind, b.emerging_without_prior_behind);
  EXPECT_GT(b.emerging_without_prior_behind, 0u) << "step 7 found surface the prior never reached";
  // The run's own sight lines: session 1's scans (the prior's were given, not built).
  EXPECT_EQ(as_map->sight_lines.num_scans(), f.s1.scans.size());
  EXPECT_EQ(as_scans->sight_lines.num_scans(), f.s0.scans.size() + f.s1.scans.size());
  // Without them the map prior's step 7 decides otherwise.
  auto guessed = RunProcess(map, *session, params);
  ASSERT_TRUE(guessed.ok()) << guessed.status().ToString();
  EXPECT_NE(guessed->report.session_voxel_counts, b.session_voxel_counts);
}

TEST(ProcessTest, IsoTimesParseToUtcSeconds) {
  auto t = pipeline::ParseIsoTimeS("1970-01-02T00:00:00Z");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_DOUBLE_EQ(*t, 86400.0);
  t = pipeline::ParseIsoTimeS("2026-04-01T10:30:07Z");  // python: datetime(...).timestamp()
  ASSERT_TRUE(t.ok());
  EXPECT_DOUBLE_EQ(*t, 1775039407.0);
  t = pipeline::ParseIsoTimeS("2026-04-01T12:30:07.5+02:00");
  ASSERT_TRUE(t.ok());
  EXPECT_DOUBLE_EQ(*t, 1775039407.5);
  t = pipeline::ParseIsoTimeS("2000-03-01");  // after a leap day
  ASSERT_TRUE(t.ok());
  EXPECT_DOUBLE_EQ(*t, 951868800.0);
  for (const char* bad : {"", "2026-13-01", "2026-04-01T25:00", "yesterday", "2026-04-01T10:30:07Zjunk"})
    EXPECT_FALSE(pipeline::ParseIsoTimeS(bad).ok()) << bad;
}

// What the change stage's band rule leaves alone: the points of a prior cluster persistence
// kept static and matched with a session cluster, and no other.
TEST(ProcessTest, ConfirmedPriorPointsAreThoseOfObjectsSeenStanding) {
  persistence::PersistenceResult r;
  r.clusters.resize(4);
  r.clusters[0].in_prior = true;  // kept, matched: confirmed
  r.clusters[0].mpe_state = 1;
  r.clusters[0].associated = 3;
  r.clusters[1].in_prior = true;  // kept, not matched (history alone)
  r.clusters[1].mpe_state = 1;
  r.clusters[2].in_prior = true;  // matched but removed (it moved)
  r.clusters[2].mpe_state = 0;
  r.clusters[2].associated = 3;
  r.clusters[3].in_prior = false;  // the session's cluster
  r.clusters[3].mpe_state = 1;
  r.clusters[3].associated = 0;
  r.prior_cluster = {0, -1, 1, 2, 3, 0, 7};
  const std::vector<uint8_t> c = ConfirmedPriorPoints(r);
  EXPECT_EQ(c, (std::vector<uint8_t>{1, 0, 0, 0, 0, 1, 0}));
}

TEST(ProcessTest, BadInputsAreRejectedWithAReason) {
  const Fixture& f = Get();
  EXPECT_EQ(LoadMapInput(f.tmp.File("missing.pcd")).status().code(), StatusCode::kNotFound);
  auto session = LoadMapInput(f.session_dir);
  ASSERT_TRUE(session.ok());
  const ProcessParams defaults;
  auto r = RunProcess(MapInputFromCloud(PointCloud(), "empty"), *session, defaults);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("prior"), std::string::npos);
  // A session guessed 300 m away over nothing: the alignment gate rejects it.
  ProcessParams far;
  MapInput moved = *session;
  moved.initial_guess = MakeTransform(300, 300, 0, 0) * *session->initial_guess;
  far.align.coarse_if_guess_fails = false;
  auto r2 = RunProcess(MapInputFromCloud(f.prior, "epoch0"), moved, far);
  ASSERT_FALSE(r2.ok());
  EXPECT_EQ(r2.status().code(), StatusCode::kFailedPrecondition) << r2.status().ToString();
  EXPECT_FALSE(ParseDetector("octree").ok());
}

}  // namespace
}  // namespace mapkeep::pipeline
