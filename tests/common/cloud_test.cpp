#include "core/common/cloud.h"

#include <cmath>
#include <limits>

#include <gtest/gtest.h>

namespace mapkeep {
namespace {

PointCloud MakeCloud(size_t n, bool with_label) {
  PointCloud c(n);
  for (size_t i = 0; i < n; ++i) c.points[i] = Eigen::Vector3f(float(i), float(2 * i), float(3 * i));
  if (with_label) {
    c.label.resize(n);
    for (size_t i = 0; i < n; ++i) c.label[i] = static_cast<uint16_t>(10 + i);
  }
  return c;
}

TEST(PointCloud, FieldsReflectPresentArrays) {
  PointCloud c = MakeCloud(3, true);
  EXPECT_EQ(c.fields(), static_cast<FieldMask>(Field::kLabel));
  c.AddFields(Field::kConfidence | Field::kChange);
  EXPECT_TRUE(c.has(Field::kConfidence));
  EXPECT_FLOAT_EQ(c.confidence[2], 1.0f);  // confidence defaults to 1
  EXPECT_EQ(c.change[1], 0);
  c.RemoveFields(static_cast<FieldMask>(Field::kLabel));
  EXPECT_FALSE(c.has_label());
  EXPECT_EQ(c.Validate(), "");
}

TEST(PointCloud, AppendMergesFieldSets) {
  PointCloud a = MakeCloud(2, false);
  PointCloud b = MakeCloud(3, true);
  a.Append(b);
  ASSERT_EQ(a.size(), 5u);
  ASSERT_EQ(a.label.size(), 5u);
  EXPECT_EQ(a.label[0], 0);   // a had no labels: default
  EXPECT_EQ(a.label[2], 10);  // first of b
  EXPECT_EQ(a.Validate(), "");
  PointCloud empty;
  empty.Append(b);
  EXPECT_EQ(empty.label, b.label);
}

TEST(PointCloud, SelectAndFilterKeepFields) {
  PointCloud c = MakeCloud(5, true);
  std::vector<uint32_t> idx = {4, 1};
  PointCloud s = c.Select(std::span<const uint32_t>(idx));
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s.points[0], c.points[4]);
  EXPECT_EQ(s.label[1], c.label[1]);
  std::vector<uint8_t> keep = {0, 1, 0, 1, 1};
  PointCloud f = c.Filter(keep);
  ASSERT_EQ(f.size(), 3u);
  EXPECT_EQ(f.label[0], 11);
}

TEST(PointCloud, ValidateReportsMismatch) {
  PointCloud c = MakeCloud(4, true);
  c.label.pop_back();
  EXPECT_NE(c.Validate().find("label has 3 entries, points 4"), std::string::npos);
}

TEST(PointCloud, RemoveNonFiniteCountsAndDrops) {
  PointCloud c = MakeCloud(5, true);
  c.points[1].x() = std::numeric_limits<float>::quiet_NaN();
  c.points[3].z() = std::numeric_limits<float>::infinity();
  EXPECT_EQ(c.RemoveNonFinite(), 2u);
  ASSERT_EQ(c.size(), 3u);
  EXPECT_EQ(c.label[1], 12);
}

TEST(PointCloud, TransformKeepsPrecisionFarFromOrigin) {
  PointCloud c(1);
  c.points[0] = Eigen::Vector3f(1.0f, 0.0f, 0.0f);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(10.0, 20.0, 30.0);
  TransformInPlace(c, T);
  EXPECT_NEAR(c.points[0].x(), 10.0f, 1e-5);
  EXPECT_NEAR(c.points[0].y(), 21.0f, 1e-5);
  EXPECT_NEAR(c.points[0].z(), 30.0f, 1e-5);
}

}  // namespace
}  // namespace mapkeep
