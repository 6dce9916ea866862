// A prior given as a raw session of scans is cleaned of its own moving objects before it serves
// as the map (issue 21, contract 4): also a car that keeps pace ahead of the robot for the whole
// session, the case where the prior's moving-object points stayed in the lifelong map. No labels:
// the free-space evidence of the prior's own scans must do it.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "core/common/kdtree.h"
#include "core/pipeline/process.h"

namespace mapkeep::pipeline {
namespace {

constexpr float kSensorHeight = 1.8f;
constexpr float kLeadDistance = 12.0f;  // the lead car's rear face ahead of the sensor

// What a sensor at x along a straight street sees, as points on the rays it casts: the street
// (ground z = 0), a facade on each side (|y| = 8 m) and the rear face, roof and sides of a car
// kLeadDistance ahead. Rays are cast analytically (azimuth x elevation grid), nearest hit wins.
struct Hit {
  Eigen::Vector3f p;
  bool car = false;
};

std::vector<Hit> Scan(float sensor_x) {
  std::vector<Hit> out;
  const Eigen::Vector3f o(sensor_x, 0.0f, kSensorHeight);
  const float car_x0 = sensor_x + kLeadDistance, car_x1 = car_x0 + 4.5f;
  for (int ie = 0; ie < 32; ++ie) {
    const float el = (-25.0f + 40.0f * ie / 31.0f) * static_cast<float>(M_PI) / 180.0f;
    for (int ia = 0; ia < 720; ++ia) {
      const float az = ia * 0.5f * static_cast<float>(M_PI) / 180.0f;
      const Eigen::Vector3f d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
      float best = 60.0f;
      bool car = false;
      auto consider = [&](float t, bool is_car) {
        if (t > 0.5f && t < best) best = t, car = is_car;
      };
      if (d.z() < 0) consider(-o.z() / d.z(), false);                       // ground
      if (std::abs(d.y()) > 1e-6f) {                                         // facades
        const float t = (std::copysign(8.0f, d.y()) - o.y()) / d.y();
        if (o.z() + t * d.z() < 10.0f) consider(t, false);
      }
      // the car: an axis-aligned box x in [car_x0, car_x1], |y| <= 0.9, z in [0.2, 1.5]
      float t0 = 0.0f, t1 = 1e9f;
      const Eigen::Vector3f lo(car_x0, -0.9f, 0.2f), hi(car_x1, 0.9f, 1.5f);
      bool inside = true;
      for (int k = 0; k < 3 && inside; ++k) {
        if (std::abs(d[k]) < 1e-9f) {
          inside = o[k] >= lo[k] && o[k] <= hi[k];
          continue;
        }
        float a = (lo[k] - o[k]) / d[k], b = (hi[k] - o[k]) / d[k];
        if (a > b) std::swap(a, b);
        t0 = std::max(t0, a);
        t1 = std::min(t1, b);
        inside = t0 <= t1;
      }
      if (inside) consider(t0, true);
      if (best < 60.0f) out.push_back({o + best * d, car});
    }
  }
  return out;
}

TEST(PriorSession, ItsOwnMovingObjectsAndALeadCarAreRemovedWithoutLabels) {
  // 20 scans, 1 m apart (10 m/s at 10 Hz); the car drives at the same speed.
  MapInput prior;
  prior.source = "prior-session";
  prior.single_map = false;
  std::vector<uint8_t> is_car;
  for (uint32_t k = 0; k < 20; ++k) {
    const float x = static_cast<float>(k);
    prior.T_frame_scan.push_back(MakeTransform(x, 0.0, kSensorHeight, 0.0));
    for (const Hit& h : Scan(x)) {
      prior.cloud.points.push_back(h.p);
      prior.cloud.scan_index.push_back(k);
      is_car.push_back(h.car);
    }
  }
  prior.start_time_s = 1.7e9;
  prior.scan_times_s.resize(20);
  for (size_t k = 0; k < 20; ++k) prior.scan_times_s[k] = 0.1 * k;
  size_t car = 0;
  for (uint8_t c : is_car) car += c;
  ASSERT_GT(car, 1000u);

  size_t removed = 0;
  const ProcessParams defaults;
  auto cleaned = CleanPriorSession(prior, defaults, &removed);
  ASSERT_TRUE(cleaned.ok()) << cleaned.status().ToString();
  EXPECT_TRUE(cleaned->single_map);
  EXPECT_EQ(removed, prior.cloud.size() - cleaned->cloud.size());
  KdTree3f kept(cleaned->cloud.points);
  // Decidable: the car's places before the last min_trailing_passes (3) scans, which later
  // scans see empty often enough to call it gone, within the height slice of objects (0.3 m
  // and up; below it the car is not told from the road without labels). The rest (its last
  // three places, its lowest 0.1 m) may stay.
  size_t car_kept = 0, static_kept = 0, decidable = 0, decidable_kept = 0;
  for (size_t i = 0; i < is_car.size(); ++i) {
    const bool k = kept.AnyWithin(prior.cloud.points[i], 0.02f);
    (is_car[i] ? car_kept : static_kept) += k;
    if (is_car[i] && prior.cloud.scan_index[i] < 17 && prior.cloud.points[i].z() >= 0.3f) {
      ++decidable;
      decidable_kept += k;
    }
  }
  const size_t stat = is_car.size() - car;
  std::printf("lead car: %zu / %zu points kept (%zu / %zu of its decidable places); static %zu / %zu kept\n",
              car_kept, car, decidable_kept, decidable, static_kept, stat);
  // Measured before the object evidence (in-session free space alone): 850 of 1700 kept.
  EXPECT_LT(static_cast<double>(decidable_kept) / decidable, 0.05);
  EXPECT_LT(static_cast<double>(car_kept) / car, 0.3) << car_kept << " of " << car << " lead-car points kept";
  EXPECT_GT(static_cast<double>(static_kept) / stat, 0.97);

  // RunProcess cleans a prior of scans itself: the lifelong map with a session of the same
  // street three months later, without the car, holds no more of it than the cleaned prior.
  MapInput session;
  session.source = "session";
  session.single_map = false;
  for (uint32_t k = 0; k < 10; ++k) {
    const float x = 2.0f * k;
    session.T_frame_scan.push_back(MakeTransform(x, 0.0, kSensorHeight, 0.0));
    for (const Hit& h : Scan(x))
      if (!h.car) {
        session.cloud.points.push_back(h.p);
        session.cloud.scan_index.push_back(k);
      }
  }
  session.start_time_s = 1.7e9 + 90 * 86400.0;  // three months later
  ProcessParams pp;
  pp.T_map_session = Isometry3d::Identity();
  auto out = RunProcess(prior, session, pp);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  EXPECT_EQ(out->report.prior_in_session_removed, removed);
  KdTree3f lifelong(out->lifelong_map.points);
  size_t car_in_map = 0;
  for (size_t i = 0; i < is_car.size(); ++i)
    if (is_car[i] && lifelong.AnyWithin(prior.cloud.points[i], 0.02f)) ++car_in_map;
  EXPECT_LE(car_in_map, car_kept)
      << car_in_map << " of " << car << " lead-car points in the lifelong map";

  // Taken as it is (clean_prior_session off), the prior's car is left to the session's
  // evidence: the session saw the street empty at the car's places, and the prior's objects it
  // saw go whole (also their points its rays did not reach), so the lifelong map holds no less
  // of the car than with the cleaning (it held more before the per-object rule).
  pp.clean_prior_session = false;
  auto raw = RunProcess(prior, session, pp);
  ASSERT_TRUE(raw.ok()) << raw.status().ToString();
  EXPECT_EQ(raw->report.prior_in_session_removed, 0u);
  KdTree3f raw_map(raw->lifelong_map.points);
  size_t car_in_raw = 0;
  for (size_t i = 0; i < is_car.size(); ++i)
    if (is_car[i] && raw_map.AnyWithin(prior.cloud.points[i], 0.02f)) ++car_in_raw;
  EXPECT_GE(car_in_raw, car_in_map);
}


// A car re-parked 0.6 m along its bay: the session's view of it hides the far side of the
// prior's car (the prior map holds all of its faces: an earlier session drove round it), which
// no ray of the session reaches. Persistence decides the prior's car as an object (another
// surface in its place: quasi-static), so all of its points go, also those the session's rays
// did not reach; a car and a wall the session never came near stay (a session never erases
// what it did not see). Before the decision was per object, the far face stayed in the map.
TEST(PriorMap, AnObjectTheSessionSawGoesWholeWhatItNeverSawStays) {
  constexpr uint16_t kRoad = 40, kBuilding = 50, kCar = 10;
  // Box faces sampled every 5 cm (an axis-aligned box x0..x1, y0..y1, z 0.2..1.5).
  auto box_surface = [](float x0, float x1, float y0, float y1, std::vector<Eigen::Vector3f>& out) {
    const float z0 = 0.2f, z1 = 1.5f, step = 0.05f;
    for (float a = x0; a <= x1; a += step)
      for (float z = z0; z <= z1; z += step) {
        out.emplace_back(a, y0, z);
        out.emplace_back(a, y1, z);
      }
    for (float b = y0; b <= y1; b += step)
      for (float z = z0; z <= z1; z += step) {
        out.emplace_back(x0, b, z);
        out.emplace_back(x1, b, z);
      }
    for (float a = x0; a <= x1; a += step)
      for (float b = y0; b <= y1; b += step) out.emplace_back(a, b, z1);
  };
  PointCloud prior_cloud;
  prior_cloud.AddFields(static_cast<FieldMask>(Field::kLabel));
  auto add = [&](const Eigen::Vector3f& q, uint16_t l) {
    prior_cloud.points.push_back(q);
    prior_cloud.label.push_back(l);
  };
  for (float x = -10.0f; x <= 40.0f; x += 0.2f)
    for (float y = -7.8f; y <= 7.8f; y += 0.2f) add({x, y, 0.0f}, kRoad);
  for (float x = -10.0f; x <= 40.0f; x += 0.1f)
    for (float z = 0.0f; z <= 6.0f; z += 0.1f) {
      add({x, 8.0f, z}, kBuilding);
      add({x, -8.0f, z}, kBuilding);
    }
  std::vector<Eigen::Vector3f> car, far_car, far_wall;
  box_surface(10.0f, 14.5f, -4.9f, -3.1f, car);
  box_surface(150.0f, 154.5f, -4.9f, -3.1f, far_car);  // beyond every ray of the session
  for (float x = 140.0f; x <= 160.0f; x += 0.1f)
    for (float z = 0.0f; z <= 6.0f; z += 0.1f) far_wall.emplace_back(x, -8.0f, z);
  for (const auto& q : car) add(q, kCar);
  for (const auto& q : far_car) add(q, kCar);
  for (const auto& q : far_wall) add(q, kBuilding);
  MapInput prior = MapInputFromCloud(prior_cloud, "prior map");
  prior.start_time_s = 1.7e9;

  // The session: the street with the car 0.6 m further along, labelled, 11 scans 2 m apart.
  const float cx0 = 10.6f, cx1 = 15.1f, cy0 = -4.9f, cy1 = -3.1f;
  MapInput session;
  session.source = "session";
  session.single_map = false;
  session.cloud.AddFields(Field::kLabel | Field::kScanIndex);
  for (uint32_t k = 0; k < 11; ++k) {
    const float sx = 2.0f * k;
    const Eigen::Vector3f o(sx, 0.0f, kSensorHeight);
    session.T_frame_scan.push_back(MakeTransform(sx, 0.0, kSensorHeight, 0.0));
    for (int ie = 0; ie < 32; ++ie) {
      const float el = (-25.0f + 40.0f * ie / 31.0f) * static_cast<float>(M_PI) / 180.0f;
      for (int ia = 0; ia < 720; ++ia) {
        const float az = ia * 0.5f * static_cast<float>(M_PI) / 180.0f;
        const Eigen::Vector3f d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
        float best = 60.0f;
        uint16_t label = 0;
        if (d.z() < 0 && -o.z() / d.z() < best) best = -o.z() / d.z(), label = kRoad;
        if (std::abs(d.y()) > 1e-6f) {
          const float t = (std::copysign(8.0f, d.y()) - o.y()) / d.y();
          if (t > 0 && t < best && o.z() + t * d.z() < 6.0f) best = t, label = kBuilding;
        }
        float t0 = 0.0f, t1 = 1e9f;
        const Eigen::Vector3f lo(cx0, cy0, 0.2f), hi(cx1, cy1, 1.5f);
        bool inside = true;
        for (int a = 0; a < 3 && inside; ++a) {
          if (std::abs(d[a]) < 1e-9f) {
            inside = o[a] >= lo[a] && o[a] <= hi[a];
            continue;
          }
          float u = (lo[a] - o[a]) / d[a], v = (hi[a] - o[a]) / d[a];
          if (u > v) std::swap(u, v);
          t0 = std::max(t0, u);
          t1 = std::min(t1, v);
          inside = t0 <= t1;
        }
        if (inside && t0 > 0.5f && t0 < best) best = t0, label = kCar;
        if (best >= 60.0f) continue;
        session.cloud.points.push_back(o + best * d);  // the session frame (= the map frame here)
        session.cloud.label.push_back(label);
        session.cloud.scan_index.push_back(k);
      }
    }
  }
  session.scan_times_s.resize(11);
  for (size_t k = 0; k < 11; ++k) session.scan_times_s[k] = 0.1 * k;
  session.start_time_s = 1.7e9 + 90 * 86400.0;
  session.points_read = session.cloud.size();

  ProcessParams pp;
  pp.T_map_session = Isometry3d::Identity();
  auto out = RunProcess(prior, session, pp);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  const KdTree3f life(out->lifelong_map.points);
  auto share_kept = [&](const std::vector<Eigen::Vector3f>& pts) {
    size_t n = 0;
    for (const auto& q : pts) n += life.AnyWithin(q, 0.02f);
    return static_cast<double>(n) / static_cast<double>(pts.size());
  };
  size_t far_face = 0, far_face_kept = 0;  // the prior car's face the session car hides
  for (const auto& q : car)
    if (std::abs(q.y() - cy0) < 1e-3f && q.x() > cx0 + 0.1f) {
      ++far_face;
      far_face_kept += life.AnyWithin(q, 0.02f);
    }
  std::printf("re-parked car: prior car %.3f kept (hidden face %zu / %zu), unseen car %.3f, unseen wall %.3f; "
              "unobserved prior points restored %zu\n",
              share_kept(car), far_face_kept, far_face, share_kept(far_car), share_kept(far_wall),
              out->report.prior_unobserved_restored);
  ASSERT_GT(far_face, 500u);
  EXPECT_LT(share_kept(car), 0.02);
  EXPECT_EQ(far_face_kept, 0u);
  EXPECT_GT(share_kept(far_car), 0.99);  // decided quasi-static by the survival model alone: kept
  EXPECT_GT(share_kept(far_wall), 0.99);
  EXPECT_GT(out->report.prior_unobserved_restored, 0u);
}

}  // namespace
}  // namespace mapkeep::pipeline
