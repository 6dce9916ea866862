// Voxel change detection on ray-cast synthetic worlds: a box removed, a box added, a box that
// stays, and a region behind a wall that the session never saw.
#include <array>
#include <random>
#include <set>

#include <gtest/gtest.h>

#include "core/change/observation.h"
#include "core/change/voxel_change.h"
#include "core/change/voxelize.h"
#include "core/common/kdtree.h"
#include "tests/change/synthetic_world.h"

namespace mapkeep::change {
namespace {

using testworld::Box;
using testworld::InBox;
using testworld::World;

// ---- Voxelize ----
TEST(VoxelizeTest, CentroidNormalAndLabelVote) {
  PointCloud c;
  c.AddFields(static_cast<FieldMask>(Field::kLabel));
  // A tilted plane inside voxel (0,0,0) of size 1: z = 0.5 + 0.2 x, 5x5 samples; 16 of them
  // labelled building, 9 vegetation.
  int n = 0;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j, ++n) {
      const float x = 0.1f + 0.2f * i, y = 0.1f + 0.2f * j;
      c.points.emplace_back(x, y, 0.4f + 0.2f * x);
      c.label.push_back(n < 16 ? semantic::kBuilding : semantic::kVegetation);
    }
  c.points.emplace_back(1.5f, 0.5f, 0.5f);  // a second voxel with one point
  c.label.push_back(semantic::kCar);
  const SemanticVoxelGrid g = Voxelize(c, {.voxel_size_m = 1.0f});
  ASSERT_EQ(g.size(), 2u);
  const uint32_t v = g.groups.index.Find(VoxelKey{0, 0, 0});
  ASSERT_NE(v, VoxelMap::kEmpty);
  EXPECT_EQ(g.count(v), 25u);
  EXPECT_NEAR(g.centroids[v].x(), 0.5f, 1e-5);
  EXPECT_NEAR(g.centroids[v].y(), 0.5f, 1e-5);
  EXPECT_NEAR(g.centroids[v].z(), 0.5f, 1e-5);
  const Eigen::Vector3f expected = Eigen::Vector3f(-0.2f, 0.0f, 1.0f).normalized();
  EXPECT_NEAR(std::abs(g.normals[v].dot(expected)), 1.0f, 1e-5);
  EXPECT_EQ(g.labels[v], semantic::kBuilding);
  const uint32_t w = g.groups.index.Find(VoxelKey{1, 0, 0});
  ASSERT_NE(w, VoxelMap::kEmpty);
  EXPECT_TRUE(g.normals[w].isZero()) << "one point has no normal";
  EXPECT_EQ(g.labels[w], semantic::kCar);
}

// ---- DDA traversal ----
TEST(TraverseVoxelsTest, VisitsEverySampledVoxelInOrderWithUnitSteps) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-20.0f, 20.0f);
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector3f a(u(rng), u(rng), u(rng) * 0.2f), b(u(rng), u(rng), u(rng) * 0.2f);
    const float inv = 1.0f / 0.5f;
    std::vector<VoxelKey> visited;
    double last_t = -1;
    TraverseVoxels(a, b, inv, [&](const VoxelKey& k, double t) {
      visited.push_back(k);
      EXPECT_GE(t, last_t);
      last_t = t;
    });
    ASSERT_FALSE(visited.empty());
    EXPECT_EQ(visited.front(), ToVoxelKey(a, inv));
    EXPECT_EQ(visited.back(), ToVoxelKey(b, inv));
    for (size_t i = 1; i < visited.size(); ++i) {
      const int dist = std::abs(visited[i].x - visited[i - 1].x) + std::abs(visited[i].y - visited[i - 1].y) +
                       std::abs(visited[i].z - visited[i - 1].z);
      ASSERT_EQ(dist, 1) << "steps are to face neighbours";
    }
    auto less = [](const VoxelKey& p, const VoxelKey& q) {
      return std::tie(p.x, p.y, p.z) < std::tie(q.x, q.y, q.z);
    };
    std::set<VoxelKey, decltype(less)> set(visited.begin(), visited.end(), less);
    // Brute force: dense samples along the segment (away from voxel corners) are all visited.
    for (int s = 0; s <= 4000; ++s) {
      const Eigen::Vector3f p = a + (b - a) * (s / 4000.0f);
      const Eigen::Vector3f q = p * inv;
      const Eigen::Vector3f frac = q.array() - q.array().floor();
      if ((frac.array() < 1e-3f).any() || (frac.array() > 1 - 1e-3f).any()) continue;
      ASSERT_TRUE(set.count(ToVoxelKey(p, inv))) << "trial " << trial << " sample " << s;
    }
  }
}

TEST(CastRaysTest, RejectsBadScanIndexWithMessage) {
  std::vector<Eigen::Vector3f> pts = {{1, 0, 0}, {2, 0, 0}};
  std::vector<uint32_t> scans = {0, 3};
  std::vector<Eigen::Vector3f> origins = {{0, 0, 0}};
  auto r = CastRays(pts, scans, origins);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("point 1 has scan index 3"), std::string::npos) << r.status().ToString();
  auto r2 = CastRays(pts, {0}, origins);
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("2 endpoints but 1 scan indices"), std::string::npos);
}

TEST(CastRaysTest, FreeAlongTheRayHitAtTheEnd) {
  std::vector<Eigen::Vector3f> pts = {{10.25f, 0.25f, 0.25f}};
  auto r = CastRays(pts, {0}, {{0.25f, 0.25f, 0.25f}}, {.voxel_size_m = 0.5f, .free_margin_voxels = 2.0f, .num_threads = 1});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->State(VoxelKey{20, 0, 0}), kObservedHit);
  // Voxel 19 is entered 0.75 m before the hit: inside the 1 m (2 voxel) margin, not free.
  EXPECT_EQ(r->State(VoxelKey{19, 0, 0}), 0) << "inside the free margin";
  for (int x = 0; x <= 18; ++x) EXPECT_EQ(r->State(VoxelKey{x, 0, 0}), kObservedFree) << x;
  EXPECT_EQ(r->State(VoxelKey{21, 0, 0}), 0) << "behind the hit";
  EXPECT_EQ(r->State(VoxelKey{5, 1, 0}), 0);
}

TEST(CastRaysTest, CountsScansNotBeams) {
  // Scan 0: three returns through voxel x=4 (different endpoint voxels); scan 1: one; scan 2
  // ends in voxel x=4.
  std::vector<Eigen::Vector3f> pts = {{8.1f, 0.2f, 0.2f}, {8.6f, 0.2f, 0.2f}, {9.1f, 0.2f, 0.2f},
                                      {9.6f, 0.2f, 0.2f}, {2.2f, 0.2f, 0.2f}};
  std::vector<uint32_t> scans = {0, 0, 0, 1, 2};
  std::vector<Eigen::Vector3f> origins = {{0.2f, 0.2f, 0.2f}, {0.3f, 0.2f, 0.2f}, {0.2f, 0.2f, 0.2f}};
  auto r = CastRays(pts, scans, origins, {.voxel_size_m = 0.5f, .min_range_m = 0.1f, .num_threads = 2});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->FreeCountAt({2.2f, 0.2f, 0.2f}), 2);
  EXPECT_EQ(r->HitCountAt({2.2f, 0.2f, 0.2f}), 1);
  EXPECT_EQ(r->StateAt({2.2f, 0.2f, 0.2f}), kObservedFree | kObservedHit);
  EXPECT_EQ(r->rays_cast(), 5u);
}

// ---- The synthetic scene ----
struct Scene {
  World prior_world, session_world;
  Box removed, added, kept, hidden, wall;
  PointCloud prior_map, session_map;
  std::vector<Eigen::Vector3f> session_origins;
};

Scene MakeScene() {
  Scene s;
  s.removed = {{4, -1, 0}, {6, 1, 2.5f}, semantic::kOtherStructure, 1};
  s.added = {{-1, 5, 0}, {1, 7, 2.0f}, semantic::kBuilding, 2};
  s.kept = {{-6, -1, 0}, {-4, 1, 3.0f}, semantic::kBuilding, 3};
  s.wall = {{14, -20, 0}, {14.5f, 20, 6.0f}, semantic::kBuilding, 4};
  s.hidden = {{17, -1, 0}, {19, 1, 2.0f}, semantic::kOtherStructure, 5};  // behind the wall
  s.prior_world.ground_half_extent_m = 24;
  s.prior_world.boxes = {s.removed, s.kept, s.wall, s.hidden};
  s.session_world.ground_half_extent_m = 24;
  // The session world lost `removed` AND `hidden`, gained `added`; it never sees behind the wall.
  s.session_world.boxes = {s.added, s.kept, s.wall};
  testworld::Lidar dense;  // a survey-like prior: more beams, also scanned from behind the wall
  dense.azimuth_steps = 1440;
  dense.elevation_steps = 48;
  dense.max_range_m = 30;
  s.prior_map = testworld::ScanAll(
      s.prior_world, {{0, -8, 1.5f}, {0, 8, 1.5f}, {-10, 0, 1.5f}, {10, -4, 1.5f}, {20, 0, 1.5f}, {20, 5, 1.5f}}, dense);
  testworld::Lidar sparse;
  sparse.max_range_m = 25;
  for (int i = 0; i < 6; ++i) s.session_origins.emplace_back(-10.0f + 4.0f * i, -3.0f, 1.8f);
  s.session_origins.emplace_back(0.0f, 10.0f, 1.8f);
  s.session_map = testworld::ScanAll(s.session_world, s.session_origins, sparse);
  return s;
}

const Scene& GetScene() {
  static const Scene scene = MakeScene();
  return scene;
}

// CastRaysAt is CastRays asked at the query points only: same bits and counts there, nothing
// elsewhere, and far fewer voxel steps (empty blocks are skipped). Queries on the prior's
// surface, on points in the air, in sky above the scene and behind the wall.
TEST(CastRaysAtTest, SameBitsAndCountsAsTheFullCastAtTheQueryPoints) {
  const Scene& s = GetScene();
  std::vector<Eigen::Vector3f> query = s.prior_map.points;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-24.0f, 24.0f), h(0.0f, 12.0f);
  for (int i = 0; i < 20000; ++i) query.emplace_back(u(rng), u(rng), h(rng));
  for (int threads : {1, 2}) {
    RayCastParams rp;
    rp.num_threads = threads;
    rp.no_return_range_m = 30.0f;
    auto full = CastRays(s.session_map.points, s.session_map.scan_index, s.session_origins, rp);
    auto at = CastRaysAt(s.session_map.points, s.session_map.scan_index, s.session_origins, query, rp);
    ASSERT_TRUE(full.ok() && at.ok());
    size_t observed = 0, differ = 0;
    for (const Eigen::Vector3f& q : query) {
      const uint8_t a = full->StateAt(q), b = at->StateAt(q);
      observed += a != 0;
      const bool d = a != b || full->FreeCountAt(q) != at->FreeCountAt(q) || full->HitCountAt(q) != at->HitCountAt(q);
      differ += d;
    }
    EXPECT_GT(observed, query.size() / 4) << "the scene is mostly observed";
    // Both walks are exact DDAs; where a ray passes within rounding of a voxel edge or of the
    // free margin's end the two may step differently (10 of 292 k points here).
    EXPECT_LE(differ, query.size() / 10000) << "of " << query.size() << " query points, threads " << threads;
    EXPECT_EQ(at->rays_cast(), full->rays_cast());
    EXPECT_LE(at->size(), full->size());
    EXPECT_EQ(at->StateAt({0.1f, 0.1f, 40.0f}), 0) << "no query voxel there";
  }
  // Where the queries are few, the rays step over the empty blocks: the kept box alone.
  std::vector<Eigen::Vector3f> box_only;
  for (const Eigen::Vector3f& p : s.prior_map.points)
    if (InBox(p, s.kept, 0.05f) && p.z() > 0.3f) box_only.push_back(p);
  ASSERT_GT(box_only.size(), 100u);
  auto full = CastRays(s.session_map.points, s.session_map.scan_index, s.session_origins);
  auto few = CastRaysAt(s.session_map.points, s.session_map.scan_index, s.session_origins, box_only);
  ASSERT_TRUE(full.ok() && few.ok());
  EXPECT_LT(few->voxels_traversed() * 4, full->voxels_traversed());
  size_t seen = 0;
  for (const Eigen::Vector3f& q : box_only) {
    EXPECT_EQ(few->StateAt(q), full->StateAt(q));
    seen += few->StateAt(q) != 0;
  }
  EXPECT_GT(seen, box_only.size() / 2);
  auto bad = CastRaysAt(s.session_map.points, {0}, s.session_origins, query);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("scan indices"), std::string::npos);
}

struct Detection {
  VoxelChangeResult changes;
  MapUpdate update;
};

Detection RunDetection(const Scene& s, const VoxelChangeParams& params, bool sight = false) {
  auto rays = CastRays(s.session_map.points, s.session_map.scan_index, s.session_origins,
                       {.voxel_size_m = 0.25f});
  EXPECT_TRUE(rays.ok()) << rays.status().ToString();
  const ObservedRegion session_observed = ObservedRegion::FromRays(std::move(rays).value());
  const ObservedRegion prior_observed = ObservedRegion::FromFootprint(Footprint2D(s.prior_map.points, 2.0f, 1));
  auto views = BuildScanViews(s.session_map.points, s.session_map.scan_index, s.session_origins);
  EXPECT_TRUE(views.ok()) << views.status().ToString();
  auto changes = DetectVoxelChanges(s.prior_map, s.session_map, session_observed, prior_observed, params,
                                    sight ? &*views : nullptr);
  EXPECT_TRUE(changes.ok()) << changes.status().ToString();
  auto update = UpdateMap(s.prior_map, s.session_map, *changes, params);
  EXPECT_TRUE(update.ok()) << update.status().ToString();
  return {std::move(changes).value(), std::move(update).value()};
}

// Share of `cloud` points inside box b whose change class is c.
double ShareInBox(const PointCloud& cloud, const std::vector<uint8_t>& cls, const Box& b, ChangeClass c,
                  size_t* n_out = nullptr) {
  size_t n = 0, k = 0;
  for (size_t i = 0; i < cloud.size(); ++i)
    if (cloud.instance[i] == static_cast<uint32_t>(b.id + 1)) {
      ++n;
      k += cls[i] == static_cast<uint8_t>(c);
    }
  if (n_out) *n_out = n;
  return n ? double(k) / n : 0.0;
}

size_t CountInBox(const PointCloud& cloud, const Box& b) {
  size_t n = 0;
  for (const auto& p : cloud.points) n += InBox(p, b);
  return n;
}

class VoxelChangeBothWays : public ::testing::TestWithParam<bool> {};
INSTANTIATE_TEST_SUITE_P(Sight, VoxelChangeBothWays, ::testing::Bool(),
                         [](const ::testing::TestParamInfo<bool>& param_info) { return param_info.param ? "LineOfSight" : "ObservedRegion"; });

TEST_P(VoxelChangeBothWays, RemovedAddedKeptAndUnseenBoxes) {
  const Scene& s = GetScene();
  const Detection d = RunDetection(s, {}, GetParam());
  const auto prior_cls = PointClasses(d.changes.prior_grid, d.changes.prior_class, s.prior_map.size());
  const auto session_cls = PointClasses(d.changes.session_grid, d.changes.session_class, s.session_map.size());
  size_t n = 0;
  EXPECT_GE(ShareInBox(s.prior_map, prior_cls, s.removed, ChangeClass::kObsolete, &n), 0.9);
  EXPECT_GT(n, 500u);
  EXPECT_GE(ShareInBox(s.session_map, session_cls, s.added, ChangeClass::kEmerging, &n), 0.9);
  EXPECT_GT(n, 200u);
  EXPECT_GE(ShareInBox(s.prior_map, prior_cls, s.kept, ChangeClass::kCoExisting, &n), 0.9);
  EXPECT_EQ(ShareInBox(s.prior_map, prior_cls, s.hidden, ChangeClass::kPreviouslyExplored, &n), 1.0)
      << "the session never saw behind the wall: nothing there may be called obsolete";
  EXPECT_GT(n, 200u);

  // The lifelong map: the removed box is gone (only the ground-level band of its bottom voxels
  // may remain), the added, kept and hidden boxes are there.
  const PointCloud& m = d.update.lifelong_map;
  ASSERT_EQ(m.change.size(), m.size());
  Box removed_upper = s.removed;
  removed_upper.lo.z() = 0.6f;
  if (GetParam())  // line of sight keeps the few points no beam saw through (checked below)
    EXPECT_LE(CountInBox(m, removed_upper), CountInBox(s.prior_map, removed_upper) / 30);
  else
    EXPECT_EQ(CountInBox(m, removed_upper), 0u);
  EXPECT_GT(CountInBox(m, s.added), 200u);
  EXPECT_GT(CountInBox(m, s.kept), 500u);
  EXPECT_EQ(CountInBox(m, s.hidden), CountInBox(s.prior_map, s.hidden));
  // Delta map: the removed box's points (obsolete) and the added box's points (emerging).
  EXPECT_GT(CountInBox(d.update.delta_map, removed_upper), 300u);
  EXPECT_GT(d.update.delta_point_counts[size_t(ChangeClass::kEmerging)], 200u);

  // Ground is not changed: under 2% of prior ground points are obsolete.
  size_t ground = 0, ground_obsolete = 0;
  for (size_t i = 0; i < s.prior_map.size(); ++i)
    if (s.prior_map.instance[i] == 0) {
      ++ground;
      ground_obsolete += prior_cls[i] == uint8_t(ChangeClass::kObsolete);
    }
  EXPECT_LT(double(ground_obsolete) / ground, 0.02) << ground_obsolete << " / " << ground;
}

TEST(VoxelChangeTest, CoexistPoliciesKeepTheDensePrior) {
  const Scene& s = GetScene();
  VoxelChangeParams p;
  p.coexist = CoexistPolicy::kKeepPrior;
  const Detection keep_prior = RunDetection(s, p);
  p.coexist = CoexistPolicy::kKeepSession;
  const Detection keep_session = RunDetection(s, p);
  p.coexist = CoexistPolicy::kMergeByDensity;
  const Detection merge = RunDetection(s, p);
  const size_t kept_prior = CountInBox(s.prior_map, s.kept);
  // keep_prior and merge (the prior is denser here) keep every prior point of the kept box.
  EXPECT_GE(CountInBox(keep_prior.update.lifelong_map, s.kept), kept_prior);
  EXPECT_GE(CountInBox(merge.update.lifelong_map, s.kept), kept_prior);
  // keep_session replaces shared voxels by the sparser session's points.
  EXPECT_LT(keep_session.update.lifelong_map.size(), keep_prior.update.lifelong_map.size());
  EXPECT_GT(keep_session.update.prior_points_dropped_coexisting, 0u);
  EXPECT_EQ(keep_prior.update.prior_points_dropped_coexisting, 0u);
  // Whatever the policy, the dense prior's point count dominates the merged map's ground.
  EXPECT_GE(merge.update.lifelong_map.size(), keep_session.update.lifelong_map.size());
}

TEST_P(VoxelChangeBothWays, NothingChangesWhenTheSessionSeesTheSameWorld) {
  const Scene& s = GetScene();
  testworld::Lidar sparse;
  sparse.max_range_m = 25;
  Scene same = s;
  same.session_world = s.prior_world;
  same.session_map = testworld::ScanAll(same.session_world, s.session_origins, sparse);
  const Detection d = RunDetection(same, {}, GetParam());
  const size_t obsolete = d.changes.prior_voxel_counts[size_t(ChangeClass::kObsolete)];
  EXPECT_LT(obsolete, d.changes.prior_grid.size() / 100) << obsolete;
  // Far ground falls between the prior's beam rings (its footprint says "mapped" but it holds
  // no points there), so emerging ground is expected; structure must not emerge.
  size_t emerging_structure = 0;
  for (size_t v = 0; v < d.changes.session_grid.size(); ++v)
    emerging_structure += d.changes.session_class[v] == uint8_t(ChangeClass::kEmerging) &&
                          d.changes.session_grid.labels[v] != semantic::kRoad;
  EXPECT_LT(emerging_structure, d.changes.session_grid.size() / 200) << emerging_structure;
}

// ScanViews: one scan before a wall at x = 10 (ideal LiDAR, ground z = 0).
TEST(ScanViewsTest, ThroughHitOccludedAndGrazing) {
  World w;
  w.ground_half_extent_m = 30;
  w.boxes = {{{10, -10, 0}, {11, 10, 5}, semantic::kBuilding, 0}};
  testworld::Lidar l;
  l.azimuth_steps = 1800;
  l.elevation_steps = 64;
  const std::vector<Eigen::Vector3f> origins = {{0, 0, 1.5f}};
  const PointCloud scan = testworld::ScanAll(w, origins, l);
  auto v = BuildScanViews(scan.points, scan.scan_index, origins, {.pixel_deg = 0.4f});
  ASSERT_TRUE(v.ok()) << v.status().ToString();
  const Eigen::Vector3f wall_n(1, 0, 0), up(0, 0, 1), o = origins[0];
  // Test points on the lines of actual returns (so that their pixel holds a beam): a wall
  // return near (10, 0.3, 2) and ground returns near 3 m and 9 m.
  auto nearest_return = [&](const Eigen::Vector3f& q) {
    Eigen::Vector3f best = scan.points[0];
    for (const auto& p : scan.points)
      if ((p - q).squaredNorm() < (best - q).squaredNorm()) best = p;
    return best;
  };
  const Eigen::Vector3f wall = nearest_return({10, 0.3f, 2.0f});
  ASSERT_NEAR(wall.x(), 10.0f, 1e-3f);
  // In front of the wall, in the open: the beam went on to the wall.
  SightTally t = v->Look(o + 0.6f * (wall - o), wall_n);
  EXPECT_EQ(t.through, 1);
  EXPECT_EQ(t.hit + t.occluded, 0);
  // On the wall: hit. Behind it: occluded.
  t = v->Look(wall, wall_n);
  EXPECT_EQ(t.hit, 1);
  EXPECT_EQ(t.through + t.occluded, 0);
  t = v->Look(o + 1.4f * (wall - o), wall_n);
  EXPECT_EQ(t.occluded, 1);
  EXPECT_EQ(t.through + t.hit, 0);
  // Ground at ~9 m: ~9.5 deg incidence, below min_incidence_deg -> no evidence either way,
  // although a point 1 m short of that return lies "in front" of it.
  const Eigen::Vector3f g9 = nearest_return({9.0f, 0.3f, 0.0f});
  ASSERT_NEAR(g9.z(), 0.0f, 1e-3f);
  t = v->Look(g9 - (g9 - o).normalized(), up);
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  // Ground at ~3 m (~27 deg): hit.
  t = v->Look(nearest_return({3.0f, 0.3f, 0.0f}), up);
  EXPECT_EQ(t.hit, 1);
  // Open sky behind the sensor (no wall, no return): a no-return beam saw free space up to
  // min(no_return_range_m, 0.95 x the scan's longest return), so a point 6 m out along it is
  // seen through; 35 m out (beyond what this small scene's scan ever returned from), not.
  const float el = 10.0f * float(M_PI) / 180.0f, az = 179.0f * float(M_PI) / 180.0f;
  const Eigen::Vector3f sky(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
  t = v->Look(o + 6.0f * sky, Eigen::Vector3f::Zero());
  EXPECT_EQ(t.through, 1);
  EXPECT_EQ(t.hit + t.occluded, 0);
  t = v->Look(o + 35.0f * sky, Eigen::Vector3f::Zero());
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  ScanViewParams no_sky;
  no_sky.no_return_through = false;
  auto v2 = BuildScanViews(scan.points, scan.scan_index, origins, no_sky);
  ASSERT_TRUE(v2.ok());
  t = v2->Look(o + 6.0f * sky, Eigen::Vector3f::Zero());
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  // Out of the scan's reach: nothing.
  t = v->Look({-80, 0, 1.6f}, wall_n);
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  EXPECT_FALSE(BuildScanViews(scan.points, std::vector<uint32_t>(scan.size(), 3), origins).ok());
}

// through_radius_m: a pixel is an angle, so 60 m out one 0.4 deg pixel spans 0.42 m; a point in
// the far corner of the pixel of a beam that went on to 80 m is ~0.5 m from that beam. With the
// radius that beam is no evidence about it; a point 0.06 m from the beam is still seen through.
TEST(ScanViewsTest, ThroughRadiusLimitsEvidenceToBeamsPassingNearThePoint) {
  const double pix = 0.4 * M_PI / 180.0;
  auto dir = [&](double az_px, double el_px) {  // pixel coordinates (fractional) -> unit vector
    const double az = az_px * pix - M_PI, el = el_px * pix - M_PI / 2;
    return Eigen::Vector3f(float(std::cos(el) * std::cos(az)), float(std::cos(el) * std::sin(az)), float(std::sin(el)));
  };
  const int k = 500, m = 230;  // a pixel somewhat above the horizon
  const Eigen::Vector3f o(0, 0, 0), beam = dir(k + 0.1, m + 0.1);
  // The beam, plus returns in the neighbouring pixels (so no pixel here is a no-return one).
  std::vector<Eigen::Vector3f> ends = {80.0f * beam};
  for (int da = -3; da <= 3; ++da)
    for (int de = -3; de <= 3; ++de)
      if (da || de) ends.push_back(80.0f * dir(k + da + 0.5, m + de + 0.5));
  const std::vector<uint32_t> scan(ends.size(), 0);
  const Eigen::Vector3f far_corner = 60.0f * dir(k + 0.9, m + 0.9);
  const Eigen::Vector3f near_beam = 60.0f * dir(k + 0.2, m + 0.2);
  ASSERT_GT(far_corner.cross(beam).norm(), 0.4f);  // the geometry this test is about
  ASSERT_LT(near_beam.cross(beam).norm(), 0.1f);
  auto any = BuildScanViews(ends, scan, {o}, {.pixel_deg = 0.4f, .through_radius_m = 0.0f});
  auto near = BuildScanViews(ends, scan, {o}, {.pixel_deg = 0.4f, .through_radius_m = 0.2f});
  ASSERT_TRUE(any.ok() && near.ok());
  EXPECT_EQ(any->Look(far_corner, Eigen::Vector3f::Zero()).through, 1);
  const SightTally t = near->Look(far_corner, Eigen::Vector3f::Zero());
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  EXPECT_EQ(any->Look(near_beam, Eigen::Vector3f::Zero()).through, 1);
  EXPECT_EQ(near->Look(near_beam, Eigen::Vector3f::Zero()).through, 1);
  // The beam counted is reported: its scan's origin and the direction of its return (sub-pixel
  // position, 1/255 of a pixel), not the line to the point asked.
  std::vector<SightBeam> beams;
  near->Look(near_beam, Eigen::Vector3f::Zero(), nullptr, &beams);
  ASSERT_EQ(beams.size(), 1u);
  EXPECT_LT((beams[0].origin - o).norm(), 1e-6f);
  EXPECT_LT(beams[0].dir.cross(beam).norm(), 0.02f * float(pix));
  EXPECT_GT(beams[0].dir.cross(near_beam.normalized()).norm(), 0.1f * float(pix));
  beams.clear();
  near->Look(80.0f * beam, Eigen::Vector3f::Zero(), nullptr, &beams);
  EXPECT_TRUE(beams.empty()) << "a hit is not a beam through";
  // A hit is not limited: the beam's own return 80 m out is a surface for both.
  EXPECT_EQ(near->Look(80.0f * beam, Eigen::Vector3f::Zero()).hit, 1);
  EXPECT_GT(near->memory_bytes(), any->memory_bytes());
}

// no_return_guard_bins: a car's top (returns up to 3 deg elevation, 10 m out) ends inside a 2 deg
// no-return bin; the empty bin just above it is no evidence with the guard, while open sky
// three bins further up still is. (A ring of ground returns and a tall tower elsewhere give the
// scan the elevation span the no-return rule needs.)
TEST(ScanViewsTest, NoReturnGuardBinsKeepTheBinsNextToASurface) {
  auto at = [](double az_deg, double el_deg, double r) {
    const double az = az_deg * M_PI / 180.0, el = el_deg * M_PI / 180.0;
    return Eigen::Vector3f(float(r * std::cos(el) * std::cos(az)), float(r * std::cos(el) * std::sin(az)), float(r * std::sin(el)));
  };
  std::vector<Eigen::Vector3f> ends;
  for (double az = -180; az < 180; az += 0.2) ends.push_back(at(az, -10, 20));                 // ground ring
  for (double az = 80; az <= 100; az += 0.2)
    for (double el = 0; el <= 30; el += 0.5) ends.push_back(at(az, el, 20));                    // tower
  for (double az = -5; az <= 5; az += 0.2)
    for (double el = 0.25; el <= 3.0; el += 0.5) ends.push_back(at(az, el, 10));                // car top
  const std::vector<uint32_t> scan(ends.size(), 0);
  const std::vector<Eigen::Vector3f> origin = {Eigen::Vector3f::Zero()};
  auto plain = BuildScanViews(ends, scan, origin, {.pixel_deg = 0.4f, .no_return_guard_bins = 0});
  auto guarded = BuildScanViews(ends, scan, origin, {.pixel_deg = 0.4f, .no_return_guard_bins = 1});
  ASSERT_TRUE(plain.ok() && guarded.ok());
  const Eigen::Vector3f above_car = at(0.3, 4.5, 10), sky = at(0.3, 12.5, 10), none = Eigen::Vector3f::Zero();
  EXPECT_EQ(plain->Look(above_car, none).through, 1);
  const SightTally t = guarded->Look(above_car, none);
  EXPECT_EQ(t.through + t.hit + t.occluded, 0);
  EXPECT_EQ(plain->Look(sky, none).through, 1);
  EXPECT_EQ(guarded->Look(sky, none).through, 1);
  // The car's own returns are hits either way.
  EXPECT_EQ(guarded->Look(at(0.1, 1.25, 10), none).hit, 1);
}

// Line of sight: a box the session cannot see past (behind the wall) stays even when the
// comparison calls it changed; in an obsolete voxel exactly the points seen as a surface at
// least as often as seen through stay (an occluded-only point goes with its voxel).
TEST(VoxelChangeTest, LineOfSightKeepsWhatNoBeamSawThrough) {
  const Scene& s = GetScene();
  const Detection d = RunDetection(s, {}, true);
  ASSERT_EQ(d.changes.prior_point_removed.size(), s.prior_map.size());
  ASSERT_EQ(d.changes.prior_sight.size(), d.changes.prior_grid.size());
  size_t hidden_removed = 0, removed_removed = 0, removed_n = 0;
  for (size_t i = 0; i < s.prior_map.size(); ++i) {
    if (s.prior_map.instance[i] == uint32_t(s.hidden.id + 1)) hidden_removed += d.changes.prior_point_removed[i];
    if (s.prior_map.instance[i] == uint32_t(s.removed.id + 1) && s.prior_map.points[i].z() > 0.6f) {
      ++removed_n;
      removed_removed += d.changes.prior_point_removed[i];
    }
  }
  EXPECT_EQ(hidden_removed, 0u);
  EXPECT_GE(double(removed_removed) / removed_n, 0.95) << removed_removed << " / " << removed_n;
  // The hidden box is a change candidate (no session structure near it) without sight.
  EXPECT_GT(d.changes.candidates_without_sight, 0u);
  // The per-point rule, checked against the views themselves.
  auto views = BuildScanViews(s.session_map.points, s.session_map.scan_index, s.session_origins);
  ASSERT_TRUE(views.ok());
  const auto& g = d.changes.prior_grid;
  size_t checked = 0, kept_with_hits = 0;
  for (size_t v = 0; v < g.size(); ++v) {
    if (d.changes.prior_class[v] != static_cast<uint8_t>(ChangeClass::kObsolete)) continue;
    for (uint32_t k = g.groups.offsets[v]; k < g.groups.offsets[v + 1]; ++k) {
      const uint32_t i = g.groups.order[k];
      const SightTally t = views->Look(s.prior_map.points[i], g.normals[v]);
      const bool keep = t.hit > 0 && t.hit >= t.through;
      EXPECT_EQ(d.changes.prior_point_removed[i], keep ? 0 : 1) << "point " << i << " t" << t.through << " h" << t.hit
                                                                << " o" << t.occluded;
      ++checked;
      kept_with_hits += keep;
    }
  }
  EXPECT_GT(checked, 100u);
  EXPECT_LT(kept_with_hits, checked);
}

// Object completion (step 6): a demolished tall building whose upper storeys and roof no
// session beam reached goes whole once its lower part was seen through; the unseen upper
// storeys and roof of a standing building of the same shape (whose lower part the session hit)
// stay. A demolished annex built against the standing building joins the two unseen tops into
// one component that touches the standing building's seen walls: nothing of it is taken (the
// annex's top stays, the conservative side). Without completion the demolished building's top
// stays in the map.
TEST(VoxelChangeTest, ObjectCompletionTakesTheUnseenRestOfARemovedBuildingOnly) {
  const Box demolished{{6, -2, 0}, {10, 2, 12}, semantic::kBuilding, 1};
  const Box standing{{-12, -2, 0}, {-8, 2, 12}, semantic::kBuilding, 2};
  const Box annex{{-8, -1, 0}, {-6, 1, 10}, semantic::kBuilding, 3};
  World prior_world, session_world;
  prior_world.ground_half_extent_m = session_world.ground_half_extent_m = 30;
  prior_world.boxes = {demolished, standing, annex};
  session_world.boxes = {standing};
  testworld::Lidar survey;  // the prior also saw the roofs, from above
  survey.azimuth_steps = 1440;
  survey.elevation_steps = 64;
  survey.elevation_min_deg = -85;
  survey.elevation_max_deg = 30;
  const PointCloud prior = testworld::ScanAll(
      prior_world, {{0, -14, 1.5f}, {0, 14, 1.5f}, {0, 0, 25}, {20, 0, 1.5f}, {-20, 0, 1.5f}}, survey);
  testworld::Lidar sparse;  // beams up to 15 deg: from 6-8 m they end below z = 4 on the faces
  sparse.max_range_m = 30;
  std::vector<Eigen::Vector3f> origins;
  for (int i = 0; i < 7; ++i) origins.emplace_back(-9.0f + 3.0f * i, -8.0f, 1.8f);
  const PointCloud session = testworld::ScanAll(session_world, origins, sparse);
  auto rays = CastRays(session.points, session.scan_index, origins, {.voxel_size_m = 0.25f});
  ASSERT_TRUE(rays.ok());
  const ObservedRegion observed = ObservedRegion::FromRays(std::move(rays).value());
  const ObservedRegion prior_observed = ObservedRegion::FromFootprint(Footprint2D(prior.points, 2.0f, 1));
  auto views = BuildScanViews(session.points, session.scan_index, origins);
  ASSERT_TRUE(views.ok());
  auto run = [&](bool complete) {
    VoxelChangeParams p;
    p.complete_objects = complete;
    auto ch = DetectVoxelChanges(prior, session, observed, prior_observed, p, &*views);
    EXPECT_TRUE(ch.ok()) << ch.status().ToString();
    auto up = UpdateMap(prior, session, *ch, p);
    EXPECT_TRUE(up.ok()) << up.status().ToString();
    return std::make_pair(std::move(ch).value(), std::move(up).value());
  };
  Box demolished_top = demolished, standing_top = standing;
  demolished_top.lo.z() = standing_top.lo.z() = 6.0f;  // no session beam came near
  const size_t n_dem_top = CountInBox(prior, demolished_top), n_std_top = CountInBox(prior, standing_top);
  ASSERT_GT(n_dem_top, 500u);
  ASSERT_GT(n_std_top, 500u);
  const auto [with, with_map] = run(true);
  const auto [without, without_map] = run(false);
  // Without completion most of the demolished top stays (not seen through); with it, at most 2%.
  EXPECT_GT(CountInBox(without_map.lifelong_map, demolished_top), n_dem_top / 2);
  EXPECT_LE(CountInBox(with_map.lifelong_map, demolished_top), n_dem_top / 50)
      << "completed " << with.voxels_completed << " voxels in " << with.objects_completed << " objects";
  EXPECT_GE(with.objects_completed, 1u);
  // The standing building's unseen top stays whole either way: every prior point there is
  // still in the lifelong map.
  auto prior_kept_in = [&](const PointCloud& map, const Box& b) {
    KdTree3f t(map.points);
    size_t n = 0;
    for (const auto& p : prior.points) n += InBox(p, b) && t.AnyWithin(p, 1e-4f);
    return n;
  };
  EXPECT_EQ(prior_kept_in(with_map.lifelong_map, standing_top), n_std_top);
  EXPECT_EQ(prior_kept_in(without_map.lifelong_map, standing_top), n_std_top);
  Box annex_top = annex;
  annex_top.lo.z() = 6.0f;
  const size_t n_annex_top = CountInBox(prior, annex_top);
  ASSERT_GT(n_annex_top, 100u);
  EXPECT_GT(prior_kept_in(with_map.lifelong_map, annex_top), n_annex_top / 2);
  // Completed voxels are obsolete and in the delta map; the ground is untouched.
  size_t completed = 0;
  for (size_t v = 0; v < with.prior_grid.size(); ++v)
    if (with.prior_sight[v] == 3) {
      ++completed;
      EXPECT_EQ(with.prior_class[v], static_cast<uint8_t>(ChangeClass::kObsolete));
      EXPECT_EQ(with.prior_grid.labels[v], semantic::kBuilding);
    }
  EXPECT_EQ(completed, with.voxels_completed);
  EXPECT_GE(CountInBox(with_map.delta_map, demolished_top), n_dem_top - n_dem_top / 50);
  size_t ground_prior = 0, ground_kept = 0;
  KdTree3f life(with_map.lifelong_map.points);
  for (size_t i = 0; i < prior.size(); ++i)
    if (prior.instance[i] == 0 && std::abs(prior.points[i].x()) < 14 && std::abs(prior.points[i].y()) < 6) {
      ++ground_prior;
      ground_kept += life.AnyWithin(prior.points[i], 0.3f);
    }
  EXPECT_GT(ground_prior, 1000u);
  EXPECT_GE(ground_kept, ground_prior * 99 / 100);
  // A completed voxel's points of a left-out kind stay (the terrain at a wall's foot shares the
  // wall's voxels): relabel a few points of completed voxels as terrain and run again.
  PointCloud relabelled = prior;
  std::vector<uint32_t> terrain;
  for (size_t v = 0; v < with.prior_grid.size() && terrain.size() < 20; ++v) {
    if (with.prior_sight[v] != 3) continue;
    const uint32_t k0 = with.prior_grid.groups.offsets[v];
    if (with.prior_grid.groups.offsets[v + 1] - k0 < 4) continue;
    const uint32_t i = with.prior_grid.groups.order[k0];
    if (!with.prior_point_removed[i]) continue;
    relabelled.label[i] = semantic::kTerrain;  // one of >= 4: the voxel's vote stays building
    terrain.push_back(i);
  }
  ASSERT_GE(terrain.size(), 10u);
  VoxelChangeParams p;
  auto ch2 = DetectVoxelChanges(relabelled, session, observed, prior_observed, p, &*views);
  ASSERT_TRUE(ch2.ok());
  EXPECT_EQ(ch2->voxels_completed, with.voxels_completed);
  for (uint32_t i : terrain) EXPECT_FALSE(ch2->prior_point_removed[i]) << "terrain point " << i << " erased";
  size_t removed_before = 0, removed_after = 0;
  for (size_t i = 0; i < prior.size(); ++i) {
    removed_before += with.prior_point_removed[i];
    removed_after += ch2->prior_point_removed[i];
  }
  EXPECT_EQ(removed_after, removed_before - terrain.size());
}

// Merge by density fills the denser side's empty sub-cells with the sparser side's points.
TEST(VoxelChangeTest, MergeByDensityKeepsTheSparserSideWhereTheDenserIsEmpty) {
  PointCloud prior, session;
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  // One flat 0.5 m voxel at z = 0.25: the prior covers x < 0.25 (sub-cells 0-2 of 5 along x),
  // the denser session a 0.05 m grid over the whole voxel.
  for (int i = 0; i < 30; ++i) prior.points.emplace_back(0.25f * u(rng), 0.5f * u(rng), 0.25f);
  for (int i = 0; i < 10; ++i)
    for (int j = 0; j < 10; ++j) session.points.emplace_back(0.025f + 0.05f * i, 0.025f + 0.05f * j, 0.25f);
  const auto every = ObservedRegion::Everywhere();
  VoxelChangeParams p;
  auto ch = DetectVoxelChanges(prior, session, every, every, p);
  ASSERT_TRUE(ch.ok()) << ch.status().ToString();
  ASSERT_EQ(ch->prior_class[0], uint8_t(ChangeClass::kCoExisting));
  auto merged = UpdateMap(prior, session, *ch, p);
  ASSERT_TRUE(merged.ok());
  EXPECT_EQ(merged->lifelong_map.size(), 100u) << "session wins; the prior's points sharing its sub-cells go";
  EXPECT_EQ(merged->prior_points_dropped_coexisting, 30u);
  // A session that saw only x >= 0.3 (sub-cells 3-4), still denser: the prior's half stays.
  PointCloud session_half;
  for (const auto& q : session.points)
    if (q.x() >= 0.3f) session_half.points.push_back(q);
  ASSERT_EQ(session_half.size(), 40u);
  auto ch2 = DetectVoxelChanges(prior, session_half, every, every, p);
  ASSERT_TRUE(ch2.ok());
  auto m2 = UpdateMap(prior, session_half, *ch2, p);
  ASSERT_TRUE(m2.ok());
  EXPECT_EQ(m2->lifelong_map.size(), 70u) << "the prior's points fill the session's empty sub-cells";
  p.merge_subdivisions = 1;
  auto m3 = UpdateMap(prior, session_half, *ch2, p);
  ASSERT_TRUE(m3.ok());
  EXPECT_EQ(m3->lifelong_map.size(), 40u);
}

TEST(VoxelChangeTest, RejectsBadParamsAndMismatchedUpdate) {
  const Scene& s = GetScene();
  VoxelChangeParams p;
  p.voxel_size_m = 0;
  auto r = DetectVoxelChanges(s.prior_map, s.session_map, ObservedRegion::Everywhere(),
                              ObservedRegion::Everywhere(), p);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("voxel_size_m"), std::string::npos);
  PointCloud broken = s.session_map;
  broken.label.pop_back();
  auto r2 = DetectVoxelChanges(s.prior_map, broken, ObservedRegion::Everywhere(), ObservedRegion::Everywhere());
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("session map"), std::string::npos) << r2.status().ToString();
  auto ok = DetectVoxelChanges(s.prior_map, s.session_map, ObservedRegion::Everywhere(), ObservedRegion::Everywhere());
  ASSERT_TRUE(ok.ok());
  auto u = UpdateMap(s.session_map, s.prior_map, *ok);
  ASSERT_FALSE(u.ok());
  EXPECT_NE(u.status().message().find("other clouds"), std::string::npos);
  EXPECT_FALSE(ParseCoexistPolicy("densest").ok());
  EXPECT_EQ(*ParseCoexistPolicy("keep_prior"), CoexistPolicy::kKeepPrior);
}


// The street of the step-7 tests (issue 21, contract 2): a wall the prior saw at y = 8, a
// facade at x = 8 it never reached. The prior drove the west end only, with a short-range
// sensor (it reached the ground up to x ~ 3.6); the session drove on to x = 5.
const Box kWall{{-35.0f, 8.0f, 0.0f}, {-15.0f, 8.5f, 4.0f}, semantic::kBuilding, 0};
const Box kFacade{{8.0f, -10.0f, 0.0f}, {16.0f, 10.0f, 8.0f}, semantic::kBuilding, 1};
const Box kContainer{{-27.0f, 5.0f, 0.0f}, {-23.0f, 7.0f, 2.6f}, semantic::kOtherStructure, 2};

struct Street {
  PointCloud prior, session;
  ObservedRegion session_observed, prior_observed;
  ScanViews views, prior_views;
};

// The street scanned: the prior from `prior_origins` with `prior_lidar` (default: x = -30..-20
// every 2 m, a 26 m lidar), the session along x = -30..5. `leave_out` (an instance id + 1, 0 =
// none): returns of that object stay in the prior's sight lines but not in its static map (a
// car persistence took).
Street ScanStreet(const std::vector<Box>& prior_boxes, const std::vector<Box>& session_boxes,
                  std::vector<Eigen::Vector3f> prior_origins = {}, testworld::Lidar prior_lidar = {},
                  uint32_t leave_out = 0) {
  World prior_world, session_world;
  prior_world.ground_half_extent_m = session_world.ground_half_extent_m = 45.0f;
  prior_world.boxes = prior_boxes;
  session_world.boxes = session_boxes;
  if (prior_origins.empty()) {
    prior_lidar = testworld::Lidar{};
    for (float x = -30.0f; x <= -20.0f; x += 2.0f) prior_origins.emplace_back(x, 0.0f, 1.8f);
  }
  prior_lidar.max_range_m = 26.0f;
  std::vector<Eigen::Vector3f> session_origins;
  for (float x = -30.0f; x <= 5.0f; x += 2.5f) session_origins.emplace_back(x, 0.0f, 1.8f);
  Street st;
  const PointCloud prior_scans = testworld::ScanAll(prior_world, prior_origins, prior_lidar);
  std::vector<uint8_t> keep(prior_scans.size());
  for (size_t i = 0; i < keep.size(); ++i) keep[i] = leave_out == 0 || prior_scans.instance[i] != leave_out;
  st.prior = prior_scans.Filter(keep);
  st.session = testworld::ScanAll(session_world, session_origins, testworld::Lidar{});
  st.session_observed = ObservedRegion::FromRays(
      CastRays(st.session.points, st.session.scan_index, session_origins, {.voxel_size_m = 0.25f}).value());
  // A footprint that reaches the facade (the prior's ground ends at x ~ 3.6: 3 cells of 2 m
  // more), as sparse far ground does on a real prior.
  st.prior_observed = ObservedRegion::FromFootprint(Footprint2D(st.prior.points, 2.0f, 3));
  st.views = BuildScanViews(st.session.points, st.session.scan_index, session_origins).value();
  st.prior_views = BuildScanViews(prior_scans.points, prior_scans.scan_index, prior_origins).value();
  return st;
}

// Share of the session points `select` picks that the change result puts in class c.
template <typename Select>
double ShareOf(const Street& st, const Result<VoxelChangeResult>& ch, Select&& select, ChangeClass c) {
  EXPECT_TRUE(ch.ok()) << ch.status().ToString();
  if (!ch.ok()) return 0.0;
  const auto cls = PointClasses(ch->session_grid, ch->session_class, st.session.size());
  size_t n = 0, k = 0;
  for (size_t i = 0; i < st.session.size(); ++i)
    if (select(i)) {
      ++n;
      k += cls[i] == static_cast<uint8_t>(c);
    }
  EXPECT_GT(n, 100u);
  return n ? static_cast<double>(k) / n : 0.0;
}

auto OfBox(const Street& st, const Box& b) {
  return [&st, id = static_cast<uint32_t>(b.id + 1)](size_t i) { return st.session.instance[i] == id; };
}

size_t PointsIn(const PointCloud& c, const Box& b) {
  size_t n = 0;
  for (const auto& p : c.points) n += InBox(p, b, 0.05f);
  return n;
}

// Step 7 with a map prior: surface the session reaches first is newly explored, not emerging,
// also inside the prior's footprint; a container set in front of a wall the prior saw is
// emerging.
TEST(VoxelChangeTest, EmergingNeedsThePriorBehindItFirstReachedSurfaceIsNewlyExplored) {
  const Street st = ScanStreet({kWall, kFacade}, {kWall, kFacade, kContainer});
  ASSERT_EQ(PointsIn(st.prior, kFacade), 0u) << "the prior must not have seen the facade";
  auto run = [&](float behind_m) {
    VoxelChangeParams p;
    p.emerging_behind_m = behind_m;
    return DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, p, &st.views);
  };
  const auto now = run(2.0f), before = run(0.0f);  // step 7 (the default) / off
  // Before step 7 the first-reached facade in the prior's footprint was called emerging.
  EXPECT_GT(ShareOf(st, before, OfBox(st, kFacade), ChangeClass::kEmerging), 0.3);
  EXPECT_LT(ShareOf(st, now, OfBox(st, kFacade), ChangeClass::kEmerging), 0.05);
  EXPECT_GT(ShareOf(st, now, OfBox(st, kContainer), ChangeClass::kEmerging), 0.9);
}

// Step 7 with the prior's own sight lines: a container set where the prior's beams passed is
// emerging; a facade the prior's beams never reached is newly explored; the floor of a
// demolished house (the prior's beams ended on the house, which the session finds obsolete) is
// emerging. A map prior (no views of its own) gets the same verdicts from the session's sight
// lines and the removal's extent.
TEST(VoxelChangeTest, WithThePriorsViewsEmergingNeedsThePriorToHaveReachedTheSpace) {
  const Box house{{-14.0f, -11.0f, 0.0f}, {-8.0f, -5.0f, 3.0f}, semantic::kBuilding, 3};
  const Street st = ScanStreet({kWall, kFacade, house}, {kWall, kFacade, kContainer});
  ASSERT_EQ(PointsIn(st.prior, kFacade), 0u) << "the prior must not have seen the facade";
  ASSERT_GT(PointsIn(st.prior, house), 200u);
  // The house's floor, 0.6 m inside its walls (their foot shares the walls' voxels).
  auto floor = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() + 0.6f && p.x() < house.hi.x() - 0.6f &&
           p.y() > house.lo.y() + 0.6f && p.y() < house.hi.y() - 0.6f;
  };
  const auto with_views =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views, &st.prior_views);
  EXPECT_LT(ShareOf(st, with_views, OfBox(st, kFacade), ChangeClass::kEmerging), 0.05);
  EXPECT_GT(ShareOf(st, with_views, OfBox(st, kFacade), ChangeClass::kNewlyExplored), 0.9);
  EXPECT_GT(ShareOf(st, with_views, OfBox(st, kContainer), ChangeClass::kEmerging), 0.9);
  EXPECT_GT(ShareOf(st, with_views, floor, ChangeClass::kEmerging), 0.5);
  ASSERT_TRUE(with_views.ok());
  EXPECT_GT(with_views->emerging_without_prior_behind, 0u);
  EXPECT_GT(with_views->emerging_seen_free, 0u);
  EXPECT_GT(with_views->emerging_exposed, 0u);
  const auto map_prior = DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views);
  EXPECT_LT(ShareOf(st, map_prior, OfBox(st, kFacade), ChangeClass::kEmerging), 0.05);
  EXPECT_GT(ShareOf(st, map_prior, OfBox(st, kContainer), ChangeClass::kEmerging), 0.9);
  EXPECT_GT(ShareOf(st, map_prior, floor, ChangeClass::kEmerging), 0.5);
}

// Step 7 with the prior's own sight lines, beam rows far apart: the prior's few rows passed the
// space of a container set since at some heights only, yet the whole container is emerging (the
// unit that appears is the object: its voxels no beam passed are taken with the ones beams went
// through). The facade the prior never reached stays newly explored.
TEST(VoxelChangeTest, AnObjectWhoseSpaceThePriorsBeamsCrossedInPartIsEmergingWhole) {
  testworld::Lidar sparse;  // 5 rows 10 deg apart
  sparse.elevation_steps = 5;
  const Street st = ScanStreet({kWall, kFacade}, {kWall, kFacade, kContainer}, {{-25.0f, 0.0f, 1.8f}}, sparse);
  const auto ch =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views, &st.prior_views);
  ASSERT_TRUE(ch.ok()) << ch.status().ToString();
  EXPECT_GT(ch->emerging_seen_free, 0u);
  EXPECT_GT(ch->emerging_by_object, ch->emerging_seen_free / 4) << "the rows must miss a good part of it";
  EXPECT_GT(ShareOf(st, ch, OfBox(st, kContainer), ChangeClass::kEmerging), 0.9);
  EXPECT_LT(ShareOf(st, ch, OfBox(st, kFacade), ChangeClass::kEmerging), 0.05);
}

// Step 7 with the prior's own sight lines: the floor of a demolished house is emerging also
// where what hid it from the prior was a car parked in front then (gone from the static prior,
// so no obsolete voxel names the removal along those lines): new ground within the removal's
// extent is its floor.
TEST(VoxelChangeTest, TheFloorOfARemovalIsEmergingAlsoWhereACarHidItFromThePrior) {
  const Box house{{-14.0f, -11.0f, 0.0f}, {-8.0f, -5.0f, 3.0f}, semantic::kBuilding, 3};
  const Box car{{-20.0f, -5.0f, 0.0f}, {-15.5f, -1.5f, 1.6f}, semantic::kCar, 4};
  // The static prior without the car (persistence took it); its sight lines, the raw scans, with.
  const Street st = ScanStreet({kWall, kFacade, house, car}, {kWall, kFacade}, {}, {}, static_cast<uint32_t>(car.id + 1));
  auto floor = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() + 0.6f && p.x() < house.hi.x() - 0.6f &&
           p.y() > house.lo.y() + 0.6f && p.y() < house.hi.y() - 0.6f;
  };
  // The car hides part of the floor from every prior scan that looks there.
  size_t floor_points = 0, behind_car = 0;
  std::vector<Eigen::Vector3f> occluders;
  for (size_t i = 0; i < st.session.size(); ++i) {
    if (!floor(i)) continue;
    ++floor_points;
    occluders.clear();
    st.prior_views.Look(st.session.points[i], Eigen::Vector3f(0, 0, 1), &occluders);
    bool any_car = false, all_car = !occluders.empty();
    for (const auto& q : occluders) {
      const bool on_car = InBox(q, car, 0.1f);
      any_car |= on_car;
      all_car &= on_car;
    }
    behind_car += any_car && all_car;
  }
  ASSERT_GT(floor_points, 100u);
  ASSERT_GT(behind_car, floor_points / 10) << "the car must hide a good part of the floor";
  const auto ch =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views, &st.prior_views);
  EXPECT_GT(ShareOf(st, ch, floor, ChangeClass::kEmerging), 0.95);
  EXPECT_LT(ShareOf(st, ch, OfBox(st, kFacade), ChangeClass::kEmerging), 0.05);
}

// Step 7 with the prior's own sight lines: the prior drove 1.5 m from a facade's plane, so its
// beams met the facade at grazing angles only (a few sparse hits) and passed its far corner
// within through_radius_m of the end face, going on to a wall beyond. Neither says the
// facade's space was free: the beams along it are grazing (no evidence for any surface), and
// the beams past the corner never crossed the end face where it stands (the surface does not
// span where they cross its plane). The session, driving past, reaches the rest of it first:
// newly explored, not emerging (without either rule: 13% emerging, by the object rule).
TEST(VoxelChangeTest, PriorBeamsAlongAFacadeOrPastItsCornerSayNothingAboutItsFirstReachedParts) {
  const Box along{{-12.0f, 8.0f, 0.0f}, {-2.0f, 10.0f, 6.0f}, semantic::kBuilding, 5};
  const Box beyond{{3.0f, 8.0f, 0.0f}, {5.0f, 20.0f, 6.0f}, semantic::kBuilding, 6};
  testworld::Lidar coarse;
  coarse.azimuth_steps = 360;
  coarse.elevation_steps = 16;
  const Street st = ScanStreet({along, beyond}, {along, beyond}, {{-22.0f, 6.5f, 1.8f}, {-20.0f, 6.5f, 1.8f}}, coarse);
  ASSERT_GT(PointsIn(st.prior, along), 100u) << "the prior must have hit the facade at places";
  const auto ch =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views, &st.prior_views);
  EXPECT_GT(ShareOf(st, ch, OfBox(st, along), ChangeClass::kNewlyExplored), 0.1) << "the session must reach parts first";
  EXPECT_LT(ShareOf(st, ch, OfBox(st, along), ChangeClass::kEmerging), 0.02);
  auto end_face = [&](size_t i) { return st.session.instance[i] == 6u && st.session.points[i].x() > -2.1f; };
  EXPECT_LT(ShareOf(st, ch, end_face, ChangeClass::kEmerging), 0.02);
}

// Step 7, the floor of a demolished house the prior saw at a corner (its front and its west
// face, from a drive past it): its extent is taken along its walls, so the floor is the
// rectangle the two faces span, and the ground behind the house, which the house hid from the
// prior and the session now reaches through the empty lot, stays newly explored. Taken along
// the seen voxels' major axis (the corner's diagonal) and as deep again as that, 12% of it
// (with the prior's views) and 33% (a map prior) was emerging.
TEST(VoxelChangeTest, AHouseSeenAtACornerExposesItsFloorNotTheGroundBehindIt) {
  const Box house{{-16.0f, -14.0f, 0.0f}, {-6.0f, -4.0f, 5.0f}, semantic::kBuilding, 3};
  const Street st = ScanStreet({kWall, kFacade, house}, {kWall, kFacade});
  size_t north = 0, west = 0;
  for (const auto& p : st.prior.points) {
    if (!InBox(p, house, 0.05f)) continue;
    north += p.y() > house.hi.y() - 0.1f;
    west += p.x() < house.lo.x() + 0.1f;
  }
  ASSERT_GT(north, 300u);
  ASSERT_GT(west, 300u) << "the prior must see the house at its corner";
  auto floor = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() + 0.6f && p.x() < house.hi.x() - 0.6f &&
           p.y() > house.lo.y() + 0.6f && p.y() < house.hi.y() - 0.6f;
  };
  // Ground behind the house, more than a voxel beyond its south wall.
  auto behind = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() && p.x() < house.hi.x() && p.y() < house.lo.y() - 1.0f;
  };
  for (const bool own_views : {true, false}) {
    SCOPED_TRACE(own_views ? "the prior's views" : "a map prior");
    const auto ch = DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views,
                                       own_views ? &st.prior_views : nullptr);
    EXPECT_GT(ShareOf(st, ch, floor, ChangeClass::kEmerging), 0.7);
    EXPECT_LT(ShareOf(st, ch, behind, ChangeClass::kEmerging), 0.05);
  }
}

// Step 7 at range, where a facade's voxels hold one or two returns each and so no normal of
// their own: a prior beam that ran along a standing facade a few centimetres off its face (it
// ended on a far wall) says nothing about the facade the session reaches first; a prior beam
// that crossed a new wall head-on still says its space was free. Without the neighbourhood's
// normal (SightNormals) the grazing beams "saw through" the facade: development seed 4, vlp32c,
// session 1 reported 1,300 points of one facade emerging.
TEST(VoxelChangeTest, APriorBeamAlongASparseFacadeSaysNothingAboutIt) {
  const Eigen::Vector3f prior_origin(-0.05f, 0.0f, 1.8f);  // 5 cm off the facade's plane x = 0
  // The session's returns, 0.6 m apart: one or two per 0.5 m voxel. The facade: x = 0,
  // y 40..56, z 0.3..7; the new wall: y = 30, x -12..-4, z 0.3..5.
  PointCloud session;
  session.AddFields(static_cast<FieldMask>(Field::kLabel) | static_cast<FieldMask>(Field::kInstance));
  auto add = [&](const Eigen::Vector3f& p, uint32_t inst) {
    session.points.push_back(p);
    session.label.push_back(semantic::kBuilding);
    session.instance.push_back(inst);
  };
  for (float y = 40.0f; y <= 56.0f; y += 0.6f)
    for (float z = 0.3f; z <= 7.0f; z += 0.6f) add({0.0f, y, z}, 1);
  for (float x = -12.0f; x <= -4.0f; x += 0.6f)
    for (float z = 0.3f; z <= 5.0f; z += 0.6f) add({x, 30.0f, z}, 2);
  // The prior's scan: for each facade return, a beam parallel to the facade through the point 5
  // cm off it, ending on a far wall twice as far; for each new-wall return, a beam through it
  // ending on a wall 40 m behind it. Its map: those far walls.
  std::vector<Eigen::Vector3f> prior_pts;
  for (size_t i = 0; i < session.size(); ++i) {
    const Eigen::Vector3f& p = session.points[i];
    const Eigen::Vector3f aim = session.instance[i] == 1 ? Eigen::Vector3f(p.x() - 0.05f, p.y(), p.z()) : p;
    prior_pts.push_back(prior_origin + 2.0f * (aim - prior_origin));
  }
  PointCloud prior;
  prior.AddFields(static_cast<FieldMask>(Field::kLabel));
  prior.points = prior_pts;
  prior.label.assign(prior_pts.size(), semantic::kBuilding);
  const std::vector<uint32_t> prior_scan(prior_pts.size(), 0);
  const auto prior_views = BuildScanViews(prior_pts, prior_scan, {prior_origin});
  ASSERT_TRUE(prior_views.ok()) << prior_views.status().ToString();
  // The session sees both from the west, squarely.
  const Eigen::Vector3f session_origin(-30.0f, 44.0f, 1.8f);
  const auto views = BuildScanViews(session.points, std::vector<uint32_t>(session.size(), 0), {session_origin});
  ASSERT_TRUE(views.ok());
  const auto ch = DetectVoxelChanges(prior, session, ObservedRegion::Everywhere(), ObservedRegion::Everywhere(), {},
                                     &*views, &*prior_views);
  ASSERT_TRUE(ch.ok()) << ch.status().ToString();
  const auto cls = PointClasses(ch->session_grid, ch->session_class, session.size());
  std::array<size_t, 3> n{}, emerging{};
  for (size_t i = 0; i < session.size(); ++i) {
    ++n[session.instance[i]];
    emerging[session.instance[i]] += cls[i] == static_cast<uint8_t>(ChangeClass::kEmerging);
  }
  size_t without_normal = 0;
  for (size_t v = 0; v < ch->session_grid.size(); ++v) without_normal += ch->session_grid.normals[v].isZero();
  ASSERT_GT(without_normal, ch->session_grid.size() / 2) << "the facade's voxels must be too sparse for a normal";
  EXPECT_LT(static_cast<double>(emerging[1]) / n[1], 0.05) << "the facade stands: first reached";
  EXPECT_GT(static_cast<double>(emerging[2]) / n[2], 0.9) << "the prior's beams crossed the new wall";
}

}  // namespace
// Step 7, the floor of a deep demolished house seen from the street by one face only: the prior
// saw its front wall and nothing behind it, so its prior footprint ends a few metres behind the
// wall. The floor beyond that is still the removal's (the prior's beams ended on a wall that now
// is obsolete): emerging, with the prior's views and with a map prior. The footprint is taken as
// deep as the seen face is wide; ground beyond the prior's reach further back stays newly
// explored.
TEST(VoxelChangeTest, TheWholeFloorOfAHouseSeenByOneFaceIsEmerging) {
  // 14 m along the street, 10 m deep, 5 m tall (above the 1.8 m sensor); its west and east
  // faces lie beyond the prior's drive (x -30..-20), so the prior sees the front face only.
  const Box house{{-32.0f, -20.0f, 0.0f}, {-18.0f, -10.0f, 5.0f}, semantic::kBuilding, 3};
  const Street st = ScanStreet({kWall, kFacade, house}, {kWall, kFacade});
  size_t front = 0, other = 0;
  for (const auto& p : st.prior.points)
    if (InBox(p, house, 0.05f)) ++(p.y() > house.hi.y() - 0.1f ? front : other);
  ASSERT_GT(front, 500u);
  ASSERT_LT(other, front / 50) << "the prior must see the front face only";
  // The floor more than 8 m behind the front wall: beyond the prior's footprint (6 m dilation).
  auto deep_floor = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() + 0.6f && p.x() < house.hi.x() - 0.6f && p.y() < -18.0f &&
           p.y() > house.lo.y() + 0.6f;
  };
  // Ground well behind the house (more than the face's width behind the front wall).
  auto far_ground = [&](size_t i) {
    const Eigen::Vector3f& p = st.session.points[i];
    return p.z() < 0.2f && p.x() > house.lo.x() && p.x() < house.hi.x() && p.y() < -26.0f;
  };
  const auto with_views =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views, &st.prior_views);
  // 0.7: beam rows leave most pixels of the prior's range images empty, so a few floor voxels get no
  // sight line of the prior at all (newly explored).
  EXPECT_GT(ShareOf(st, with_views, deep_floor, ChangeClass::kEmerging), 0.7);
  EXPECT_GT(ShareOf(st, with_views, far_ground, ChangeClass::kNewlyExplored), 0.9);
  const auto map_prior = DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, {}, &st.views);
  EXPECT_GT(ShareOf(st, map_prior, deep_floor, ChangeClass::kEmerging), 0.8);
  EXPECT_GT(ShareOf(st, map_prior, far_ground, ChangeClass::kNewlyExplored), 0.9);
}

}  // namespace mapkeep::change

namespace mapkeep::change {
namespace {

// Step 5 without labels: a demolished shed whose back stood 0.6 m in front of a building that
// stays. Its prior voxels near the building have a session surface within absent_distance_m,
// with parallel normals and no labels to tell them apart: unchanged for want of evidence. The
// session's beams went through them to the building behind, so they are obsolete, and the
// lifelong map keeps the building.
TEST(VoxelChangeTest, ASurfaceTheSessionSawThroughGoesAlsoBesideAStandingOne) {
  const Box shed{{-28.0f, -6.0f, 0.0f}, {-22.0f, -4.0f, 2.5f}, semantic::kBuilding, 3};
  const Box behind{{-34.0f, -12.0f, 0.0f}, {-16.0f, -6.6f, 5.0f}, semantic::kBuilding, 4};
  Street st = ScanStreet({kWall, shed, behind}, {kWall, behind});
  ASSERT_GT(PointsIn(st.prior, shed), 300u);
  st.prior.label.clear();
  st.session.label.clear();
  VoxelChangeParams p;
  p.use_labels = false;
  const auto ch = DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, p, &st.views);
  ASSERT_TRUE(ch.ok()) << ch.status().ToString();
  EXPECT_GT(ch->band_seen_through, 0u);
  const auto up = UpdateMap(st.prior, st.session, *ch, p);
  ASSERT_TRUE(up.ok()) << up.status().ToString();
  // The shed's prior points near the building (its last 1 m before y = -6) are gone too.
  const Box shed_back{{-28.0f, -6.0f, 0.3f}, {-22.0f, -5.0f, 2.5f}, 0, 9};  // above the ground
  const size_t before = PointsIn(st.prior, shed_back);
  ASSERT_GT(before, 50u);
  EXPECT_LT(PointsIn(up->lifelong_map, shed_back), before / 10) << "of " << before;  // without step 5 here: 20%
  // The building stays: as many of its points as the prior had, or more.
  EXPECT_GE(PointsIn(up->lifelong_map, behind), PointsIn(st.prior, behind) * 95 / 100);
}

// The band rule yields to persistence: the same shed, its points flagged as an object the
// session's cluster matched in place (wrongly here, to see the rule step back), is not decided
// by the band rule; the voxels farther than absent_distance_m from any session surface still
// go. A flag per point is required.
TEST(VoxelChangeTest, TheBandRuleLeavesAnObjectPersistenceSawStanding) {
  const Box shed{{-28.0f, -6.0f, 0.0f}, {-22.0f, -4.0f, 2.5f}, semantic::kBuilding, 3};
  const Box behind{{-34.0f, -12.0f, 0.0f}, {-16.0f, -6.6f, 5.0f}, semantic::kBuilding, 4};
  Street st = ScanStreet({kWall, shed, behind}, {kWall, behind});
  st.prior.label.clear();
  st.session.label.clear();
  VoxelChangeParams p;
  p.use_labels = false;
  const Box shed_back{{-28.0f, -6.0f, 0.3f}, {-22.0f, -5.0f, 2.5f}, 0, 9};
  const size_t before = PointsIn(st.prior, shed_back);
  ASSERT_GT(before, 50u);
  std::vector<uint8_t> confirmed(st.prior.size(), 0);
  size_t kept[2] = {0, 0}, band[2] = {0, 0};
  for (int flagged = 0; flagged < 2; ++flagged) {
    for (size_t i = 0; i < st.prior.size(); ++i) confirmed[i] = flagged && InBox(st.prior.points[i], shed, 0.05f);
    const auto ch = DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, p, &st.views,
                                       nullptr, &confirmed);
    ASSERT_TRUE(ch.ok()) << ch.status().ToString();
    const auto up = UpdateMap(st.prior, st.session, *ch, p);
    ASSERT_TRUE(up.ok()) << up.status().ToString();
    kept[flagged] = PointsIn(up->lifelong_map, shed_back);
    band[flagged] = ch->band_seen_through;
  }
  EXPECT_GT(band[0], 0u);
  EXPECT_EQ(band[1], 0u);
  EXPECT_LT(kept[0], before / 10) << "of " << before;
  EXPECT_GT(kept[1], 3 * kept[0] + 10) << "of " << before;  // the band's voxels stay
  EXPECT_LT(kept[1], before / 2) << "of " << before;        // the rest still goes
  confirmed.pop_back();
  const auto bad =
      DetectVoxelChanges(st.prior, st.session, st.session_observed, st.prior_observed, p, &st.views, nullptr, &confirmed);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("confirmed flags"), std::string::npos) << bad.status().ToString();
}

}  // namespace
}  // namespace mapkeep::change
