#include "core/common/transform.h"

#include <gtest/gtest.h>

namespace mapkeep {
namespace {

TEST(Transform, RowMajorRoundTrip) {
  const Isometry3d T = MakeTransform(1.5, -2.0, 0.25, 0.7, 0.05, -0.02);
  const auto m = ToRowMajor16(T);
  auto back = FromRowMajor16(m.data(), "test");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_LT(TranslationError(T, *back), 1e-12);
  EXPECT_LT(RotationErrorDeg(T, *back), 1e-6);
  const auto m12 = ToRowMajor12(T);
  auto back12 = FromRowMajor12(m12.data(), "test");
  ASSERT_TRUE(back12.ok());
  EXPECT_NEAR(YawOf(*back12), 0.7, 1e-9);
}

TEST(Transform, RejectsNonRigid) {
  double scaled[12] = {2, 0, 0, 1, 0, 1, 0, 2, 0, 0, 1, 3};
  auto r = FromRowMajor12(scaled, "poses.txt line 3");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("poses.txt line 3"), std::string::npos);
  EXPECT_NE(r.status().message().find("not rigid"), std::string::npos);
  double reflect[12] = {-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  EXPECT_FALSE(FromRowMajor12(reflect, "x").ok());
  double nan[12] = {1, 0, 0, NAN, 0, 1, 0, 0, 0, 0, 1, 0};
  EXPECT_FALSE(FromRowMajor12(nan, "x").ok());
  double bad_last_row[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1};
  EXPECT_FALSE(FromRowMajor16(bad_last_row, "x").ok());
}

TEST(Transform, RotationErrorOfKnownAngle) {
  const Isometry3d a = MakeTransform(0, 0, 0, 0.0);
  const Isometry3d b = MakeTransform(3, 4, 0, 10.0 * M_PI / 180.0);
  EXPECT_NEAR(RotationErrorDeg(a, b), 10.0, 1e-9);
  EXPECT_NEAR(TranslationError(a, b), 5.0, 1e-12);
}

}  // namespace
}  // namespace mapkeep
