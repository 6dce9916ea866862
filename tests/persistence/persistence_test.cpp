#include "core/persistence/persistence.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "core/common/semantic.h"

namespace mapkeep::persistence {
namespace {

constexpr double kDay = 86400.0;
namespace sem = semantic;

// A tiny ray-cast world: ground plane z = 0, axis-aligned boxes. state: 0 static, 1 quasi, 2 dyn.
struct Box {
  Eigen::Vector3f lo, hi;
  uint16_t cls;
  uint8_t state;
  Eigen::Vector3f velocity = Eigen::Vector3f::Zero();  // m/s (dynamic boxes)
  float until_s = 1e9f;                                // gone from this time on
};

std::optional<float> HitBox(const Eigen::Vector3f& o, const Eigen::Vector3f& d, const Box& b, float t_s) {
  if (t_s >= b.until_s) return std::nullopt;
  const Eigen::Vector3f shift = b.velocity * t_s;
  float t0 = 0, t1 = 1e9f;
  for (int i = 0; i < 3; ++i) {
    const float lo = b.lo[i] + shift[i], hi = b.hi[i] + shift[i];
    if (std::abs(d[i]) < 1e-9f) {
      if (o[i] < lo || o[i] > hi) return std::nullopt;
      continue;
    }
    float a = (lo - o[i]) / d[i], c = (hi - o[i]) / d[i];
    if (a > c) std::swap(a, c);
    t0 = std::max(t0, a);
    t1 = std::min(t1, c);
    if (t0 > t1) return std::nullopt;
  }
  return t0 > 0 ? std::optional<float>(t0) : std::nullopt;
}

struct Scans {
  PointCloud map;  // all points, map frame, label, scan_index
  std::vector<uint8_t> state;
  std::vector<Isometry3d> T_map_scan;
  std::vector<double> times_s;
};

// A 16-beam LiDAR at `height` (one beam horizontal) driving along x, a scan a second from t0_s.
Scans Simulate(const std::vector<Box>& boxes, int num_scans, float x0, float x1, float height = 1.8f,
               float t0_s = 0.0f) {
  Scans out;
  out.map.AddFields(Field::kLabel | Field::kScanIndex);
  for (int s = 0; s < num_scans; ++s) {
    const float x = x0 + (x1 - x0) * s / std::max(1, num_scans - 1);
    const Eigen::Vector3f o(x, -4.0f, height);
    const float t = t0_s + static_cast<float>(s);
    out.T_map_scan.push_back(MakeTransform(o.x(), o.y(), o.z(), 0.0));
    out.times_s.push_back(t);
    for (int beam = 0; beam < 16; ++beam) {
      const float el = (-15.0f + 25.0f * beam / 15.0f) * static_cast<float>(M_PI) / 180.0f;
      for (int col = 0; col < 360; ++col) {
        const float az = col * static_cast<float>(M_PI) / 180.0f;
        const Eigen::Vector3f d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
        float best = 40.0f;
        uint16_t cls = 0;
        uint8_t st = 0;
        if (d.z() < 0) {
          best = std::min(best, -o.z() / d.z());
          cls = sem::kRoad;
        }
        for (const Box& b : boxes)
          if (auto h = HitBox(o, d, b, t); h && *h < best) {
            best = *h;
            cls = b.cls;
            st = b.state;
          }
        if (best >= 40.0f) continue;
        out.map.points.push_back(o + d * best);
        out.map.label.push_back(cls);
        out.map.scan_index.push_back(static_cast<uint32_t>(s));
        out.state.push_back(st);
      }
    }
  }
  return out;
}

const Box kWall{{-20, 3, 0}, {20, 3.5f, 4}, sem::kBuilding, 0};
const Box kPermanentCar{{-6, -1, 0}, {-1.5f, 0.8f, 1.5f}, sem::kCar, 0};
const Box kGoneCar{{2, -1, 0}, {6.5f, 0.8f, 1.5f}, sem::kCar, 1};     // prior only
const Box kNewCar{{9, -1, 0}, {13.5f, 0.8f, 1.5f}, sem::kCar, 1};     // session only
const Box kWalker{{-12, -8, 0}, {-11.5f, -7.5f, 1.8f}, sem::kPerson, 2, {1.5f, 0.0f, 0.0f}};

struct Outcome {
  double sa = 0, qa = 0, da = 0;
};
Outcome Score(const std::vector<uint8_t>& state, const std::vector<uint8_t>& keep) {
  size_t n[3] = {0, 0, 0}, good[3] = {0, 0, 0};
  for (size_t i = 0; i < state.size(); ++i) {
    ++n[state[i]];
    good[state[i]] += state[i] == 0 ? keep[i] : !keep[i];
  }
  auto ratio = [&](int s) { return n[s] ? static_cast<double>(good[s]) / n[s] : 1.0; };
  return {ratio(0), ratio(1), ratio(2)};
}

class PersistenceWorld : public ::testing::Test {
 protected:
  void SetUp() override {
    prior_ = Simulate({kWall, kPermanentCar, kGoneCar}, 10, -15, 15);
    session_ = Simulate({kWall, kPermanentCar, kNewCar, kWalker}, 12, -15, 15);
    input_.prior_map = &prior_.map;
    input_.prior_time_s = 0.0;
    input_.session_map = &session_.map;
    input_.T_map_scan = session_.T_map_scan;
    input_.scan_times_s = session_.times_s;
    input_.session_start_s = 90 * kDay;
  }
  Scans prior_, session_;
  PersistenceInput input_;
};

const ClusterReport* ClusterNear(const PersistenceResult& r, bool in_prior, float x) {
  for (const ClusterReport& c : r.clusters)
    if (c.in_prior == in_prior && std::abs(c.centroid_m.x() - x) < 1.5f) return &c;
  return nullptr;
}

// " day:z" per observation of c, for failure messages.
std::string ObsString(const ClusterReport& c) {
  std::ostringstream obs;
  for (const Observation& o : c.observations) obs << " " << o.time_s / kDay << ":" << int{o.z};
  return obs.str();
}

TEST_F(PersistenceWorld, SeparatesStaticQuasiStaticAndDynamic) {
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE(r->inference_exact);
  const Outcome ps = Score(prior_.state, r->prior_keep), ss = Score(session_.state, r->session_keep);
  EXPECT_GE(ps.sa, 0.99);
  EXPECT_GE(ps.qa, 0.95);   // the car that left
  EXPECT_GE(ss.sa, 0.98);   // incl. the permanent car
  EXPECT_GE(ss.qa, 0.95);   // the car that arrived
  EXPECT_GE(ss.da, 0.95);   // the walker
  EXPECT_GT(r->num_dynamic_free_space, 0u);
  // The report: permanent car associated across maps and static; the gone car seen empty.
  const ClusterReport* perm_prior = ClusterNear(*r, true, -3.75f);
  const ClusterReport* perm_session = ClusterNear(*r, false, -3.75f);
  const ClusterReport* gone = ClusterNear(*r, true, 4.25f);
  const ClusterReport* fresh = ClusterNear(*r, false, 11.25f);
  ASSERT_TRUE(perm_prior && perm_session && gone && fresh);
  EXPECT_EQ(perm_prior->associated, perm_session->id);
  EXPECT_EQ(perm_prior->semantic_class, sem::kCar);
  EXPECT_EQ(perm_prior->mpe_state, 1);
  EXPECT_EQ(perm_session->mpe_state, 1);
  EXPECT_GT(gone->scan_passes, gone->scan_hits);
  EXPECT_EQ(gone->mpe_state, 0);
  EXPECT_EQ(fresh->associated, -1);
  EXPECT_EQ(fresh->mpe_state, 0);
  EXPECT_GT(fresh->scan_hits, 3);
  EXPECT_EQ(r->static_session.size(), static_cast<size_t>(std::count(r->session_keep.begin(), r->session_keep.end(), 1)));
}

TEST_F(PersistenceWorld, UnlabelledPriorGetsTransferredLabels) {
  PointCloud unlabelled = prior_.map;
  unlabelled.RemoveFields(static_cast<FieldMask>(Field::kLabel));
  input_.prior_map = &unlabelled;
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->prior_labels.size(), prior_.map.size());
  // Points near session points carry the session's label; the gone car (no session points
  // within the radius) stays unlabelled and is therefore not a candidate.
  size_t agree = 0, labelled = 0;
  for (size_t i = 0; i < prior_.map.size(); ++i) {
    if (r->prior_labels[i] == sem::kUnlabeled) continue;
    ++labelled;
    agree += r->prior_labels[i] == prior_.map.label[i];
  }
  EXPECT_GT(labelled, prior_.map.size() / 2);
  EXPECT_GT(static_cast<double>(agree) / labelled, 0.95);
  const ClusterReport* perm_prior = ClusterNear(*r, true, -3.75f);
  ASSERT_NE(perm_prior, nullptr);
  EXPECT_EQ(perm_prior->semantic_class, sem::kCar);
  EXPECT_EQ(perm_prior->mpe_state, 1);
  EXPECT_FALSE(r->static_prior.has_label());
}

// A moving car's sparse smear across scans never gathers into a cluster: its confidently
// car-labelled points go (kIsolatedMovable); confident car labels scattered over the wall
// (isolated label noise) are outvoted by the wall around them and stay, and so do returns the
// prior map already holds (a parked car seen before from afar) and returns near a kept cluster.
TEST_F(PersistenceWorld, IsolatedMovablePointsGoLabelNoiseInStructureStays) {
  PointCloud map = session_.map;
  std::vector<uint8_t> state = session_.state;
  map.AddFields(static_cast<FieldMask>(Field::kConfidence));
  std::fill(map.confidence.begin(), map.confidence.end(), 0.9f);
  size_t noise = 0;
  std::vector<size_t> noise_idx;
  for (size_t i = 0; i < map.size(); ++i)
    if (map.label[i] == sem::kBuilding && i % 40 == 0) {
      map.label[i] = sem::kCar;
      noise_idx.push_back(i);
      ++noise;
    }
  ASSERT_GT(noise, 20u);
  const size_t smear_begin = map.size();
  for (int k = 0; k < 12; ++k) {  // one return per scan, 2.5 m apart along the road
    map.points.emplace_back(-14.0f + 2.5f * k, -12.0f, 0.35f);  // low: free space never clears it
    map.label.push_back(sem::kCar);
    map.scan_index.push_back(static_cast<uint32_t>(k));
    map.confidence.push_back(0.9f);
    state.push_back(2);
  }
  // Two returns of a parked car far off that the prior map (the lifelong map) already holds.
  const size_t held_begin = map.size();
  PointCloud prior;  // the prior without the wall: only the neighbours' vote can save its noise
  prior.AddFields(static_cast<FieldMask>(Field::kLabel));
  for (size_t i = 0; i < prior_.map.size(); ++i)
    if (prior_.map.label[i] != sem::kBuilding) {
      prior.points.push_back(prior_.map.points[i]);
      prior.label.push_back(prior_.map.label[i]);
    }
  for (int k = 0; k < 2; ++k) {
    const Eigen::Vector3f q(-3.0f + 3.0f * k, -16.0f, 0.6f);
    prior.points.push_back(q + Eigen::Vector3f(0.05f, 0, 0));
    prior.label.push_back(sem::kCar);
    map.points.push_back(q);
    map.label.push_back(sem::kCar);
    map.scan_index.push_back(3);
    map.confidence.push_back(0.9f);
    state.push_back(0);
  }
  // A walker's feet: one return per scan 0.2 m above the road, labelled person, far from any
  // cluster (the ground below them is no vote against their label) ...
  const size_t feet_begin = map.size();
  for (int k = 0; k < 12; ++k) {
    map.points.emplace_back(-14.0f + 2.5f * k, -10.0f, 0.2f);
    map.label.push_back(sem::kPerson);
    map.scan_index.push_back(static_cast<uint32_t>(k));
    map.confidence.push_back(0.9f);
    state.push_back(2);
  }
  // ... while label noise on the road itself (in its surface) is outvoted and stays.
  std::vector<size_t> road_noise;
  for (size_t i = 0; i < feet_begin; ++i)
    if (map.label[i] == sem::kRoad && std::abs(map.points[i].y() + 10.0f) < 1.0f && i % 20 == 0) {
      map.label[i] = sem::kPerson;
      road_noise.push_back(i);
    }
  ASSERT_GT(road_noise.size(), 20u);
  // A return 1.1-1.6 m off the permanent car (kept as static): the far side of a staying object.
  map.points.emplace_back(-3.75f, 1.9f, 0.35f);
  map.label.push_back(sem::kCar);
  map.scan_index.push_back(5);
  map.confidence.push_back(0.9f);
  state.push_back(0);
  input_.prior_map = &prior;
  input_.session_map = &map;
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  for (size_t i = held_begin; i < map.size(); ++i) {
    if (i >= feet_begin && i < feet_begin + 12) continue;
    EXPECT_TRUE(r->session_keep[i]) << "held by the prior or a kept cluster: " << i << " (reason " << int(r->session_reason[i]) << ")";
  }
  size_t smear_removed = 0;
  for (size_t i = smear_begin; i < held_begin; ++i)
    smear_removed += !r->session_keep[i] &&
                     r->session_reason[i] == static_cast<uint8_t>(RemovalReason::kIsolatedMovable);
  EXPECT_EQ(smear_removed, 12u);
  size_t feet_removed = 0, road_noise_kept = 0;
  for (size_t i = feet_begin; i < feet_begin + 12; ++i)
    feet_removed += r->session_reason[i] == static_cast<uint8_t>(RemovalReason::kIsolatedMovable);
  for (size_t i : road_noise) road_noise_kept += r->session_keep[i];
  EXPECT_EQ(feet_removed, 12u);
  EXPECT_GE(road_noise_kept, road_noise.size() * 95 / 100) << road_noise_kept << " of " << road_noise.size();
  size_t noise_kept = 0;
  for (size_t i : noise_idx) noise_kept += r->session_keep[i];
  EXPECT_GE(noise_kept, noise * 95 / 100) << noise_kept << " of " << noise;
  EXPECT_GE(r->num_isolated_movable, 24u);
  const Outcome ss = Score(state, r->session_keep);
  EXPECT_GE(ss.sa, 0.98);
  // Switched off, the smear stays.
  PersistenceParams off;
  off.remove_isolated_movable = false;
  auto k = RunPersistence(input_, off);
  ASSERT_TRUE(k.ok());
  for (size_t i = smear_begin; i < held_begin; ++i) EXPECT_TRUE(k->session_keep[i]) << i;
  EXPECT_EQ(k->num_isolated_movable, 0u);
  // Without the neighbours' vote the wall's noise would go too.
  PersistenceParams no_vote;
  no_vote.isolated_vote_ratio = 0.0;
  auto nv = RunPersistence(input_, no_vote);
  ASSERT_TRUE(nv.ok());
  size_t noise_kept_nv = 0;
  for (size_t i : noise_idx) noise_kept_nv += nv->session_keep[i];
  EXPECT_LT(noise_kept_nv, noise / 2) << noise_kept_nv << " of " << noise;
}

// The mirror of the vote above: a car's points that the network labelled "building" (confidently,
// every 25th point) are outvoted by the car around them and go with it, in the session (the new
// car, seen once) and in the prior (the car gone since). Left behind, each held the car's place:
// its neighbours within 0.1 m. The road around the wheels is no vote for the car (the car lies
// above it) and stays, as does every wall point.
TEST_F(PersistenceWorld, StructureLabelsInsideACarAreOutvotedTheRoadBelowItIsNot) {
  auto noisy = [](const PointCloud& in, uint16_t car_x_lo_sign, std::vector<size_t>* noise) {
    PointCloud map = in;
    map.AddFields(static_cast<FieldMask>(Field::kConfidence));
    std::fill(map.confidence.begin(), map.confidence.end(), 0.9f);
    size_t k = 0;
    for (size_t i = 0; i < map.size(); ++i)
      if (map.label[i] == sem::kCar && (map.points[i].x() > 0) == (car_x_lo_sign > 0) && k++ % 25 == 0) {
        map.label[i] = sem::kBuilding;
        noise->push_back(i);
      }
    return map;
  };
  std::vector<size_t> session_noise, prior_noise;
  const PointCloud session = noisy(session_.map, 1, &session_noise);  // kNewCar (x 9..13.5)
  const PointCloud prior = noisy(prior_.map, 1, &prior_noise);        // kGoneCar (x 2..6.5)
  ASSERT_GT(session_noise.size(), 20u);
  ASSERT_GT(prior_noise.size(), 20u);
  PersistenceInput in = input_;
  in.session_map = &session;
  in.prior_map = &prior;
  auto r = RunPersistence(in, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  size_t session_kept = 0, prior_kept = 0;
  for (size_t i : session_noise) session_kept += r->session_keep[i];
  for (size_t i : prior_noise) prior_kept += r->prior_keep[i];
  EXPECT_LE(session_kept, session_noise.size() / 10) << "of " << session_noise.size() << " structure-labelled car points";
  EXPECT_LE(prior_kept, prior_noise.size() / 10) << "of " << prior_noise.size() << " structure-labelled car points";
  // The road within 0.3 m of the cars' footprints, and the wall, stay.
  size_t road = 0, road_kept = 0, wall = 0, wall_kept = 0;
  for (size_t i = 0; i < session.size(); ++i) {
    const Eigen::Vector3f& q = session.points[i];
    if (session.label[i] == sem::kRoad && q.x() > 8.7f && q.x() < 13.8f && q.y() > -1.3f && q.y() < 1.1f) {
      ++road;
      road_kept += r->session_keep[i];
    }
    if (session.label[i] == sem::kBuilding && q.y() > 2.9f) {
      ++wall;
      wall_kept += r->session_keep[i];
    }
  }
  ASSERT_GT(road, 10u);
  EXPECT_EQ(road_kept, road);
  EXPECT_EQ(wall_kept, wall);
}

// A far parked car's sparse returns in a map's first session (no prior, no history): 6 points
// 0.35 m apart, too few for a cluster, confidently labelled car. Hit by two scans in turn (the
// same spot seen again) they stay; the same pattern from one scan only (the returns of one
// moment) goes. With a prior map the prior and the history vouch for sparse returns instead,
// and both patterns go (nothing of the prior lies there).
TEST_F(PersistenceWorld, SparseReturnsHitByTwoScansStayInAFirstSession) {
  PointCloud map = session_.map;
  map.AddFields(static_cast<FieldMask>(Field::kConfidence));
  std::fill(map.confidence.begin(), map.confidence.end(), 0.9f);
  const size_t sparse_begin = map.size();
  for (int twice = 1; twice >= 0; --twice)
    for (int j = 0; j < 6; ++j) {
      map.points.emplace_back((twice ? 20.0f : 28.0f) + 0.35f * j, -20.0f, 0.35f);
      map.label.push_back(sem::kCar);
      map.scan_index.push_back(twice ? static_cast<uint32_t>(2 + j % 2) : 3u);
      map.confidence.push_back(0.9f);
    }
  PointCloud empty;
  empty.AddFields(static_cast<FieldMask>(Field::kLabel));
  input_.session_map = &map;
  for (bool first : {true, false}) {
    input_.prior_map = first ? &empty : &prior_.map;
    auto r = RunPersistence(input_, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    for (size_t i = sparse_begin; i < sparse_begin + 12; ++i) {
      const bool seen_twice = i < sparse_begin + 6;
      EXPECT_EQ(r->session_keep[i], first && seen_twice ? 1 : 0)
          << (first ? "first session" : "with a prior") << ", sparse return " << i - sparse_begin << " (reason "
          << int(r->session_reason[i]) << ")";
    }
  }
}

// Rays that graze a staying object's surface: after the usual 12 scans the robot drives past
// again with the sensor 3 cm above the permanent car's roof, 26 scans whose horizontal beam
// skims the roof (rays within ray_clearance_m of its points) while their other beams hit the
// car's side. The roof's voxels are then seen through in more than twice as many scans as hit
// them and flagged by free space, although the car never moved. Its session cluster is kept as
// static (the prior holds it), so the flagged roof is given back; a walker brushing past the
// car's side (0.1 m off it, labelled person) and a car driving past 0.15 m off it stay removed.
TEST_F(PersistenceWorld, GrazedSurfaceOfAKeptObjectIsRestoredAWalkerBesideItIsNot) {
  const Box walker{{-12, -1.45f, 0}, {-11.6f, -1.1f, 1.8f}, sem::kPerson, 2, {1.0f, 0.0f, 0.0f}};
  // A car driving past 0.15 m off the parked one's side (labelled car, as the parked one).
  const Box passing{{-70, -3.0f, 0}, {-65.5f, -1.15f, 1.4f}, sem::kCar, 2, {3.0f, 0.0f, 0.0f}};
  Scans first = Simulate({kWall, kPermanentCar, walker, passing}, 12, -15, 15);
  const Scans grazing = Simulate({kWall, kPermanentCar, walker, passing}, 26, -15, 15, 1.53f, 12.0f);
  Scans& s = first;
  for (size_t i = 0; i < grazing.map.size(); ++i) {
    s.map.points.push_back(grazing.map.points[i]);
    s.map.label.push_back(grazing.map.label[i]);
    s.map.scan_index.push_back(grazing.map.scan_index[i] + 12);
    s.state.push_back(grazing.state[i]);
  }
  s.T_map_scan.insert(s.T_map_scan.end(), grazing.T_map_scan.begin(), grazing.T_map_scan.end());
  s.times_s.insert(s.times_s.end(), grazing.times_s.begin(), grazing.times_s.end());
  input_.session_map = &s.map;
  input_.T_map_scan = s.T_map_scan;
  input_.scan_times_s = s.times_s;
  auto roof_flagged = [&](const PersistenceResult& r, size_t* roof) {
    size_t n = 0;
    *roof = 0;
    for (size_t i = 0; i < s.map.size(); ++i) {
      if (s.map.label[i] != sem::kCar || s.map.points[i].z() < 1.45f) continue;
      ++*roof;
      n += r.session_reason[i] == static_cast<uint8_t>(RemovalReason::kDynamicFreeSpace);
    }
    return n;
  };
  PersistenceParams off;
  off.restore_dynamic_radius_m = 0.0f;
  auto r_off = RunPersistence(input_, off);
  ASSERT_TRUE(r_off.ok()) << r_off.status().ToString();
  size_t roof = 0;
  const size_t flagged_off = roof_flagged(*r_off, &roof);
  ASSERT_GT(roof, 50u);
  EXPECT_GT(flagged_off, roof / 5) << "the grazing rays should flag a good part of the roof";
  EXPECT_EQ(r_off->num_restored_dynamic, 0u);

  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const ClusterReport* car = ClusterNear(*r, false, -3.75f);
  ASSERT_TRUE(car);
  EXPECT_EQ(car->mpe_state, 1);
  EXPECT_LE(roof_flagged(*r, &roof), roof / 20);
  EXPECT_GE(r->num_restored_dynamic, flagged_off * 95 / 100);
  const Outcome on = Score(s.state, r->session_keep), was = Score(s.state, r_off->session_keep);
  EXPECT_GE(on.sa, 0.995);
  EXPECT_GT(on.sa, was.sa);
  // The walker (another class) and the passing car (outside the parked car's footprint): every
  // point free space flagged stays removed.
  size_t flagged[2] = {0, 0}, restored[2] = {0, 0};
  for (size_t i = 0; i < s.map.size(); ++i)
    if (s.state[i] == 2 && r_off->session_reason[i] == static_cast<uint8_t>(RemovalReason::kDynamicFreeSpace)) {
      const int k = s.map.label[i] == sem::kCar ? 1 : 0;
      ++flagged[k];
      restored[k] += r->session_keep[i];
    }
  ASSERT_GT(flagged[0], 50u);
  ASSERT_GT(flagged[1], 50u);
  EXPECT_EQ(restored[0], 0u) << "walker";
  EXPECT_EQ(restored[1], 0u) << "passing car";
  EXPECT_NEAR(on.da, was.da, 1e-9);
}

// Left during the session: the car the prior holds drives off after 6 of the session's 12 scans;
// the later scans see through its space (the first of them passes it with more than twice the
// rays the last hit scan passed it with, though with fewer than half that scan's hits), so it is
// removed (observations: the prior's sighting, this session's, then scan-level zeros).
TEST_F(PersistenceWorld, ObjectLeavingDuringTheSessionIsRemoved) {
  Box leaving = kPermanentCar;  // the prior holds it
  leaving.state = 1;
  leaving.until_s = 6.0f;
  Scans s = Simulate({kWall, leaving}, 12, -15, 15);
  input_.session_map = &s.map;
  input_.T_map_scan = s.T_map_scan;
  input_.scan_times_s = s.times_s;
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const ClusterReport* gone = ClusterNear(*r, false, -3.75f);
  ASSERT_TRUE(gone);
  EXPECT_EQ(gone->mpe_state, 0);
  EXPECT_GE(std::count_if(gone->observations.begin(), gone->observations.end(),
                          [](const Observation& o) { return o.z == 0; }), 3)
      << "hits " << gone->scan_hits << " passes " << gone->scan_passes << " obs " << gone->observations.size()
      << " first z " << (gone->observations.empty() ? -1 : int{gone->observations.front().z});
}

TEST_F(PersistenceWorld, SingleFileSessionSkipsFreeSpace) {
  PointCloud map = session_.map;
  map.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  input_.session_map = &map;
  input_.T_map_scan.clear();
  input_.scan_times_s.clear();
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->num_dynamic_free_space, 0u);
  const ClusterReport* perm_session = ClusterNear(*r, false, -3.75f);
  ASSERT_NE(perm_session, nullptr);
  EXPECT_EQ(perm_session->mpe_state, 1);  // still kept: the prior held it
}

TEST_F(PersistenceWorld, RejectsInconsistentInput) {
  PointCloud bad = session_.map;
  bad.scan_index[5] = 1000;
  input_.session_map = &bad;
  auto r = RunPersistence(input_, PersistenceParams{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("scan_index 1000"), std::string::npos);
  input_.session_map = &session_.map;
  input_.scan_times_s.pop_back();
  auto r2 = RunPersistence(input_, PersistenceParams{});
  ASSERT_FALSE(r2.ok());
  EXPECT_NE(r2.status().message().find("scan times"), std::string::npos);
  input_.prior_map = nullptr;
  EXPECT_FALSE(RunPersistence(input_, PersistenceParams{}).ok());
}

TEST_F(PersistenceWorld, RejectsParametersOutOfRange) {
  auto message = [&](const PersistenceParams& p) {
    auto r = RunPersistence(input_, p);
    return r.ok() ? std::string("ok") : r.status().message();
  };
  PersistenceParams p;
  p.min_shift_constraints = 3;
  EXPECT_NE(message(p).find("min_shift_constraints must be >= 6 (got 3)"), std::string::npos) << message(p);
  p = PersistenceParams{};
  p.restore_dynamic_radius_m = -0.1f;
  EXPECT_NE(message(p).find("restore_dynamic_radius_m must be a finite value >= 0"), std::string::npos) << message(p);
  p.restore_dynamic_radius_m = std::numeric_limits<float>::quiet_NaN();
  EXPECT_NE(message(p).find("restore_dynamic_radius_m"), std::string::npos) << message(p);
  p = PersistenceParams{};
  p.voxel_m = 0.0f;
  EXPECT_NE(message(p).find("voxel_m must be > 0"), std::string::npos) << message(p);
}

// Epoch e's input, epochs 30 days apart: the prior (observed at the epoch before) and the scans.
PersistenceInput EpochInput(const PointCloud& prior, const Scans& s, int e, const PersistenceHistory* history) {
  PersistenceInput in;
  in.prior_map = &prior;
  in.prior_time_s = (e - 1) * 30 * kDay;
  in.session_map = &s.map;
  in.T_map_scan = s.T_map_scan;
  in.scan_times_s = s.times_s;
  in.session_start_s = e * 30 * kDay;
  in.history = history;
  return in;
}

// History: epochs 0..3, 30 days apart. Each epoch's prior is the previous epoch's STATIC session
// map (so cars removed as "seen once" are gone from it). The permanent car is seen in every
// epoch; a different car appears at another spot each epoch, in epoch 3 another car (shorter,
// 0.4 m off) in the slot of epoch 0's. Without history the permanent car is removed every time
// (as far as each pair of maps knows it was seen once); with it, it is kept from its second
// sighting on (epochs 1-3: the same surface unmoved), while every transient car is removed,
// including the one whose slot held a car before (another surface: not the same object).
TEST(PersistenceHistoryTest, HistoryKeepsTheCarSeenEveryEpoch) {
  const Box transient[4] = {{{2, -1, 0}, {6.5f, 0.8f, 1.5f}, sem::kCar, 1},
                            {{9, -1, 0}, {13.5f, 0.8f, 1.5f}, sem::kCar, 1},
                            {{-14, -1, 0}, {-9.5f, 0.8f, 1.5f}, sem::kCar, 1},
                            {{2.4f, -0.9f, 0}, {6.4f, 0.9f, 1.3f}, sem::kCar, 1}};
  for (bool use_history : {false, true}) {
    PersistenceHistory history;
    PointCloud prior;  // epoch 0: no prior
    prior.AddFields(static_cast<FieldMask>(Field::kLabel));
    int kept_permanent = 0, removed_transient = 0;
    for (int e = 0; e < 4; ++e) {
      Scans s = Simulate({kWall, kPermanentCar, transient[e]}, 8, -15, 15);
      const PersistenceInput in = EpochInput(prior, s, e, use_history ? &history : nullptr);
      auto r = RunPersistence(in, PersistenceParams{});
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      const ClusterReport* perm = ClusterNear(*r, false, -3.75f);
      const ClusterReport* tr = ClusterNear(*r, false, (transient[e].lo.x() + transient[e].hi.x()) / 2);
      ASSERT_TRUE(perm && tr);
      if (e >= 1) kept_permanent += perm->mpe_state == 1;
      removed_transient += tr->mpe_state == 0;
      if (tr->mpe_state != 0) {
        std::ostringstream o;
        for (const Observation& x : tr->observations) o << " " << x.time_s / kDay << ":" << int{x.z} << "/" << x.p_false;
        ADD_FAILURE() << "transient car of epoch " << e << " kept: posterior " << tr->posterior << " history entries "
                      << tr->history_entries << " observations" << o.str();
      }
      if (use_history) UpdateHistory(in, *r, history);
      prior = r->static_session;
      prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
    }
    if (use_history) {
      EXPECT_EQ(kept_permanent, 3);
      EXPECT_EQ(removed_transient, 4);
      EXPECT_GT(history.num_entries(), 0u);
    } else {
      EXPECT_EQ(kept_permanent, 0);
      EXPECT_EQ(removed_transient, 4);
    }
  }
}

// Partial views find the full one they belong to. Epoch 0 sees the permanent car whole; in
// epoch 1 a new wall hides all but its -x end, so that view's centroid is ~1.9 m from the
// remembered one and its footprint does not hold that centroid; the remembered footprint holds
// this view's centroid, so the earlier sighting counts (the same surface unmoved) and the car,
// seen twice, stays. In epoch 2 another wall hides all but its +x end, which shares no surface
// with epoch 1's view: compared with the surfaces that matched it (epoch 0's), epoch 1's view is
// the same object too, so every observation says "there".
TEST(PersistenceHistoryTest, PartialViewsMatchTheFullViewTheyBelongTo) {
  const Box hide_plus_x{{-5.2f, -1.4f, 0}, {8.0f, -1.2f, 2.5f}, sem::kBuilding, 0};
  const Box hide_minus_x{{-20.0f, -1.4f, 0}, {-2.8f, -1.2f, 2.5f}, sem::kBuilding, 0};
  PersistenceHistory history;
  PointCloud prior;
  prior.AddFields(static_cast<FieldMask>(Field::kLabel));
  for (int e = 0; e < 3; ++e) {
    std::vector<Box> boxes = {kWall, kPermanentCar};
    if (e == 1) boxes.push_back(hide_plus_x);
    if (e == 2) boxes.push_back(hide_minus_x);
    Scans s = Simulate(boxes, 8, -15, 15);
    const PersistenceInput in = EpochInput(prior, s, e, &history);
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* car = nullptr;
    for (const ClusterReport& c : r->clusters)
      if (!c.in_prior && c.centroid_m.x() > -6.5f && c.centroid_m.x() < -1.0f &&
          (!car || c.num_points > car->num_points))
        car = &c;
    ASSERT_NE(car, nullptr) << "epoch " << e;
    const std::string obs = ObsString(*car);
    if (e == 0) {
      EXPECT_EQ(car->mpe_state, 0) << "seen once: not static";
      EXPECT_NEAR(car->centroid_m.x(), -3.75f, 0.5f);
    } else if (e == 1) {
      ASSERT_LT(car->centroid_m.x(), -4.75f) << "the wall should leave only the -x end";
      EXPECT_EQ(car->history_entries, 1);
      EXPECT_EQ(car->mpe_state, 1) << "posterior " << car->posterior << " observations" << obs;
    } else {
      ASSERT_GT(car->centroid_m.x(), -2.75f) << "the wall should leave only the +x end";
      EXPECT_EQ(car->history_entries, 2);
      ASSERT_EQ(car->observations.size(), 3u) << obs;
      for (const Observation& o : car->observations) EXPECT_EQ(o.z, 1) << obs;
      EXPECT_EQ(car->mpe_state, 1) << "posterior " << car->posterior;
    }
    UpdateHistory(in, *r, history);
    prior = r->static_session;
    prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  }
}

// A car re-parked a few centimetres off in every epoch (0.072 m, then 0.067 m: below
// max_object_shift_m) is not "the same object unmoved": both views are dense, so the plane fit
// makes the shift significant, and the car is removed in every epoch while the permanent car is
// kept from its second sighting on. (With point-to-point ICP and the shift threshold alone it
// was kept from epoch 1.)
TEST(PersistenceHistoryTest, ACarReParkedCentimetresOffIsNotTheSameObjectUnmoved) {
  const Eigen::Vector3f offset[3] = {{0, 0, 0}, {0.06f, -0.04f, 0}, {0.0f, -0.07f, 0}};
  PersistenceHistory history;
  PointCloud prior;
  prior.AddFields(static_cast<FieldMask>(Field::kLabel));
  for (int e = 0; e < 3; ++e) {
    const Box reparked{Eigen::Vector3f(2, -1, 0) + offset[e], Eigen::Vector3f(6.5f, 0.8f, 1.5f) + offset[e], sem::kCar, 1};
    Scans s = Simulate({kWall, kPermanentCar, reparked}, 8, -15, 15);
    const PersistenceInput in = EpochInput(prior, s, e, &history);
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* perm = ClusterNear(*r, false, -3.75f);
    const ClusterReport* car = ClusterNear(*r, false, 4.25f);
    ASSERT_TRUE(perm && car) << "epoch " << e;
    const std::string obs = ObsString(*car);
    EXPECT_EQ(car->mpe_state, 0) << "epoch " << e << ": posterior " << car->posterior << " observations" << obs;
    if (e >= 1) {
      EXPECT_EQ(perm->mpe_state, 1) << "epoch " << e << ": posterior " << perm->posterior;
    }
    UpdateHistory(in, *r, history);
    prior = r->static_session;
    prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  }
}

// Step 6 couples a prior cluster and its associated session cluster only when they are the same
// object. A prior cluster of posterior 0.31 beside a session cluster of 0.80 (another object in
// its place, development seed 3's two-car bay): uncoupled, each keeps its own state (0 and 1);
// coupled as the same object, the pair decodes to one state (1). Bad partner lists are refused.
TEST(PersistenceTest, OnlyTheSameObjectSharesItsStateInTheFactorGraph) {
  const PersistenceParams p;
  auto apart = DecodeClusterStates({0.31, 0.80}, {-1, -1}, p);
  ASSERT_TRUE(apart.ok()) << apart.status().ToString();
  EXPECT_EQ(apart->assignment, (std::vector<int>{0, 1}));
  auto same = DecodeClusterStates({0.31, 0.80}, {1, -1}, p);
  ASSERT_TRUE(same.ok()) << same.status().ToString();
  EXPECT_EQ(same->assignment, (std::vector<int>{1, 1}));
  auto both_sides = DecodeClusterStates({0.31, 0.80}, {1, 0}, p);
  ASSERT_TRUE(both_sides.ok());
  EXPECT_EQ(both_sides->assignment, same->assignment);
  const auto short_list = DecodeClusterStates({0.31, 0.80}, {1}, p);
  ASSERT_FALSE(short_list.ok());
  EXPECT_NE(short_list.status().message().find("2 posteriors but 1"), std::string::npos) << short_list.status().ToString();
  EXPECT_FALSE(DecodeClusterStates({0.31, 0.80}, {2, -1}, p).ok());
  EXPECT_FALSE(DecodeClusterStates({0.31, 0.80}, {0, -1}, p).ok());
}

// An object that comes and goes goes. A car parked at one spot in epoch 0, 0.6 m along its bay
// in epoch 1 and back at the first spot in epoch 2: epoch 2's view matches epoch 0's, but epoch
// 1's view shares its flank and lies off it (moved), so the car of epoch 2 has not stood there
// since epoch 0. That stay ended; seen once since, the car is removed (before: epoch 0's sighting
// made it "seen twice" and it stayed). The same whether epoch 1's view of it is remembered only
// in the history (the prior is epoch 1's static map, which no longer holds it) or is also the
// prior cluster associated with it (the prior is epoch 1's whole map). The permanent car beside
// it, unmoved in every epoch, stays.
TEST(PersistenceHistoryTest, ACarBackAtAnEarlierSpotAfterStandingElsewhereIsANewStay) {
  const float along[3] = {0.0f, 0.6f, 0.0f};
  for (bool prior_holds_it : {false, true}) {
    PersistenceHistory history;
    PointCloud prior;
    prior.AddFields(static_cast<FieldMask>(Field::kLabel));
    for (int e = 0; e < 3; ++e) {
      const Box car{{2 + along[e], -1, 0}, {6.5f + along[e], 0.8f, 1.5f}, sem::kCar, 1};
      Scans s = Simulate({kWall, kPermanentCar, car}, 8, -15, 15);
      const PersistenceInput in = EpochInput(prior, s, e, &history);
      auto r = RunPersistence(in, PersistenceParams{});
      ASSERT_TRUE(r.ok()) << r.status().ToString();
      const ClusterReport* perm = ClusterNear(*r, false, -3.75f);
      const ClusterReport* c = ClusterNear(*r, false, 4.25f + along[e]);
      ASSERT_TRUE(perm && c) << "epoch " << e;
      const std::string obs = ObsString(*c);
      const std::string where = std::string(prior_holds_it ? "prior = whole map" : "prior = static map") +
                                ", epoch " + std::to_string(e);
      if (e == 2) {
        if (prior_holds_it) {
          ASSERT_GE(c->associated, 0) << where << ": the prior's view of the car must be associated with it";
        }
        for (const Observation& o : c->observations)
          EXPECT_GT(o.time_s, 1.5 * 30 * kDay) << where << ": a sighting of the earlier stay counted:" << obs;
        EXPECT_EQ(c->mpe_state, 0) << where << ": posterior " << c->posterior << " observations" << obs;
      }
      if (e >= 1) {
        EXPECT_EQ(perm->mpe_state, 1) << where << ": posterior " << perm->posterior;
      }
      UpdateHistory(in, *r, history);
      prior = prior_holds_it ? s.map : r->static_session;
      prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
    }
  }
}

// With no history yet (the prior given as a session directory) the history that the first
// session starts also records the prior's own objects, present at prior_time_s with their
// surface: a car seen in the prior and unmoved in the two sessions after it has three sightings
// in the second one (before: two, the prior's lost). The car gone since the prior is recorded
// as there at the prior's time and seen empty at the session's.
TEST(PersistenceHistoryTest, AFirstHistoryRecordsThePriorsOwnObjects) {
  const Scans epoch0 = Simulate({kWall, kPermanentCar, kGoneCar}, 10, -15, 15);
  PointCloud prior = epoch0.map;
  prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  PersistenceHistory history;
  for (int e = 1; e <= 2; ++e) {
    const Scans s = Simulate({kWall, kPermanentCar}, 12, -15, 15);
    const PersistenceInput in = EpochInput(prior, s, e, e == 1 ? nullptr : &history);
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    if (e == 2) {
      const ClusterReport* perm = ClusterNear(*r, false, -3.75f);
      ASSERT_NE(perm, nullptr);
      const std::string obs = ObsString(*perm);
      ASSERT_EQ(perm->observations.size(), 3u) << obs;
      for (int k = 0; k < 3; ++k) {
        EXPECT_EQ(perm->observations[k].time_s, k * 30 * kDay) << obs;
        EXPECT_EQ(perm->observations[k].z, 1) << obs;
      }
      EXPECT_EQ(perm->mpe_state, 1);
      break;
    }
    UpdateHistory(in, *r, history);
    auto entries_at = [&](float x) { return history.Entries(Eigen::Vector3f(x, 0, 0.7f), 2.0f, 1e12); };
    for (float x : {-3.75f, 4.25f}) {
      const std::vector<HistoryEntry> at = entries_at(x);
      const bool seen_at_prior = std::any_of(at.begin(), at.end(), [&](const HistoryEntry& h) {
        return h.time_s == in.prior_time_s && h.present == 1 && !h.shape_m.empty();
      });
      EXPECT_TRUE(seen_at_prior) << "the prior's object at x = " << x << " is not recorded at the prior's time";
    }
    const std::vector<HistoryEntry> gone = entries_at(4.25f);
    EXPECT_TRUE(std::any_of(gone.begin(), gone.end(), [&](const HistoryEntry& h) {
      return h.time_s == in.session_start_s && h.present == 0;
    })) << "the car gone since the prior must be recorded as seen empty";
    prior = r->static_session;
    prior.RemoveFields(static_cast<FieldMask>(Field::kScanIndex));
  }
}

// A ray that runs along an object's flank and hits it further on did not see through it. A
// parked truck's flank (8 m x 2.2 m, sampled every 5 cm, +-2 cm noise) is seen from 20-30 m behind its end,
// 0.25 m outside its flank line: each scan's rays meet the flank at under a degree, so before
// they hit it they pass within ray_clearance_m of its points for metres; a dozen more skim its
// far corner 2-3.5 cm outside and go on to a wall 22 m beyond (passes, as before). Counted as
// passes too, the rays that hit the flank made every scan "seen through" and the truck went;
// now each scan hits it and it stays. With the truck gone the same rays go on through its place
// to the wall, and it goes.
TEST(PersistenceTest, ARayAlongAFlankThatHitsItFurtherOnDoesNotPassThroughIt) {
  PointCloud prior;
  prior.AddFields(static_cast<FieldMask>(Field::kLabel));
  for (int i = 0; i <= 160; ++i)
    for (int j = 0; j <= 44; ++j) {
      // Range noise: +-2 cm across the flank (its points then fill the voxels on both sides).
      prior.points.emplace_back(0.05f * i, -1.0f + 0.02f * std::sin(1.7f * i + 2.3f * j), 0.3f + 0.05f * j);
      prior.label.push_back(sem::kTruck);
    }
  constexpr float kWallX = 30.0f;
  for (bool gone : {false, true}) {
    Scans s;
    s.map.AddFields(Field::kLabel | Field::kScanIndex);
    auto add = [&](uint32_t scan, const Eigen::Vector3f& q, uint16_t label) {
      s.map.points.push_back(q);
      s.map.label.push_back(label);
      s.map.scan_index.push_back(scan);
    };
    for (uint32_t k = 0; k < 6; ++k) {
      const Eigen::Vector3f o(-20.0f - 2.0f * k, -1.25f, 1.5f);
      s.T_map_scan.push_back(MakeTransform(o.x(), o.y(), o.z(), 0.0));
      s.times_s.push_back(k);
      auto to_wall = [&](const Eigen::Vector3f& via) { return Eigen::Vector3f(o + (via - o) * ((kWallX - o.x()) / (via.x() - o.x()))); };
      for (int xi = 0; xi < 14; ++xi)
        for (int zi = 0; zi < 6; ++zi) {
          const Eigen::Vector3f on_flank(1.0f + 0.5f * xi, -1.0f, 0.6f + 0.3f * zi);
          if (gone) add(k, to_wall(on_flank), sem::kBuilding);
          else add(k, on_flank, sem::kTruck);
        }
      for (int zi = 0; zi < 6; ++zi)
        for (float off : {0.02f, 0.035f}) add(k, to_wall(Eigen::Vector3f(8.0f, -1.0f - off, 0.6f + 0.3f * zi)), sem::kBuilding);
    }
    const PersistenceInput in = EpochInput(prior, s, 1, nullptr);
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* c = ClusterNear(*r, true, 4.0f);
    ASSERT_NE(c, nullptr);
    const std::string obs = ObsString(*c);
    if (gone) {
      EXPECT_EQ(c->scan_passes, 6) << "the rays through its place must pass it";
      EXPECT_EQ(c->mpe_state, 0) << "observations" << obs;
    } else {
      EXPECT_EQ(c->scan_hits, 6) << "hits " << c->scan_hits << ", scans seeing through it " << c->scan_passes;
      EXPECT_EQ(c->mpe_state, 1) << "posterior " << c->posterior << " observations" << obs;
    }
  }
}

// One scan's rays past an object are no verdict of "seen empty": that takes passes in
// dynamic_min_pass_scans scans, as in-session free space does. A prior car that the session
// sees through in one scan only gets no session observation; seen through in two, it gets
// "not there".
TEST(PersistenceTest, OneScanSeeingThroughAnObjectIsNoVerdictTwoAre) {
  const Box car{{2, -1, 0}, {6.5f, 0.8f, 1.5f}, sem::kCar, 1};
  const Scans prior = Simulate({kWall, car}, 10, -15, 15);
  const Scans all = Simulate({kWall}, 12, -15, 15);
  const PersistenceParams params;
  {
    auto full = RunPersistence(EpochInput(prior.map, all, 1, nullptr), params);
    ASSERT_TRUE(full.ok()) << full.status().ToString();
    const ClusterReport* c0 = ClusterNear(*full, true, 4.25f);
    ASSERT_NE(c0, nullptr);
    ASSERT_GE(c0->scan_passes, 3) << "the full session must see through the car's place in several scans";
  }
  // The returns whose rays stay 4 m from the car (a scan looking elsewhere).
  auto ray_misses_car = [&](size_t i) {
    const Eigen::Vector2f o = all.T_map_scan[all.map.scan_index[i]].translation().head<2>().cast<float>();
    const Eigen::Vector2f d = all.map.points[i].head<2>() - o, c = Eigen::Vector2f(4.25f, 0) - o;
    const float t = std::clamp(c.dot(d) / std::max(d.squaredNorm(), 1e-6f), 0.0f, 1.0f);
    return (c - t * d).norm() > 4.0f;
  };
  for (int seeing : {1, 2}) {
    // Keep `seeing` scans whole; of every other scan only the returns whose rays miss the car.
    Scans s;
    s.map.AddFields(Field::kLabel | Field::kScanIndex);
    s.T_map_scan = all.T_map_scan;
    s.times_s = all.times_s;
    const int mid = 6;  // the scans nearest the car (x = 1.4 .. 4.1) see through it
    for (size_t i = 0; i < all.map.size(); ++i) {
      const int scan = static_cast<int>(all.map.scan_index[i]);
      const bool whole = scan >= mid && scan < mid + seeing;
      if (!whole && !ray_misses_car(i)) continue;
      s.map.points.push_back(all.map.points[i]);
      s.map.label.push_back(all.map.label[i]);
      s.map.scan_index.push_back(all.map.scan_index[i]);
    }
    const PersistenceInput in = EpochInput(prior.map, s, 1, nullptr);
    auto r = RunPersistence(in, params);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* c = ClusterNear(*r, true, 4.25f);
    ASSERT_NE(c, nullptr);
    ASSERT_EQ(c->scan_hits, 0);
    ASSERT_EQ(c->scan_passes, seeing) << "scans seeing through the car's place";
    const bool seen_empty = std::any_of(c->observations.begin(), c->observations.end(),
                                        [&](const Observation& o) { return o.time_s == in.session_start_s && o.z == 0; });
    EXPECT_EQ(seen_empty, seeing >= params.dynamic_min_pass_scans) << seeing << " scan(s) seeing through it";
  }
}

// A prior car whose place the session's scans hit, where the session object there is no
// association's partner (its centroid is beyond the 1 m gate). Re-parked 1.2 m along its bay, the
// car's flanks still fall into the prior car's voxels: the hits say only that a surface is
// there, and the session object's surface there decides, as for an associated pair: not the same
// object, the prior car goes (with the voxel hits alone it was "seen again" and stayed). The same
// car unmoved, of which a new wall leaves the session only its -x end (a partial view whose
// centroid is 1.3 m off): the same surface, seen twice, it stays.
TEST(PersistenceTest, HitsOnAPriorObjectCountOnlyWhenTheSurfaceThereIsTheSame) {
  const Box car{{2, -1, 0}, {6.5f, 0.8f, 1.5f}, sem::kCar, 1};
  const Box moved{{3.2f, -1, 0}, {7.7f, 0.8f, 1.5f}, sem::kCar, 1};
  const Box hide_plus_x{{3.6f, -1.4f, 0}, {20.0f, -1.2f, 2.5f}, sem::kBuilding, 0};
  const Scans prior = Simulate({kWall, car}, 10, -15, 15);
  for (bool reparked : {true, false}) {
    const Scans session = reparked ? Simulate({kWall, moved}, 12, -15, 15) : Simulate({kWall, car, hide_plus_x}, 12, -15, 15);
    const PersistenceInput in = EpochInput(prior.map, session, 1, nullptr);
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* old_car = ClusterNear(*r, true, 4.25f);
    ASSERT_NE(old_car, nullptr);
    ASSERT_LT(old_car->associated, 0) << "the session's cluster must be outside the association gate";
    ASSERT_GE(old_car->scan_hits, old_car->scan_passes) << "the session's scans must hit its voxels (as often as they pass it)";
    const std::string obs = ObsString(*old_car);
    EXPECT_EQ(old_car->mpe_state, reparked ? 0 : 1)
        << (reparked ? "re-parked" : "unmoved") << ": posterior " << old_car->posterior << " observations" << obs;
  }
}

// A session registered a few centimetres off (a rotation error of 0.02 deg is 3.5 cm 100 m away)
// shifts every surface it saw by that much, the standing car's side and ends beyond
// overlap_distance_m of the prior's view of them (agreement 0.17 with no offset undone, below
// same_object_overlap). The offset is measured on the surroundings (the walls and the ground
// around the car) and undone before the two views are compared: the car, unmoved, is the same
// object and stays. Both for the associated session cluster and for a prior object whose place
// the session hit where the session's cluster is beyond the association gate (the car's +x end
// hidden by a new wall). That a car moved while its surroundings stayed still goes is
// ACarReParkedCentimetresOffIsNotTheSameObjectUnmoved.
TEST(PersistenceTest, AnUnmovedObjectIsTheSameThroughTheSessionsRegistrationOffset) {
  const Box car{{2, -1, 0}, {6.5f, 0.8f, 1.5f}, sem::kCar, 1};
  const Box hide_plus_x{{3.6f, -1.4f, 0}, {20.0f, -1.2f, 2.5f}, sem::kBuilding, 0};
  // A cross wall beyond the car's +x end: with the long wall behind it, vertical planes of both
  // horizontal directions around the car.
  const Box cross{{9.0f, -3.0f, 0}, {9.3f, 3.0f, 4}, sem::kBuilding, 0};
  // Off across both the car's side and its ends (only its top, one scan line, stays on the prior's
  // surface): 1.6 sigmas a direction of the views' offset (0.02 m x sqrt(2)).
  const Eigen::Vector3f off(0.045f, 0.045f, 0.0f);
  const Scans prior = Simulate({kWall, cross, car}, 10, -15, 15);
  for (bool hidden_end : {false, true}) {
    Scans session = hidden_end ? Simulate({kWall, cross, car, hide_plus_x}, 12, -15, 15)
                               : Simulate({kWall, cross, car}, 12, -15, 15);
    for (auto& p : session.map.points) p += off;
    for (auto& T : session.T_map_scan) T.translation() += off.cast<double>();
    PersistenceInput in = EpochInput(prior.map, session, 1, nullptr);
    in.registration_sigma_m = 0.02;
    auto r = RunPersistence(in, PersistenceParams{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const ClusterReport* old_car = ClusterNear(*r, true, 4.25f);
    ASSERT_NE(old_car, nullptr);
    if (hidden_end) {
      ASSERT_LT(old_car->associated, 0) << "the session's cluster must be outside the association gate";
      ASSERT_GE(old_car->scan_hits, old_car->scan_passes);
    } else {
      ASSERT_GE(old_car->associated, 0);
    }
    const std::string obs = ObsString(*old_car);
    EXPECT_EQ(old_car->mpe_state, 1) << (hidden_end ? "+x end hidden" : "whole") << ": posterior "
                                     << old_car->posterior << " overlap " << old_car->overlap << " observations"
                                     << obs;
  }
}

// Two sessions' scan lines cross a car's side (the plane y = 0) at different heights: every
// point of one lies on the other's surface, though none is near one of the other's points. The
// plane test sees that; point-to-point agreement (radius 0) does not; the same lines 0.1 m off
// the plane (another car's side) agree with neither.
TEST(SurfaceAgreementTest, ScanLinesOfOneSurfaceAgreeWhereTheyDoNotCross) {
  auto lines = [](float z0, float y, int rows) {
    std::vector<Eigen::Vector3f> pts;
    for (int row = 0; row < rows; ++row)
      for (int k = 0; k < 40; ++k) pts.emplace_back(0.1f * k, y, z0 + 0.3f * row);
    return pts;
  };
  // a's lines lie between b's (0.15 m from the nearest ones above and below).
  const std::vector<Eigen::Vector3f> a = lines(0.6f, 0.0f, 3), b = lines(0.45f, 0.0f, 4), c = lines(0.45f, 0.1f, 4);
  const KdTree3f tb(b), tc(c);
  EXPECT_GT(SurfaceAgreement(a, b, tb, 0.03f, 0.3f), 0.9);
  EXPECT_LT(SurfaceAgreement(a, b, tb, 0.03f, 0.0f), 0.05);
  EXPECT_LT(SurfaceAgreement(a, c, tc, 0.03f, 0.3f), 0.05);
  EXPECT_EQ(SurfaceAgreement({}, b, tb, 0.03f, 0.3f), 0.0);
  // One scan line alone spans no plane: only points near its own points agree.
  const std::vector<Eigen::Vector3f> one(b.begin(), b.begin() + 40);
  const KdTree3f t1(one);
  EXPECT_LT(SurfaceAgreement(a, one, t1, 0.03f, 0.3f), 0.05);
}

// A car-sized box surface (top, one side, one end; random samples) seen twice: unmoved (other
// samples, 2 cm noise) the motion is ~0 (and not significant); shifted by a known offset or
// turned, it is recovered, by point-to-point ICP and by the point-to-plane motion.
std::vector<Eigen::Vector3f> CarBoxSurface(float dx, float dy, float yaw, uint32_t seed, float half_length = 2.2f,
                                           float half_width = 0.9f, int per_face = 500) {
  std::vector<Eigen::Vector3f> pts;
  uint32_t h = seed;
  auto u = [&](float lo, float hi) {
    h = h * 1664525u + 1013904223u;
    return lo + (hi - lo) * static_cast<float>(h >> 8) / 16777216.0f;
  };
  auto noise = [&] { return u(-0.02f, 0.02f); };
  const float c = std::cos(yaw), sn = std::sin(yaw);
  auto put = [&](float x, float y, float z) {
    pts.emplace_back(c * x - sn * y + dx + noise(), sn * x + c * y + dy + noise(), z + noise());
  };
  // Random samples (a regular grid would alias ICP to grid steps).
  for (int i = 0; i < per_face * 8 / 5; ++i) put(u(-half_length, half_length), u(-half_width, half_width), 1.5f);
  for (int i = 0; i < per_face; ++i) put(u(-half_length, half_length), -half_width, u(0.3f, 1.5f));
  for (int i = 0; i < per_face * 2 / 5; ++i) put(half_length, u(-half_width, half_width), u(0.3f, 1.5f));
  return pts;
}

TEST(SurfaceDisplacementTest, RecoversKnownMotionAndZeroForTheSameSurface) {
  const auto a = CarBoxSurface(0, 0, 0, 1);
  EXPECT_LT(SurfaceDisplacement(CarBoxSurface(0, 0, 0, 2), a), 0.03);
  EXPECT_NEAR(SurfaceDisplacement(CarBoxSurface(0.3f, -0.2f, 0, 3), a), std::hypot(0.3, 0.2), 0.05);
  EXPECT_GT(SurfaceDisplacement(CarBoxSurface(0, 0, 0.15f, 4), a), 0.1);  // turned by 0.15 rad
  EXPECT_EQ(SurfaceDisplacement({}, a), 0.0);
}

TEST(SurfaceMotionTest, RecoversKnownMotionAndZeroForTheSameSurface) {
  const auto a = CarBoxSurface(0, 0, 0, 1);
  const SurfaceMotion same = EstimateSurfaceMotion(CarBoxSurface(0, 0, 0, 2), a);
  EXPECT_LT(same.shift_m, 0.01);
  EXPECT_LT(same.significance, 16.27);
  EXPECT_NEAR(EstimateSurfaceMotion(CarBoxSurface(0.3f, -0.2f, 0, 3), a).shift_m, std::hypot(0.3, 0.2), 0.02);
  EXPECT_GT(EstimateSurfaceMotion(CarBoxSurface(0, 0, 0.15f, 4), a).shift_m, 0.1);  // turned by 0.15 rad
  EXPECT_EQ(EstimateSurfaceMotion({}, a).shift_m, 0.0);
  // The roof alone constrains nothing on the ground: no motion is claimed.
  std::vector<Eigen::Vector3f> roof_a, roof_b;
  for (const auto& q : a) if (q.z() > 1.45f) roof_a.push_back(q);
  for (const auto& q : CarBoxSurface(0.25f, 0, 0, 5)) if (q.z() > 1.45f) roof_b.push_back(q);
  EXPECT_EQ(EstimateSurfaceMotion(roof_b, roof_a).shift_m, 0.0);
}

// Cases that the point-to-point test alone called "the same object unmoved" on campus worlds:
// a car re-parked 7 cm off and turned by 0.025 rad (significant with dense views), and another
// car of nearly the same size 0.13 m along in the same bay. The same car re-sampled is not
// significant, and neither is a sparse view of the re-parked one (too few points on planes).
TEST(SurfaceMotionTest, SmallMotionsAreSignificantOnlyWhereTheViewsAreDense) {
  const auto a = CarBoxSurface(0, 0, 0, 11);
  const SurfaceMotion reparked = EstimateSurfaceMotion(CarBoxSurface(0.02f, 0.07f, 0.025f, 12), a);
  EXPECT_GT(reparked.shift_m, 0.05);
  EXPECT_GT(reparked.significance, 16.27);
  const SurfaceMotion other_car = EstimateSurfaceMotion(CarBoxSurface(0.12f, 0.05f, 0, 13, 2.25f, 0.92f), a);
  EXPECT_GT(other_car.shift_m, 0.1);
  const SurfaceMotion unmoved = EstimateSurfaceMotion(CarBoxSurface(0, 0, 0, 14), a);
  EXPECT_LT(unmoved.shift_m, 0.03);
  EXPECT_LT(unmoved.significance, 16.27);
  // 40 samples on a side: too few within 0.3 m of each other to fit planes, so no motion claimed.
  const SurfaceMotion sparse = EstimateSurfaceMotion(CarBoxSurface(0.02f, 0.07f, 0.025f, 15, 2.2f, 0.9f, 40),
                                                     CarBoxSurface(0, 0, 0, 16, 2.2f, 0.9f, 40));
  EXPECT_LT(sparse.significance, 16.27);
  // 150 on a side: 3 cm is told apart (a moved object is one that moved).
  EXPECT_GT(EstimateSurfaceMotion(CarBoxSurface(0.0f, 0.03f, 0, 17, 2.2f, 0.9f, 150),
                                  CarBoxSurface(0, 0, 0, 18, 2.2f, 0.9f, 150)).significance, 16.27);
}


// Four scan lines of a car's side, 120 points, against a dense view of the car: moved onto the
// dense view's planes the lines slide along the side (0.27 m at significance 50, "moved"),
// moved the other way the dense view stays put. A motion must be seen both ways: the same car
// unmoved is the same object; the lines 6 cm off the side (the car re-parked across its bay) are
// not.
TEST(SurfaceMotionTest, AMotionMustBeSeenBothWays) {
  const auto a = CarBoxSurface(0, 0, 0, 31);
  auto side_lines = [](float dy) {
    std::vector<Eigen::Vector3f> b;
    uint32_t h = 7;
    auto u = [&](float lo, float hi) {
      h = h * 1664525u + 1013904223u;
      return lo + (hi - lo) * static_cast<float>(h >> 8) / 16777216.0f;
    };
    for (float z = 0.45f; z < 1.5f; z += 0.3f)
      for (int i = 0; i < 30; ++i) b.emplace_back(u(-2.2f, 2.2f) + u(-0.02f, 0.02f), -0.9f + dy + u(-0.02f, 0.02f), z + u(-0.01f, 0.01f));
    return b;
  };
  const KdTree3f ta(a);
  const std::vector<Eigen::Vector3f> same = side_lines(0.0f), moved = side_lines(-0.06f);
  const SurfaceMotion onto_dense = EstimateSurfaceMotion(same, a, 0.4f, 20, 0.02, &ta);
  ASSERT_GT(onto_dense.shift_m, 0.1) << "the scene must show the false motion it is about";
  ASSERT_GT(onto_dense.significance, 16.27);
  EXPECT_TRUE(SameObjectUnmoved(a, ta, same, AgreementTest{}, PersistenceParams{}));
  EXPECT_FALSE(SameObjectUnmoved(a, ta, moved, AgreementTest{}, PersistenceParams{}));
}

// Two sessions, each registered to the map within ~2 cm, see one unmoved car 3 cm apart: with
// dense views that offset is significant for the motion test alone (its covariance knows only
// the surface noise), and not once the registration's sigma is added. A turn of 0.025 rad (the
// re-parked car above) stays significant: the registration offsets the views, it does not turn
// an object within them.
TEST(SurfaceMotionTest, AnOffsetTheRegistrationExplainsIsNotSignificant) {
  const auto a = CarBoxSurface(0, 0, 0, 21);
  const double reg = std::sqrt(2.0) * 0.02;
  const SurfaceMotion exact = EstimateSurfaceMotion(CarBoxSurface(0.0f, 0.03f, 0, 22), a);
  EXPECT_GT(exact.significance, 16.27) << "without the registration term the test must call 3 cm significant";
  const SurfaceMotion registered = EstimateSurfaceMotion(CarBoxSurface(0.0f, 0.03f, 0, 22), a, 0.4f, 20, 0.02, nullptr, reg);
  EXPECT_NEAR(registered.shift_m, exact.shift_m, 1e-9) << "the estimate itself does not change";
  EXPECT_LT(registered.significance, 16.27);
  const SurfaceMotion turned = EstimateSurfaceMotion(CarBoxSurface(0.02f, 0.07f, 0.025f, 23), a, 0.4f, 20, 0.02, nullptr, reg);
  EXPECT_GT(turned.significance, 16.27);
}

// A long-parked van seen densely before, and now from far off: 30 points of its side and end,
// and the session's heading error (0.03 deg sigma) turns a place 80 m from its scans by up to
// ~0.15 m. Offset 0.13 m by that, the sparse view is the same van unmoved once the lever arm's
// sigma is allowed (no plane motion can tell registration from motion on 30 points, the ICP's
// shift alone decides), and not without it. The same view re-parked 0.4 m is still another
// object. HeadingLeverSigma grows with the distance from the scans' mean position.
TEST(SameObjectUnmovedTest, AFarSparseViewIsAllowedTheHeadingErrorsLeverArm) {
  const auto dense = CarBoxSurface(0, 0, 0, 41);
  const KdTree3f td(dense);
  PersistenceInput in;
  in.registration_sigma_m = 0.02;
  in.registration_sigma_deg = 0.03;
  in.T_map_scan = {MakeTransform(-85, 0, 1.8, 0), MakeTransform(-75, 0, 1.8, 0)};  // mean 80 m away
  const double lever = HeadingLeverSigma(in, {-80.0f, 0.0f}, {0, 0, 1});
  EXPECT_NEAR(lever, 80.0 * 0.03 * M_PI / 180.0, 1e-6);
  EXPECT_LT(HeadingLeverSigma(in, {-80.0f, 0.0f}, {-79, 0, 1}), 0.001) << "beside the scans it moves nothing";
  in.T_map_scan.clear();
  EXPECT_EQ(HeadingLeverSigma(in, {-80.0f, 0.0f}, {0, 0, 1}), 0.0) << "no scans: no place to turn about";
  const double views_sigma = std::sqrt(2.0) * in.registration_sigma_m;
  // The far view: three scan lines across the side (y = -0.9) and the end (x = 2.2), offset
  // along the van by `off`, as a re-park along its bay would move them.
  auto far_view = [](float off) {
    std::vector<Eigen::Vector3f> v;
    for (float z : {0.6f, 0.9f, 1.2f}) {
      for (int i = 0; i < 6; ++i) v.emplace_back(-2.0f + 0.8f * i + off, -0.9f, z);
      for (int i = 0; i < 4; ++i) v.emplace_back(2.2f + off, -0.75f + 0.5f * i, z);
    }
    return v;
  };
  const PersistenceParams p;
  for (float off : {0.13f, 0.4f}) {
    const auto sparse = far_view(off);
    ASSERT_LT(sparse.size(), static_cast<size_t>(p.min_shift_constraints)) << "the view must be sparse";
    float shift = 0;
    const bool without = SameObjectUnmoved(dense, td, sparse, AgreementTest{}, p, views_sigma, nullptr, &shift);
    const bool with = SameObjectUnmoved(dense, td, sparse, AgreementTest{}, p, views_sigma, nullptr, nullptr, lever);
    if (off < 0.2f) {
      ASSERT_GT(shift, p.max_object_shift_m) << "the scene must show the offset it is about";
      EXPECT_FALSE(without);
      EXPECT_TRUE(with) << "ICP shift " << shift << " m, lever sigma " << lever << " m";
    } else {
      EXPECT_FALSE(with) << "re-parked 0.4 m: ICP shift " << shift << " m";
    }
  }
}

// A bin (a cylinder of 0.3 m radius, the plane fit's own scale) seen twice unmoved, from
// directions 6 deg apart: the point-to-plane motion claims 5-6 cm, significant in both
// directions, where the point-to-point ICP sees 3 mm. SameObjectUnmoved calls an object moved
// only when both see it, so the bin is one object unmoved; moved by 0.25 m it is not; and the
// car re-parked 7 cm and turned (SmallMotionsAreSignificantOnlyWhereTheViewsAreDense) is still
// moved, which both estimates see.
std::vector<Eigen::Vector3f> BinSurface(float view_deg, float dx, uint32_t seed) {
  std::vector<Eigen::Vector3f> pts;
  uint32_t h = seed;
  auto u = [&](float lo, float hi) {
    h = h * 1664525u + 1013904223u;
    return lo + (hi - lo) * static_cast<float>(h >> 8) / 16777216.0f;
  };
  const float c = view_deg * static_cast<float>(M_PI) / 180.0f;
  for (int i = 0; i < 200; ++i) {  // the side facing the sensor (+-69 deg), 2 cm noise
    const float a = c + u(-1.2f, 1.2f), z = u(0.0f, 1.05f), r = 0.3f + u(-0.02f, 0.02f);
    pts.emplace_back(dx + r * std::cos(a), r * std::sin(a), z);
  }
  return pts;
}

TEST(SameObjectTest, ACurvedSurfaceIsMovedOnlyWhenBothEstimatesSeeIt) {
  const PersistenceParams p;
  const AgreementTest t{p.overlap_distance_m, p.surface_plane_radius_m, p.same_object_overlap};
  const auto a = BinSurface(0.0f, 0.0f, 101), b = BinSurface(6.0f, 0.0f, 201);
  const KdTree3f ta(a);
  const SurfaceMotion m1 = EstimateSurfaceMotion(b, a), m2 = EstimateSurfaceMotion(a, b);
  ASSERT_GT(std::min(m1.shift_m, m2.shift_m), p.min_object_shift_m) << "the plane fit must claim a motion here";
  ASSERT_GT(std::min(m1.significance, m2.significance), p.shift_significance_chi2);
  ASSERT_LT(std::min(SurfaceDisplacement(b, a), SurfaceDisplacement(a, b)), p.min_object_shift_m);
  float overlap = 0, shift = 0;
  EXPECT_TRUE(SameObjectUnmoved(a, ta, b, t, p, 0.0, &overlap, &shift)) << "overlap " << overlap << " shift " << shift;
  EXPECT_FALSE(SameObjectUnmoved(a, ta, BinSurface(6.0f, 0.25f, 301), t, p));
  const auto car = CarBoxSurface(0, 0, 0, 11);
  const KdTree3f tcar(car);
  EXPECT_FALSE(SameObjectUnmoved(car, tcar, CarBoxSurface(0.02f, 0.07f, 0.025f, 12), t, p));
  EXPECT_TRUE(SameObjectUnmoved(car, tcar, CarBoxSurface(0, 0, 0, 14), t, p));
}

// Two sessions' views of an unmoved car, each session registered with its own error: the views
// are the offset between the two frames apart, here 0.113 m (0.085 m and 0.075 m, 2.0 and 1.8
// sigmas an axis of the views' offset for sessions registered to 0.03 m an axis: 0.03 m x
// sqrt(2)), beyond max_object_shift_m (0.1 m).
// The point-to-point ICP measures that offset; a frame offset the registration explains is not
// a motion, for the ICP as for the plane motion: the same object unmoved. With exact frames
// (sigma 0) the same 0.113 m is a motion, and a re-park by 0.25 m is one whatever the
// registration. Development seed 1, hdl64e, labelled, session 3: a long-parked van's close
// view lay 0.11 m from its earlier far views through the session's registration (0.002 m with
// the true poses), and went as another object.
TEST(SameObjectTest, AnOffsetTheRegistrationExplainsIsNotAMotion) {
  const PersistenceParams p;
  const AgreementTest t{p.overlap_distance_m, p.surface_plane_radius_m, p.same_object_overlap};
  const double views_sigma = std::sqrt(2.0) * 0.03;
  const auto car = CarBoxSurface(0, 0, 0, 31);
  const KdTree3f tcar(car);
  const auto offset = CarBoxSurface(0.085f, 0.075f, 0, 32);
  ASSERT_GT(std::min(SurfaceDisplacement(offset, car), SurfaceDisplacement(car, offset)), p.max_object_shift_m)
      << "the ICP must see the frames' offset";
  float overlap = 0, shift = 0;
  EXPECT_TRUE(SameObjectUnmoved(car, tcar, offset, t, p, views_sigma, &overlap, &shift))
      << "overlap " << overlap << " shift " << shift;
  EXPECT_FALSE(SameObjectUnmoved(car, tcar, offset, t, p, 0.0)) << "with exact frames it moved";
  EXPECT_FALSE(SameObjectUnmoved(car, tcar, CarBoxSurface(0.25f, 0.0f, 0, 33), t, p, views_sigma));
  EXPECT_TRUE(SameObjectUnmoved(car, tcar, CarBoxSurface(0, 0, 0, 34), t, p, views_sigma));
}

TEST(PersistenceHistoryTest, SerialisationRoundTripsAndRejectsCorruption) {
  PersistenceHistory h(1.5f);
  for (int i = 0; i < 50; ++i) {
    HistoryEntry e;
    e.time_s = i * 1000.0;
    e.centroid_m = Eigen::Vector3f(i * 0.7f - 10, -i * 0.3f, 0.5f);
    e.semantic_class = i % 2 ? sem::kCar : sem::kBicycle;
    e.present = i % 3 != 0;
    h.Add(e);
  }
  const std::vector<uint8_t> bytes = h.Serialize();
  auto back = PersistenceHistory::Deserialize(bytes);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_TRUE(*back == h);
  EXPECT_EQ(back->num_entries(), 50u);
  EXPECT_EQ(back->Lookup({-10, 0, 0.5f}, 0.5f, 1e9).size(), 1u);
  for (size_t at : {size_t{0}, size_t{9}, bytes.size() / 2, bytes.size() - 1}) {
    std::vector<uint8_t> flipped = bytes;
    flipped[at] ^= 0x40;
    auto r = PersistenceHistory::Deserialize(flipped);
    ASSERT_FALSE(r.ok()) << "flip at " << at;
    EXPECT_EQ(r.status().code(), StatusCode::kCorruption);
  }
  for (size_t len : {size_t{3}, size_t{20}, bytes.size() - 9}) {
    auto r = PersistenceHistory::Deserialize(std::vector<uint8_t>(bytes.begin(), bytes.begin() + len));
    ASSERT_FALSE(r.ok()) << "truncated to " << len;
  }
}

}  // namespace
}  // namespace mapkeep::persistence
