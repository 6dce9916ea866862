// Streaming sessions (issue 22): a session read and processed in chunks of scans. The memory
// the pipeline holds must not grow with the session's length (the same loop driven four times
// holds about what it holds driven once), a session that fits in one chunk is processed
// exactly as before, and a chunked run agrees with the unchunked one.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <unordered_set>

#include <gtest/gtest.h>

#include "core/common/voxel_hash.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/common/block_site.h"
#include "tests/common/test_support.h"

namespace mapkeep::pipeline {
namespace {

struct Site {
  sim::World world;
  double route_m = 0.0;
  MapInput prior;           // epoch 0 driven once around the loop, map frame, 0.05 m voxels
  std::string one_loop;     // epoch 1, once around the loop
  std::string four_loops;   // epoch 1, the same loop four times (the same footprint)
  size_t one_loop_points = 0;
  testing::TempDir tmp;
};

constexpr int kScansPerLoop = 18;

sim::LidarParams Lidar() {
  sim::LidarParams l;
  l.beams = 16;
  l.azimuth_resolution_deg = 1.0;
  return l;
}

Result<sim::SimSession> Drive(const Site& s, int epoch, int loops) {
  sim::SessionParams sp;
  sp.epoch = epoch;
  sp.seed = 21 + static_cast<uint64_t>(epoch);
  sp.num_scans = kScansPerLoop * loops;
  sp.scan_spacing_m = s.route_m / kScansPerLoop;
  sp.route_start_m = 0.0;
  if (epoch == 0) {
    sp.session_frame_at_start = false;
    sp.session_shift_max_m = 0.0;
    sp.session_yaw_max_deg = 0.0;
    sp.write_initial_guess = false;
  }
  return sim::SimulateSession(s.world, sp, Lidar());
}

Site* MakeSite() {
  auto* s = new Site;
  constexpr uint64_t kSeed = 3;
  auto w = testing::MakeBlockWorld(kSeed);
  if (!w) return s;
  s->world = std::move(*w);
  const auto& r = s->world.route_xy_m;
  for (size_t k = 0; k < r.size(); ++k) s->route_m += (r[(k + 1) % r.size()] - r[k]).norm();
  std::printf("block world seed %llu: route %.0f m\n", static_cast<unsigned long long>(kSeed), s->route_m);
  auto s0 = Drive(*s, 0, 1);
  EXPECT_TRUE(s0.ok()) << s0.status().ToString();
  PointCloud prior;
  for (size_t i = 0; i < s0->scans.size(); ++i) {
    PointCloud sc = s0->scans[i];
    sc.instance.clear();
    TransformInPlace(sc, s0->T_map_session * s0->T_session_scan_true[i]);
    prior.Append(sc);
  }
  s->prior = MapInputFromCloud(VoxelDownsample(prior, 0.05f), "prior");
  if (auto t = ParseIsoTimeS(s0->started_at); t.ok()) s->prior.start_time_s = *t;
  sim::WriteParams wr;
  wr.write_static_map = false;
  wr.write_changed_surfaces = false;
  for (int loops : {1, 4}) {
    auto s1 = Drive(*s, 1, loops);
    EXPECT_TRUE(s1.ok()) << s1.status().ToString();
    const std::string dir = s->tmp.File(loops == 1 ? "one_loop" : "four_loops");
    const Status st = sim::WriteSimulatedSession(dir, s->world, *s1, wr);
    EXPECT_TRUE(st.ok()) << st.ToString();
    (loops == 1 ? s->one_loop : s->four_loops) = dir;
  }
  auto one = LoadMapInput(s->one_loop);
  EXPECT_TRUE(one.ok());
  s->one_loop_points = one->cloud.size();
  return s;
}

const Site& Get() {
  static Site* s = MakeSite();
  return *s;
}

void ExpectSameCloud(const PointCloud& a, const PointCloud& b, const char* what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  EXPECT_EQ(a.fields(), b.fields()) << what;
  for (size_t i = 0; i < a.size(); ++i)
    if (a.points[i] != b.points[i]) {
      ADD_FAILURE() << what << ": point " << i << " differs";
      return;
    }
  EXPECT_EQ(a.label, b.label) << what;
  EXPECT_EQ(a.change, b.change) << what;
  EXPECT_EQ(a.intensity, b.intensity) << what;
  EXPECT_EQ(a.scan_index, b.scan_index) << what;
}

TEST(StreamTest, ChunksOfADirectoryAreTheWholeSession) {
  const Site& s = Get();
  auto whole = LoadMapInput(s.one_loop);
  ASSERT_TRUE(whole.ok()) << whole.status().ToString();
  auto st = OpenSessionStream(s.one_loop);
  ASSERT_TRUE(st.ok()) << st.status().ToString();
  ASSERT_EQ(st->num_scans(), whole->T_frame_scan.size());
  EXPECT_TRUE(st->header.cloud.empty());
  size_t read = 0, dropped = 0;
  PointCloud joined;
  for (size_t a = 0; a < st->num_scans(); a += 7) {
    auto c = st->read(a, std::min(a + 7, st->num_scans()), &read, &dropped);
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    joined.Append(*c);
  }
  ExpectSameCloud(joined, whole->cloud, "chunks joined vs LoadMapInput");
  EXPECT_EQ(read, whole->points_read);
  EXPECT_EQ(dropped, whole->dropped_invalid);
  // The in-memory view reads the same scans.
  const SessionStream mem = StreamOf(*whole);
  auto part = mem.read(3, 9, nullptr, nullptr);
  ASSERT_TRUE(part.ok());
  auto part_dir = st->read(3, 9, nullptr, nullptr);
  ASSERT_TRUE(part_dir.ok());
  ExpectSameCloud(*part, *part_dir, "StreamOf vs the directory");
}

TEST(StreamTest, ASessionInOneChunkIsProcessedExactlyAsBefore) {
  const Site& s = Get();
  ProcessParams pp;  // default budget: the session is far below it
  auto whole = LoadMapInput(s.one_loop, pp.ingest);
  ASSERT_TRUE(whole.ok());
  auto ss = LoadSessionForProcess(s.one_loop, pp);
  ASSERT_TRUE(ss.ok()) << ss.status().ToString();
  EXPECT_FALSE(ss->streamed);
  auto before = RunProcess(s.prior, *whole, pp);
  auto after = RunProcess(s.prior, *ss, pp);
  ASSERT_TRUE(before.ok()) << before.status().ToString();
  ASSERT_TRUE(after.ok()) << after.status().ToString();
  EXPECT_EQ(after->report.stream_chunks, 0u);
  ExpectSameCloud(after->lifelong_map, before->lifelong_map, "lifelong");
  ExpectSameCloud(after->delta_map, before->delta_map, "delta");
  ExpectSameCloud(after->static_prior, before->static_prior, "static prior");
  ExpectSameCloud(after->static_session, before->static_session, "static session");
}

struct KeyHash {
  size_t operator()(const VoxelKey& k) const { return HashVoxelKey(k); }
};
using VoxelSet = std::unordered_set<VoxelKey, KeyHash>;
// Occupied voxels of a cloud.
VoxelSet Voxels(const PointCloud& c, float v) {
  VoxelSet out;
  for (const auto& p : c.points) out.insert(ToVoxelKey(p, 1.0f / v));
  return out;
}
double Covered(const VoxelSet& of, const VoxelSet& by) {
  size_t n = 0;
  for (const auto& k : of) n += by.count(k);
  return of.empty() ? 1.0 : double(n) / of.size();
}

TEST(StreamTest, AChunkedRunAgreesWithTheUnchunkedOne) {
  const Site& s = Get();
  ProcessParams whole_p;
  auto whole_in = LoadSessionForProcess(s.one_loop, whole_p);
  ASSERT_TRUE(whole_in.ok());
  auto whole = RunProcess(s.prior, *whole_in, whole_p);
  ASSERT_TRUE(whole.ok()) << whole.status().ToString();
  ProcessParams chunked_p;
  chunked_p.stream_chunk_points = s.one_loop_points / 3 + 1;  // three or four chunks of a few scans
  auto chunked_in = LoadSessionForProcess(s.one_loop, chunked_p);
  ASSERT_TRUE(chunked_in.ok());
  ASSERT_TRUE(chunked_in->streamed);
  EXPECT_EQ(chunked_in->session_points, s.one_loop_points);
  auto chunked = RunProcess(s.prior, *chunked_in, chunked_p);
  ASSERT_TRUE(chunked.ok()) << chunked.status().ToString();
  const ProcessReport& rc = chunked->report;
  const ProcessReport& rw = whole->report;
  EXPECT_GE(rc.stream_chunks, 3u);
  // One alignment for the session, from its summary: the same pose within the GICP's noise.
  EXPECT_LT((rc.T_map_session.translation() - rw.T_map_session.translation()).norm(), 0.03);
  EXPECT_LT(Eigen::AngleAxisd(rc.T_map_session.linear().transpose() * rw.T_map_session.linear()).angle(), 0.002);
  // The lifelong maps hold the same surface: the 0.2 m voxels of each are (nearly all) in the other.
  const auto vw = Voxels(whole->lifelong_map, 0.2f), vc = Voxels(chunked->lifelong_map, 0.2f);
  EXPECT_GT(Covered(vw, vc), 0.95);
  EXPECT_GT(Covered(vc, vw), 0.95);
  // Fields as the unchunked run's (the provenance tags gone, scan_index the session's).
  EXPECT_EQ(chunked->lifelong_map.fields(), whole->lifelong_map.fields());
  EXPECT_EQ(chunked->delta_map.fields(), whole->delta_map.fields());
  EXPECT_EQ(chunked->static_prior.fields(), whole->static_prior.fields());
  EXPECT_EQ(chunked->static_session.fields(), whole->static_session.fields());
  for (uint32_t si : chunked->static_session.scan_index) ASSERT_LT(si, uint32_t{kScansPerLoop});
  EXPECT_GE(*std::max_element(chunked->static_session.scan_index.begin(), chunked->static_session.scan_index.end()),
            uint32_t{kScansPerLoop * 2 / 3});
  // Change classes from the prior's point of view: the same shares in both runs, and a point a
  // chunk added keeps a session point's class (never "previously explored" or "obsolete", which
  // a later chunk would give it as part of its prior).
  for (size_t k = 1; k < kNumChangeClasses; ++k) {
    const double sw = double(rw.lifelong_point_counts[k]) / whole->lifelong_map.size();
    const double sc = double(rc.lifelong_point_counts[k]) / chunked->lifelong_map.size();
    EXPECT_NEAR(sc, sw, 0.02) << ChangeClassName(static_cast<ChangeClass>(k));
  }
  VoxelSet session_points;
  for (const auto& p : chunked->static_session.points) session_points.insert(ToVoxelKey(p, 1000.0f));
  size_t session_classes_wrong = 0, prior_classes_wrong = 0, session_in_lifelong = 0;
  for (size_t i = 0; i < chunked->lifelong_map.size(); ++i) {
    const auto c = static_cast<ChangeClass>(chunked->lifelong_map.change[i]);
    const bool from_session = session_points.count(ToVoxelKey(chunked->lifelong_map.points[i], 1000.0f)) > 0;
    session_in_lifelong += from_session;
    if (from_session) session_classes_wrong += c == ChangeClass::kPreviouslyExplored || c == ChangeClass::kObsolete;
    else prior_classes_wrong += c == ChangeClass::kNewlyExplored || c == ChangeClass::kEmerging;
  }
  EXPECT_GE(session_in_lifelong, chunked->static_session.size());
  EXPECT_LT(session_classes_wrong, chunked->lifelong_map.size() / 1000);
  EXPECT_LT(prior_classes_wrong, chunked->lifelong_map.size() / 1000);  // a prior point 1 mm from a session one
  const auto kNew = static_cast<size_t>(ChangeClass::kNewlyExplored), kCo = static_cast<size_t>(ChangeClass::kCoExisting);
  const double new_w = double(rw.lifelong_point_counts[kNew]), new_c = double(rc.lifelong_point_counts[kNew]);
  const double co_w = double(rw.lifelong_point_counts[kCo]), co_c = double(rc.lifelong_point_counts[kCo]);
  // In-session dynamic removal works within each chunk: at least as many points go (a moving
  // object at a chunk's end is still in the next chunk's view).
  EXPECT_GT(rc.dynamic_removed + rc.moving_class_removed + rc.isolated_movable_removed, 0u);
  // The static prior: the prior's points persistence kept, as unchunked (each chunk's
  // persistence judges the prior objects it sees); it holds every prior point of the lifelong map.
  EXPECT_LE(chunked->static_prior.size(), s.prior.cloud.size());
  EXPECT_GE(chunked->static_prior.size(), chunked->lifelong_map.size() - chunked->static_session.size());
  EXPECT_NEAR(double(chunked->static_prior.size()) / whole->static_prior.size(), 1.0, 0.02);
  std::printf("whole: lifelong %zu, delta %zu, static prior %zu, new %.0f, co %.0f; chunked (%zu chunks): lifelong "
              "%zu, delta %zu, static prior %zu, new %.0f, co %.0f, removed later %zu\n",
              whole->lifelong_map.size(), whole->delta_map.size(), whole->static_prior.size(), new_w, co_w,
              rc.stream_chunks, chunked->lifelong_map.size(), chunked->delta_map.size(),
              chunked->static_prior.size(), new_c, co_c, rc.stream_session_points_removed_later);
}

TEST(StreamTest, MemoryDoesNotGrowWithTheSessionsLength) {
  const Site& s = Get();
  ProcessParams p;
  // Chunks of a third of a loop, for both sessions: both are streamed the same way.
  p.stream_chunk_points = s.one_loop_points / 3 + 1;
  size_t held[2] = {0, 0}, points[2] = {0, 0};
  for (int k = 0; k < 2; ++k) {
    auto in = LoadSessionForProcess(k == 0 ? s.one_loop : s.four_loops, p);
    ASSERT_TRUE(in.ok()) << in.status().ToString();
    ASSERT_TRUE(in->streamed);
    points[k] = in->session_points;
    auto out = RunProcess(s.prior, *in, p);
    ASSERT_TRUE(out.ok()) << out.status().ToString();
    held[k] = out->report.peak_points_held;
    std::printf("%s: %zu session points, %zu chunks, peak held %zu points (map %zu, summary %zu)\n",
                k == 0 ? "one loop" : "four loops", points[k], out->report.stream_chunks, held[k],
                out->lifelong_map.size(), in->input.cloud.size());
  }
  ASSERT_GT(points[1], 3.5 * points[0]);  // four times the scans, about four times the points
  // Held whole, the points would grow 4x; streamed, what is held (chunk + map + summary) grows
  // only where later loops sample surface the first did not reach at map resolution.
  EXPECT_LT(double(held[1]), 2.0 * double(held[0])) << held[1] << " vs " << held[0];
}

}  // namespace
}  // namespace mapkeep::pipeline
