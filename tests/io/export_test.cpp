// Map exports for other tools: Autoware's divided PCD map (metadata read back, every tile's
// bounds and points checked against the source map) and LAS 1.4 format 6 (read back by our
// own LAS reader with classification and the WKT intact).

#pragma GCC diagnostic ignored "-Wrestrict"  // GCC 12 false positive (PR 105329)
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

#include "core/common/semantic.h"
#include "core/io/autoware.h"
#include "core/io/cloud_io.h"
#include "tests/common/test_support.h"

namespace mapkeep::io {
namespace {

using testing::TempDir;

PointCloud RandomMap(size_t n, uint32_t seed, double x0, double x1, double y0, double y1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(x0, x1), uy(y0, y1), uz(-2, 10), ui(0, 1000);
  PointCloud c;
  for (size_t i = 0; i < n; ++i) {
    c.points.emplace_back(static_cast<float>(ux(rng)), static_cast<float>(uy(rng)),
                          static_cast<float>(uz(rng)));
    c.intensity.push_back(static_cast<float>(std::floor(ui(rng))));
  }
  return c;
}

TEST(AutowareExport, TilesAndMetadataReadBack) {
  TempDir dir;
  // Straddles zero in both axes (negative tile corners) and tile edges exactly.
  PointCloud map = RandomMap(5000, 7, -35.0, 47.0, -12.0, 29.0);
  map.points.emplace_back(20.0f, -20.0f, 1.0f);  // on a corner: belongs to the tile starting there
  map.intensity.push_back(5.0f);
  map.label.assign(map.size(), semantic::kBuilding);  // extra fields are not exported
  auto ex = WriteAutowareMap(dir.File("aw"), map, 20);
  ASSERT_TRUE(ex.ok()) << ex.status().ToString();
  EXPECT_EQ(ex->points, map.size());
  auto meta = ReadAutowareMetadata(dir.File("aw/pointcloud_map_metadata.yaml"));
  ASSERT_TRUE(meta.ok()) << meta.status().ToString();
  EXPECT_EQ(meta->x_resolution, 20.0);
  EXPECT_EQ(meta->y_resolution, 20.0);
  ASSERT_EQ(meta->tiles.size(), ex->tiles.size());
  // x in [-35, 47) -> tiles -40..40 (5), y in [-20, 29) -> -20..20 (3).
  EXPECT_EQ(meta->tiles.size(), 15u);
  size_t total = 0;
  std::set<std::string> seen;
  std::string first_fields;
  for (const auto& t : meta->tiles) {
    EXPECT_EQ(t.x_min % 20, 0) << t.file;
    EXPECT_EQ(t.y_min % 20, 0) << t.file;
    EXPECT_TRUE(seen.insert(t.file).second) << "duplicate " << t.file;
    ReadReport rep;
    auto tile = ReadPcd(dir.File("aw/" + t.file), &rep);
    ASSERT_TRUE(tile.ok()) << tile.status().ToString();
    // One field layout for all tiles: x y z intensity float32.
    std::string fields;
    for (const auto& f : rep.fields_in_file) fields += f + " ";
    EXPECT_EQ(fields, "x y z intensity ");
    ASSERT_FALSE(tile->empty()) << t.file;
    for (size_t i = 0; i < tile->size(); ++i) {
      const Eigen::Vector3f& p = tile->points[i];
      EXPECT_GE(p.x(), t.x_min) << t.file;
      EXPECT_LT(p.x(), t.x_min + 20) << t.file;
      EXPECT_GE(p.y(), t.y_min) << t.file;
      EXPECT_LT(p.y(), t.y_min + 20) << t.file;
    }
    total += tile->size();
  }
  EXPECT_EQ(total, map.size());  // every point in exactly one tile (bounds are disjoint)
  // The corner point sits in tile 20_-20.
  auto corner = ReadPcd(dir.File("aw/20_-20.pcd"));
  ASSERT_TRUE(corner.ok());
  EXPECT_NE(std::find(corner->points.begin(), corner->points.end(), Eigen::Vector3f(20, -20, 1)),
            corner->points.end());
  // A map without intensity still gets the same layout.
  PointCloud bare;
  bare.points = {{1, 2, 3}, {45, 2, 3}};
  auto ex2 = WriteAutowareMap(dir.File("aw2"), bare, 30);
  ASSERT_TRUE(ex2.ok());
  ASSERT_EQ(ex2->tiles.size(), 2u);
  ReadReport rep;
  auto t0 = ReadPcd(dir.File("aw2/" + ex2->tiles[0].file), &rep);
  ASSERT_TRUE(t0.ok());
  EXPECT_EQ(rep.fields_in_file, (std::vector<std::string>{"x", "y", "z", "intensity"}));
  EXPECT_FALSE(WriteAutowareMap(dir.File("aw3"), bare, 0).ok());
}

TEST(AutowareExport, MetadataErrorsNameTheLine) {
  TempDir dir;
  std::ofstream(dir.File("m.yaml")) << "x_resolution: 20\ny_resolution: 20\na.pcd: [1, \n";
  auto m = ReadAutowareMetadata(dir.File("m.yaml"));
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("m.yaml:3"), std::string::npos) << m.status().message();
}

TEST(LasExport, RoundTripWithClassesAndWkt) {
  TempDir dir;
  PointCloud map = RandomMap(2000, 11, -50, 50, -50, 50);
  const std::vector<uint16_t> classes = {
      semantic::kTerrain,     semantic::kVegetation,     semantic::kBuilding,
      semantic::kRoad,        semantic::kPole,           semantic::kOutlier,
      semantic::kOtherGround, semantic::kOtherStructure, semantic::kUnlabeled};
  for (size_t i = 0; i < map.size(); ++i) map.label.push_back(classes[i % classes.size()]);
  map.timestamp.assign(map.size(), 0.0);
  for (size_t i = 0; i < map.size(); ++i)
    map.timestamp[i] = 1000.0 + 0.001 * static_cast<double>(i);
  LasWriteOptions o;
  o.crs_wkt = "PROJCS[\"ETRS89 / UTM zone 32N\",GEOGCS[\"ETRS89\"],AUTHORITY[\"EPSG\",\"25832\"]]";
  o.origin = Eigen::Vector3d(500000.0, 5400000.0, 100.0);  // georeferenced far from zero
  ASSERT_TRUE(WriteLas(dir.File("m.las"), map, o).ok());
  ReadReport rep;
  Eigen::Vector3d origin;
  auto r = ReadLas(dir.File("m.las"), &rep, &origin);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(rep.crs_wkt, o.crs_wkt);
  ASSERT_EQ(r->size(), map.size());
  // The reader subtracts its own local origin (floor of the minimum); compare in world frame.
  for (size_t i = 0; i < map.size(); ++i) {
    const Eigen::Vector3d world = r->points[i].cast<double>() + origin;
    const Eigen::Vector3d want = map.points[i].cast<double>() + o.origin;
    EXPECT_LT((world - want).cwiseAbs().maxCoeff(), 1e-3) << i;  // 1 mm scale (+ float32 rounding)
    EXPECT_EQ(r->label[i], map.label[i]) << i;
    EXPECT_EQ(r->intensity[i], map.intensity[i]);
    EXPECT_DOUBLE_EQ(r->timestamp[i], map.timestamp[i]);
  }
  // Classes that have no ASPRS counterpart become unclassified (1 -> unlabeled 0).
  PointCloud cars;
  cars.points = {{0, 0, 0}};
  cars.label = {semantic::kCar};
  ASSERT_TRUE(WriteLas(dir.File("c.las"), cars).ok());
  auto rc = ReadLas(dir.File("c.las"), &rep);
  ASSERT_TRUE(rc.ok());
  EXPECT_EQ(rc->label[0], semantic::kUnlabeled);
  EXPECT_TRUE(rep.crs_wkt.empty());
  // Every truncation of the written file is an error from the reader.
  const std::vector<uint8_t> bytes = *ReadFileBytes(dir.File("c.las"));
  for (size_t len = 0; len < bytes.size(); ++len)
    EXPECT_FALSE(ParseLas(bytes.data(), len, "c.las").ok()) << len;
}

}  // namespace
}  // namespace mapkeep::io
