#include "storage/blob_format.h"

#include <gtest/gtest.h>

#include <random>

#include "storage/hash.h"

namespace mapkeep::storage {
namespace {

PointCloud MakeCloud(size_t n, uint32_t seed, double ox, double oy) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.f, 25.f);
  PointCloud c(n);
  c.AddFields(Field::kIntensity | Field::kLabel | Field::kChange | Field::kTimestamp);
  for (size_t i = 0; i < n; ++i) {
    c.points[i] = Eigen::Vector3f(static_cast<float>(ox) + u(rng), static_cast<float>(oy) + u(rng),
                                  u(rng) - 5.f);
    c.intensity[i] = u(rng);
    c.label[i] = static_cast<uint16_t>(rng() % 260);
    c.change[i] = static_cast<uint8_t>(rng() % kNumChangeClasses);
    c.timestamp[i] = 1.0e9 + i * 1e-3;
  }
  return c;
}

TEST(Hash64, MatchesXxh64ReferenceVectors) {
  EXPECT_EQ(Hash64("", 0), 0xEF46DB3751D8E999ULL);
  EXPECT_EQ(Hash64("a", 1), 0xD24EC4F1A98C6E5BULL);
  EXPECT_EQ(Hash64("abc", 3), 0x44BC2CF5AD770999ULL);
  const std::string s = "Nobody inspects the spammish repetition";
  EXPECT_EQ(Hash64(s.data(), s.size()), 0xFBCEA83C8A378BF1ULL);
  uint64_t h = 0;
  EXPECT_TRUE(HexToHash(HashToHex(0x0123456789abcdefULL), &h));
  EXPECT_EQ(h, 0x0123456789abcdefULL);
  EXPECT_FALSE(HexToHash("xyz", &h));
}

TEST(BlobFormat, PointRoundTripIsBitIdenticalFarFromOrigin) {
  // 3 km from the frame origin; tile origin at a multiple of the tile size.
  const double ox = 3000.0, oy = -2750.0;
  PointCloud c = MakeCloud(5000, 1, ox, oy);
  for (BlobCodec codec : {BlobCodec::kZstd, BlobCodec::kNone}) {
    EncodeOptions opt;
    opt.codec = codec;
    auto enc = EncodePointBlob(c, {ox, oy, 0.0}, opt);
    ASSERT_TRUE(enc.ok()) << enc.status().ToString();
    auto h = ParseBlobHeader(enc->data(), enc->size());
    ASSERT_TRUE(h.ok()) << h.status().ToString();
    EXPECT_EQ(h->point_count, 5000u);
    EXPECT_EQ(h->field_mask, c.fields());
    auto dec = DecodePointBlob(enc->data(), enc->size());
    ASSERT_TRUE(dec.ok()) << dec.status().ToString();
    ASSERT_EQ(dec->size(), c.size());
    EXPECT_EQ(0, std::memcmp(dec->points.data(), c.points.data(), c.size() * 12));
    EXPECT_EQ(dec->label, c.label);
    EXPECT_EQ(dec->change, c.change);
    EXPECT_EQ(dec->timestamp, c.timestamp);
    EXPECT_EQ(dec->intensity, c.intensity);
    EXPECT_TRUE(dec->first_seen.empty());
  }
}

TEST(BlobFormat, EmptyCloudAndBytes) {
  auto enc = EncodePointBlob(PointCloud(), {0, 0, 0});
  ASSERT_TRUE(enc.ok());
  auto dec = DecodePointBlob(enc->data(), enc->size());
  ASSERT_TRUE(dec.ok()) << dec.status().ToString();
  EXPECT_TRUE(dec->empty());
  std::vector<uint8_t> bytes = {1, 2, 3, 4, 5};
  auto eb = EncodeBytesBlob(bytes);
  ASSERT_TRUE(eb.ok());
  auto db = DecodeBytesBlob(eb->data(), eb->size());
  ASSERT_TRUE(db.ok());
  EXPECT_EQ(*db, bytes);
  EXPECT_FALSE(DecodePointBlob(eb->data(), eb->size()).ok());
}

TEST(BlobFormat, EveryFlippedByteIsDetected) {
  PointCloud c = MakeCloud(300, 2, 0, 0);
  auto enc = EncodePointBlob(c, {0, 0, 0});
  ASSERT_TRUE(enc.ok());
  for (size_t i = 0; i < enc->size(); ++i) {
    std::vector<uint8_t> bad = *enc;
    bad[i] ^= 0x10;
    auto dec = DecodePointBlob(bad.data(), bad.size());
    ASSERT_FALSE(dec.ok()) << "flip at byte " << i << " went unnoticed";
    EXPECT_FALSE(VerifyBlob(bad.data(), bad.size()).ok());
  }
}

TEST(BlobFormat, EveryTruncationIsDetectedWithAMessage) {
  PointCloud c = MakeCloud(200, 3, 0, 0);
  auto enc = EncodePointBlob(c, {0, 0, 0});
  ASSERT_TRUE(enc.ok());
  for (size_t n = 0; n < enc->size(); ++n) {
    auto dec = DecodePointBlob(enc->data(), n);
    ASSERT_FALSE(dec.ok()) << "truncation to " << n;
    EXPECT_NE(dec.status().message().find("trunc"), std::string::npos) << dec.status().message();
  }
}

TEST(BlobFormat, HostileHeadersNeverAllocateOrCrash) {
  // A valid header checksum over absurd sizes must still be rejected by the size checks.
  std::mt19937_64 rng(7);
  PointCloud c = MakeCloud(50, 4, 0, 0);
  auto enc = EncodePointBlob(c, {0, 0, 0});
  ASSERT_TRUE(enc.ok());
  for (int trial = 0; trial < 2000; ++trial) {
    std::vector<uint8_t> bad = *enc;
    const size_t field = 8 + (rng() % 8) * 8;  // somewhere in bytes 8..71
    const uint64_t v = rng();
    std::memcpy(bad.data() + std::min<size_t>(field, 64), &v, 8);
    const uint64_t hh = Hash64(bad.data(), 72);
    std::memcpy(bad.data() + 72, &hh, 8);
    DecodeLimits lim;
    lim.max_uncompressed_bytes = 1 << 20;
    auto dec = DecodePointBlob(bad.data(), bad.size(), lim);
    if (dec.ok()) {
      EXPECT_EQ(dec->size(), c.size());  // only benign rewrites may decode
    }
  }
  // Pure garbage.
  for (int trial = 0; trial < 500; ++trial) {
    std::vector<uint8_t> g(rng() % 400);
    for (auto& b : g) b = static_cast<uint8_t>(rng());
    if (g.size() >= 4) std::memcpy(g.data(), kBlobMagic, 4);
    EXPECT_FALSE(DecodePointBlob(g.data(), g.size()).ok());
  }
}

TEST(BlobFormat, InconsistentCloudIsRejected) {
  PointCloud c = MakeCloud(10, 5, 0, 0);
  c.label.pop_back();
  auto enc = EncodePointBlob(c, {0, 0, 0});
  ASSERT_FALSE(enc.ok());
  EXPECT_NE(enc.status().message().find("label"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::storage
