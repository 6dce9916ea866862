#include <gtest/gtest.h>

#include <random>

#include "core/align/projection.h"

namespace mapkeep::align {
namespace {

PointCloud RandomCloud(size_t n, uint32_t seed, bool with_intensity) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> ux(-20.f, 30.f), uy(-5.f, 15.f), uz(-1.f, 6.f), ui(0, 1);
  PointCloud c(n);
  for (auto& p : c.points) p = {ux(rng), uy(rng), uz(rng)};
  if (with_intensity) {
    c.intensity.resize(n);
    for (auto& v : c.intensity) v = ui(rng);
  }
  return c;
}

// Every point lies in the cell of its pixel, is listed in that pixel, and pixel -> cell ->
// pixel round-trips (both views).
TEST(Projection, PixelCellRoundTrip) {
  const PointCloud cloud = RandomCloud(20000, 3, true);
  for (ProjectionView view : {ProjectionView::kBev, ProjectionView::kFront}) {
    ProjectionParams pp;
    pp.view = view;
    pp.resolution_m = 0.37;
    auto proj = Project(cloud, pp);
    ASSERT_TRUE(proj.ok()) << proj.status().ToString();
    const ProjectionGrid& g = proj->grid;
    EXPECT_EQ(proj->points_projected, cloud.size());  // the box is the cloud's bounds
    std::vector<int> seen(cloud.size(), 0);
    size_t listed = 0;
    for (int r = 0; r < g.height_px; ++r)
      for (int c = 0; c < g.width_px; ++c) {
        const Eigen::AlignedBox3d cell = g.CellBounds(c, r);
        int c2 = -1, r2 = -1;
        ASSERT_TRUE(g.ToPixel(Eigen::Vector3d(cell.center()), &c2, &r2));
        EXPECT_EQ(c2, c);
        EXPECT_EQ(r2, r);
        for (uint32_t i : proj->PointsInPixel(c, r)) {
          const Eigen::Vector3d p = cloud.points[i].cast<double>();
          EXPECT_TRUE(cell.exteriorDistance(p) < 1e-4) << "point " << i << " outside its cell";
          ++seen[i];
          ++listed;
        }
        EXPECT_EQ(proj->count.at<int32_t>(r, c), static_cast<int>(proj->PointsInPixel(c, r).size()));
      }
    EXPECT_EQ(listed, cloud.size());
    for (size_t i = 0; i < cloud.size(); ++i) ASSERT_EQ(seen[i], 1) << "point " << i;
    // Continuous image coordinates invert too.
    const Eigen::Vector2d uv(3.21, 7.65);
    EXPECT_LT((g.FromImage(g.ToImage(uv)) - uv).norm(), 1e-9);
  }
}

// BEV: up is +y (row 0 is the largest y), columns grow with x; the HSV channels follow the
// documented encoding.
TEST(Projection, BevOrientationAndEncoding) {
  PointCloud c;
  c.points = {{0.05f, 0.05f, 0.0f}, {0.95f, 0.05f, 2.0f}, {0.05f, 0.95f, 1.0f}, {0.05f, 0.96f, 0.5f}};
  ProjectionParams pp;
  pp.resolution_m = 0.5;
  auto proj = Project(c, pp);
  ASSERT_TRUE(proj.ok()) << proj.status().ToString();
  ASSERT_EQ(proj->grid.width_px, 2);
  ASSERT_EQ(proj->grid.height_px, 2);
  int col, row;
  ASSERT_TRUE(proj->grid.ToPixel(c.points[0], &col, &row));
  EXPECT_EQ(col, 0);
  EXPECT_EQ(row, 1);  // smallest y: bottom row
  ASSERT_TRUE(proj->grid.ToPixel(c.points[2], &col, &row));
  EXPECT_EQ(row, 0);
  // Top-left pixel holds 2 points, max z 1.0 over the box's z range [0, 2] -> h = 0.5.
  EXPECT_EQ(proj->count.at<int32_t>(0, 0), 2);
  EXPECT_NEAR(proj->height.at<float>(0, 0), 0.5f, 1e-6);
  EXPECT_EQ(proj->hsv.at<cv::Vec3b>(0, 0)[0], 60);   // hue = 120 * h
  EXPECT_EQ(proj->hsv.at<cv::Vec3b>(0, 0)[1], 255);  // densest pixel
  EXPECT_EQ(proj->hsv.at<cv::Vec3b>(1, 1)[0], 120);  // max height
  EXPECT_EQ(proj->hsv.at<cv::Vec3b>(0, 1)[2], 0);    // empty pixel is black
  EXPECT_NEAR(proj->max_w.at<float>(1, 1), 2.0f, 1e-6);
}

TEST(Projection, RejectsBadInput) {
  PointCloud c = RandomCloud(100, 1, false);
  ProjectionParams pp;
  pp.resolution_m = 0.0;
  auto a = Project(c, pp);
  ASSERT_FALSE(a.ok());
  EXPECT_NE(a.status().message().find("resolution"), std::string::npos);
  pp.resolution_m = 0.001;
  pp.max_pixels = 1000;
  auto b = Project(c, pp);
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(b.status().code(), StatusCode::kResourceExhausted);
  auto e = Project(PointCloud{}, ProjectionParams{});
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.status().message().find("empty"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::align
