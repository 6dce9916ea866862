#include "core/place/descriptor.h"

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "tests/place/synthetic_scene.h"

namespace mapkeep::place {
namespace {

TEST(PlaceDescriptor, InvariantToHeadingAndYawRecovered) {
  const PointCloud site = testing::SyntheticSite(120.0, 11);
  DomParams dp;
  for (double yaw_deg : {22.5, 90.0, 157.5, 200.0, 337.5}) {
    const Eigen::Isometry3d T0 = MakeTransform(60, 60, 1.8, 0.0);
    const Eigen::Isometry3d T1 = MakeTransform(60, 60, 1.8, yaw_deg * M_PI / 180.0);
    const PlaceDescriptor d0 = ComputeDescriptor(ProjectPoints(site.points, T0, dp));
    const PlaceDescriptor d1 = ComputeDescriptor(ProjectPoints(site.points, T1, dp));
    const PlaceDescriptor other =
        ComputeDescriptor(ProjectPoints(site.points, MakeTransform(25, 90, 1.8, 0.0), dp));
    const float same = DescriptorDistance(d1, d0), diff = DescriptorDistance(d1, other);
    EXPECT_LT(same, 0.5f * diff) << "yaw " << yaw_deg << " same " << same << " diff " << diff;
    double psi = RelativeYaw(d1, d0) * 180.0 / M_PI;
    double err = std::remainder(psi - yaw_deg, 360.0);
    EXPECT_LT(std::abs(err), 4.0) << "yaw " << yaw_deg << " estimated " << psi;
  }
}

TEST(PlaceDescriptor, BytesRoundTripAndRejectTruncation) {
  const PointCloud site = testing::SyntheticSite(80.0, 5);
  const PlaceDescriptor d = ComputeDescriptor(ProjectPoints(site.points, MakeTransform(40, 40, 1.8, 0), {}));
  EXPECT_LE(d.CompactBytes(), 1024u);  // the paper's 1 KB per place
  std::vector<uint8_t> bytes;
  AppendDescriptorBytes(d, bytes);
  size_t off = 0;
  PlaceDescriptor back;
  ASSERT_TRUE(ParseDescriptorBytes(bytes.data(), bytes.size(), off, back));
  EXPECT_EQ(off, bytes.size());
  EXPECT_EQ(back.spectrum, d.spectrum);
  EXPECT_EQ(back.polar, d.polar);
  for (size_t cut : {size_t{0}, size_t{3}, size_t{10}, bytes.size() - 1}) {
    size_t o = 0;
    PlaceDescriptor x;
    EXPECT_FALSE(ParseDescriptorBytes(bytes.data(), cut, o, x)) << cut;
  }
  bytes[0] ^= 0xFF;
  off = 0;
  EXPECT_FALSE(ParseDescriptorBytes(bytes.data(), bytes.size(), off, back));
}

}  // namespace
}  // namespace mapkeep::place
