// LAS: files written byte-exact from the ASPRS LAS 1.2 / 1.4 (R15) layouts and read back.

#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <string>

#include "core/common/semantic.h"
#include "core/io/cloud_io.h"
#include "tests/common/test_support.h"
#include "tests/io/las_builder.h"

namespace mapkeep::io {
namespace {

using mapkeep::testing::TempDir;

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

struct LasPoint {
  double x, y, z;
  uint16_t intensity;
  uint8_t asprs_class;
  double gps_time;
};

using namespace mapkeep::testing::las;

TEST(Las, Las12Format1GeoreferencedWithFlags) {
  TempDir dir;
  const double scale[3] = {0.001, 0.001, 0.01};
  const double offset[3] = {500000.0, 4500000.0, 0.0};
  const LasPoint pts[] = {{500123.456, 4500456.789, 12.34, 100, 2, 1000.5},
                          {500130.001, 4500460.002, 15.00, 2000, 6, 1000.75},
                          {500125.500, 4500458.250, 13.10, 65535, 5, 1001.0},
                          {500124.000, 4500457.000, 12.00, 7, 7, 1001.25}};
  const double mn[3] = {500123.456, 4500456.789, 12.0}, mx[3] = {500130.001, 4500460.002, 15.0};
  std::string f = LasHeader(2, 1, 28, 4, 0, 0, scale, offset, mn, mx);
  for (const auto& p : pts) {
    Put<int32_t>(&f, Quantize(p.x, scale[0], offset[0]));
    Put<int32_t>(&f, Quantize(p.y, scale[1], offset[1]));
    Put<int32_t>(&f, Quantize(p.z, scale[2], offset[2]));
    Put<uint16_t>(&f, p.intensity);
    f.push_back(0x09);                                          // return 1 of 1
    f.push_back(static_cast<char>(p.asprs_class | 0x80));       // withheld flag in bit 7
    f.push_back(static_cast<char>(-5));                         // scan angle rank
    f.push_back(0);                                             // user data
    Put<uint16_t>(&f, 17);                                      // point source id
    Put<double>(&f, p.gps_time);
  }
  WriteBytes(dir.File("a.las"), f);
  ReadReport rep;
  Eigen::Vector3d origin;
  auto r = ReadLas(dir.File("a.las"), &rep, &origin);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 4u);
  EXPECT_EQ(origin, Eigen::Vector3d(500123.0, 4500456.0, 12.0));
  for (size_t i = 0; i < 4; ++i) {
    const Eigen::Vector3d back = r->points[i].cast<double>() + origin;
    EXPECT_NEAR(back.x(), pts[i].x, 1e-3) << i;
    EXPECT_NEAR(back.y(), pts[i].y, 1e-3) << i;
    EXPECT_NEAR(back.z(), pts[i].z, 1e-2) << i;
    EXPECT_EQ(r->intensity[i], static_cast<float>(pts[i].intensity));
    EXPECT_DOUBLE_EQ(r->timestamp[i], pts[i].gps_time);
  }
  EXPECT_EQ(r->label, (std::vector<uint16_t>{semantic::kTerrain, semantic::kBuilding,
                                             semantic::kVegetation, semantic::kOutlier}));
  // ReadCloud dispatches .las too.
  auto r2 = ReadCloud(dir.File("a.las"));
  ASSERT_TRUE(r2.ok());
  EXPECT_EQ(r2->points, r->points);
}

TEST(Las, Las14Format6WithVlrAndExtraBytes) {
  TempDir dir;
  const double scale[3] = {0.01, 0.01, 0.01};
  const double offset[3] = {-10.0, 20.0, 0.0};
  const LasPoint pts[] = {{1.5, 2.25, -0.5, 10, 11, 5.0}, {-3.0, 4.0, 0.75, 20, 45, 6.0},
                          {0.0, 0.0, 0.0, 30, 3, 7.0}};
  const double mn[3] = {-3, 0, -0.5}, mx[3] = {1.5, 4, 0.75};
  // One VLR (54-byte header + 10-byte payload) between header and points.
  std::string vlr;
  Put<uint16_t>(&vlr, 0);
  PutChars(&vlr, "LASF_Projection", 16);
  Put<uint16_t>(&vlr, 2112);
  Put<uint16_t>(&vlr, 10);
  PutChars(&vlr, "OGC WKT", 32);
  vlr += std::string(10, 'w');
  const uint16_t record_length = 30 + 4;  // 4 extra bytes per point
  std::string f = LasHeader(4, 6, record_length, 3, 1, static_cast<uint32_t>(vlr.size()), scale,
                            offset, mn, mx);
  f += vlr;
  for (const auto& p : pts) {
    Put<int32_t>(&f, Quantize(p.x, scale[0], offset[0]));
    Put<int32_t>(&f, Quantize(p.y, scale[1], offset[1]));
    Put<int32_t>(&f, Quantize(p.z, scale[2], offset[2]));
    Put<uint16_t>(&f, p.intensity);
    f.push_back(0x11);  // return 1 of 1 (4 bits each)
    f.push_back(0x00);  // classification flags, scanner channel, direction, edge
    f.push_back(static_cast<char>(p.asprs_class));  // full byte class (45 > 31 is legal here)
    f.push_back(0);                                 // user data
    Put<int16_t>(&f, 1500);                         // scan angle (0.006 deg units)
    Put<uint16_t>(&f, 3);                           // point source id
    Put<double>(&f, p.gps_time);
    Put<uint32_t>(&f, 0xABCDEF01);                  // extra bytes
  }
  WriteBytes(dir.File("b.las"), f);
  ReadReport rep;
  Eigen::Vector3d origin(9, 9, 9);
  auto r = ReadLas(dir.File("b.las"), &rep, &origin);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 3u);
  EXPECT_EQ(origin, Eigen::Vector3d::Zero());  // near zero: no local origin
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_NEAR(r->points[i].x(), pts[i].x, 1e-5);
    EXPECT_NEAR(r->points[i].y(), pts[i].y, 1e-5);
    EXPECT_NEAR(r->points[i].z(), pts[i].z, 1e-5);
    EXPECT_DOUBLE_EQ(r->timestamp[i], pts[i].gps_time);
  }
  EXPECT_EQ(r->label, (std::vector<uint16_t>{semantic::kRoad, semantic::kUnlabeled,
                                             semantic::kVegetation}));
  EXPECT_EQ(rep.skipped_fields, std::vector<std::string>{"extra_bytes"});
  EXPECT_EQ(rep.crs_wkt, std::string(10, 'w'));  // the OGC WKT VLR's payload
}

TEST(Las, EveryPointFormatReadsCoordinatesAndClass) {
  const size_t kLen[11] = {20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67};
  const double scale[3] = {0.5, 0.5, 0.5}, offset[3] = {0, 0, 0}, mn[3] = {0, 0, 0},
               mx[3] = {10, 10, 10};
  for (uint8_t fmt = 0; fmt <= 10; ++fmt) {
    std::string f = LasHeader(fmt >= 6 ? 4 : 3, fmt, static_cast<uint16_t>(kLen[fmt]), 1, 0, 0,
                              scale, offset, mn, mx);
    if (fmt < 6) {  // 1.3 header is 235 bytes: append its waveform pointer and fix the size
      f.resize(227);
      f[94] = static_cast<char>(235);
      f[96] = static_cast<char>(235);
      Put<uint64_t>(&f, 0);
    }
    std::string rec(kLen[fmt], '\0');
    const int32_t xyz[3] = {2, 4, 6};
    std::memcpy(rec.data(), xyz, 12);
    rec[fmt >= 6 ? 16 : 15] = 6;  // building
    f += rec;
    auto r = ParseLas(reinterpret_cast<const uint8_t*>(f.data()), f.size(), "fmt" + std::to_string(fmt));
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ASSERT_EQ(r->size(), 1u);
    EXPECT_EQ(r->points[0], Eigen::Vector3f(1, 2, 3)) << int(fmt);
    EXPECT_EQ(r->label[0], semantic::kBuilding) << int(fmt);
    EXPECT_EQ(r->has_timestamp(), fmt == 1 || fmt >= 3) << int(fmt);
  }
}

TEST(Las, MalformedAndLaz) {
  TempDir dir;
  const double scale[3] = {0.01, 0.01, 0.01}, offset[3] = {0, 0, 0}, mn[3] = {0, 0, 0},
               mx[3] = {1, 1, 1};
  std::string f = LasHeader(2, 1, 28, 10, 0, 0, scale, offset, mn, mx) + std::string(28 * 9, '\0');
  auto parse = [](const std::string& b, const std::string& name) {
    return ParseLas(reinterpret_cast<const uint8_t*>(b.data()), b.size(), name);
  };
  auto r = parse(f, "t.las");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("t.las: truncated: header says 10 points"), std::string::npos)
      << r.status().message();
  std::string short_rec = LasHeader(2, 1, 20, 1, 0, 0, scale, offset, mn, mx) + std::string(20, '\0');
  r = parse(short_rec, "s.las");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("record length 20 is below the 28"), std::string::npos);
  std::string laz = LasHeader(2, 1 | 0x80, 28, 0, 0, 0, scale, offset, mn, mx);
  r = parse(laz, "c.las");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kUnsupported);
  EXPECT_NE(r.status().message().find("LAZ"), std::string::npos);
  r = parse("LASF", "tiny.las");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("tiny.las: truncated"), std::string::npos);
  r = parse(std::string(300, 'x'), "x.las");
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("no LASF"), std::string::npos);
  WriteBytes(dir.File("m.laz"), laz);
  auto z = ReadCloud(dir.File("m.laz"));
  ASSERT_FALSE(z.ok());
  EXPECT_EQ(z.status().code(), StatusCode::kUnsupported);
  EXPECT_NE(z.status().message().find("pdal translate"), std::string::npos);
  EXPECT_NE(z.status().message().find("m.laz"), std::string::npos);
}

}  // namespace
}  // namespace mapkeep::io
