#include "core/place/learned_encoder.h"

#include <fstream>

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "tests/common/test_support.h"
#include "tests/place/synthetic_scene.h"

namespace mapkeep::place {
namespace {

TEST(OnnxPlaceEncoder, LoadsContractModelAndEncodes) {
  auto enc = OnnxPlaceEncoder::Load(testing::DataPath("models/tiny_place_encoder.onnx"), 64, 8);
  ASSERT_TRUE(enc.ok()) << enc.status().ToString();
  EXPECT_EQ((*enc)->feature_size(), 32);
  const PointCloud site = testing::SyntheticSite(100.0, 9);
  const BevImage a = ProjectPoints(site.points, MakeTransform(50, 50, 1.8, 0.0), {});
  const BevImage b = ProjectPoints(site.points, MakeTransform(20, 80, 1.8, 0.0), {});
  auto fa = (*enc)->Encode(a);
  auto fa2 = (*enc)->Encode(a);
  auto fb = (*enc)->Encode(b);
  ASSERT_TRUE(fa.ok() && fb.ok() && fa2.ok());
  double norm = 0;
  for (float v : *fa) norm += v * v;
  EXPECT_NEAR(norm, 1.0, 1e-4);
  EXPECT_NEAR(FeatureDistance(*fa, *fa2), 0.0f, 1e-5f);
  EXPECT_GT(FeatureDistance(*fa, *fb), 1e-3f);
  // Wrong image size is refused with a message.
  BevImage small;
  small.size = 32;
  small.pixels.assign(32 * 32, 0.f);
  auto bad = (*enc)->Encode(small);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("expects 64"), std::string::npos);
}

TEST(OnnxPlaceEncoder, ClearErrorsForMissingOrGarbageFiles) {
  auto missing = OnnxPlaceEncoder::Load("/nonexistent/model.onnx");
  ASSERT_FALSE(missing.ok());
  EXPECT_NE(missing.status().message().find("/nonexistent/model.onnx"), std::string::npos);
  testing::TempDir dir;
  {
    std::ofstream f(dir.File("garbage.onnx"), std::ios::binary);
    f << "this is not a protobuf \x01\x02\x03";
  }
  auto garbage = OnnxPlaceEncoder::Load(dir.File("garbage.onnx"));
  ASSERT_FALSE(garbage.ok());
  EXPECT_NE(garbage.status().message().find("garbage.onnx"), std::string::npos);
  // A valid model with the wrong input contract (the change detector expects 6 channels).
  auto wrong = OnnxPlaceEncoder::Load(testing::DataPath("models/tiny_change_detector.onnx"));
  EXPECT_FALSE(wrong.ok());
}

}  // namespace
}  // namespace mapkeep::place
