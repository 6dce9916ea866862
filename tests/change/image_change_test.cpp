// Image-based (LLMF) change detection on the same ray-cast block world as the voxel tests.
#include <fstream>

#include <gtest/gtest.h>

#include "core/change/image_change.h"
#include "tests/change/synthetic_world.h"
#include "tests/common/test_support.h"

namespace mapkeep::change {
namespace {

using testworld::Box;

struct Scene {
  Box removed{{4, -1, 0}, {6, 1, 2.5f}, semantic::kOtherStructure, 1};
  Box added{{-1, 5, 0}, {1, 7, 2.0f}, semantic::kBuilding, 2};
  Box kept{{-6, -1, 0}, {-4, 1, 3.0f}, semantic::kBuilding, 3};
  Box wall{{14, -20, 0}, {14.5f, 20, 6.0f}, semantic::kBuilding, 4};
  Box hidden{{17, -1, 0}, {19, 1, 2.0f}, semantic::kOtherStructure, 5};
  PointCloud prior_map, session_map, same_session_map;
  std::vector<Eigen::Vector3f> origins;
};

const Scene& GetScene() {
  static const Scene s = [] {
    Scene x;
    testworld::World prior, session;
    prior.ground_half_extent_m = session.ground_half_extent_m = 24;
    prior.boxes = {x.removed, x.kept, x.wall, x.hidden};
    session.boxes = {x.added, x.kept, x.wall};
    testworld::Lidar dense;
    dense.azimuth_steps = 1440;
    dense.elevation_steps = 48;
    dense.max_range_m = 30;
    x.prior_map = testworld::ScanAll(
        prior, {{0, -8, 1.5f}, {0, 8, 1.5f}, {-10, 0, 1.5f}, {10, -4, 1.5f}, {20, 0, 1.5f}, {20, 5, 1.5f}}, dense);
    testworld::Lidar sparse;
    sparse.max_range_m = 25;
    for (int i = 0; i < 6; ++i) x.origins.emplace_back(-10.0f + 4.0f * i, -3.0f, 1.8f);
    x.origins.emplace_back(0.0f, 10.0f, 1.8f);
    x.session_map = testworld::ScanAll(session, x.origins, sparse);
    x.same_session_map = testworld::ScanAll(prior, x.origins, sparse);
    return x;
  }();
  return s;
}

ObservedRegion Rays(const PointCloud& session, const std::vector<Eigen::Vector3f>& origins) {
  auto r = CastRays(session.points, session.scan_index, origins, {.voxel_size_m = 0.25f});
  EXPECT_TRUE(r.ok());
  return ObservedRegion::FromRays(std::move(r).value());
}

double Share(const PointCloud& c, const std::vector<uint8_t>& cls, const Box& b, ChangeClass k, float zmin = -1) {
  size_t n = 0, m = 0;
  for (size_t i = 0; i < c.size(); ++i)
    if (c.instance[i] == uint32_t(b.id + 1) && c.points[i].z() > zmin) ++n, m += cls[i] == uint8_t(k);
  return n ? double(m) / n : -1.0;
}

TEST(ImageChangeTest, RemovedAddedKeptAndUnseenBoxes) {
  const Scene& s = GetScene();
  const ObservedRegion seen = Rays(s.session_map, s.origins);
  const ObservedRegion prior_seen = ObservedRegion::FromFootprint(Footprint2D(s.prior_map.points, 2.0f, 1));
  auto r = DetectImageChanges(s.prior_map, s.session_map, seen, prior_seen);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  // Points above the ground band (the margin keeps points near the session's ground).
  EXPECT_GE(Share(s.prior_map, r->prior_class, s.removed, ChangeClass::kObsolete, 0.5f), 0.9);
  EXPECT_GE(Share(s.session_map, r->session_class, s.added, ChangeClass::kEmerging, 0.5f), 0.9);
  EXPECT_EQ(Share(s.prior_map, r->prior_class, s.kept, ChangeClass::kObsolete), 0.0);
  EXPECT_EQ(Share(s.prior_map, r->prior_class, s.hidden, ChangeClass::kPreviouslyExplored), 1.0);
  EXPECT_GT(r->change_area_ratio, 0.0);
  EXPECT_LT(r->change_area_ratio, 0.05);
  EXPECT_GT(r->removed_pixels, 20u);
  EXPECT_GT(r->added_pixels, 20u);

  auto u = UpdateMapFromImage(s.prior_map, s.session_map, *r);
  ASSERT_TRUE(u.ok());
  size_t removed_upper = 0, hidden = 0, hidden_prior = 0;
  for (const auto& p : u->lifelong_map.points) {
    removed_upper += testworld::InBox(p, s.removed) && p.z() > 0.6f;
    hidden += testworld::InBox(p, s.hidden);
  }
  for (const auto& p : s.prior_map.points) hidden_prior += testworld::InBox(p, s.hidden);
  EXPECT_EQ(removed_upper, 0u);
  EXPECT_EQ(hidden, hidden_prior) << "unobserved prior points are all kept";
  EXPECT_GT(u->delta_point_counts[size_t(ChangeClass::kObsolete)], 300u);
  EXPECT_GT(u->lifelong_point_counts[size_t(ChangeClass::kEmerging)], 200u);
}

TEST(ImageChangeTest, SameWorldGivesAlmostNoChange) {
  const Scene& s = GetScene();
  const ObservedRegion seen = Rays(s.same_session_map, s.origins);
  const ObservedRegion prior_seen = ObservedRegion::FromFootprint(Footprint2D(s.prior_map.points, 2.0f, 1));
  auto r = DetectImageChanges(s.prior_map, s.same_session_map, seen, prior_seen);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_LT(r->change_area_ratio, 0.003) << r->removed_pixels << " removed, " << r->added_pixels << " added";
}

TEST(ImageChangeTest, LearnedDetectorLoadingErrors) {
  testing::TempDir dir;
  Status missing = CheckChangeModel(dir.File("nope.onnx"));
  EXPECT_EQ(missing.code(), StatusCode::kNotFound);
  EXPECT_NE(missing.message().find("nope.onnx"), std::string::npos);
  {
    std::ofstream f(dir.File("garbage.onnx"), std::ios::binary);
    f << "this is not a protobuf\x01\x02\x03";
  }
  Status garbage = CheckChangeModel(dir.File("garbage.onnx"));
  EXPECT_EQ(garbage.code(), StatusCode::kInvalidArgument) << garbage.ToString();
  EXPECT_NE(garbage.message().find("garbage.onnx"), std::string::npos);
  const Scene& s = GetScene();
  ImageChangeParams p;
  p.kind = ImageDetectorKind::kLearned;
  auto r = DetectImageChanges(s.prior_map, s.session_map, ObservedRegion::Everywhere(), ObservedRegion::Everywhere(), p);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("onnx_model_path"), std::string::npos);
  p.onnx_model_path = dir.File("garbage.onnx");
  r = DetectImageChanges(s.prior_map, s.session_map, ObservedRegion::Everywhere(), ObservedRegion::Everywhere(), p);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace mapkeep::change
