// Every prefix and random byte flips of valid files must give a clean Status or a cloud —
// never a crash (run under -DMAPKEEP_SANITIZE_ADDRESS=ON to check memory safety).

#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "core/io/cloud_io.h"
#include "core/io/session.h"
#include "tests/common/test_support.h"

namespace mapkeep::io {
namespace {

using mapkeep::testing::TempDir;

std::vector<uint8_t> Slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}

PointCloud Small() {
  PointCloud c(40);
  c.AddFields(Field::kIntensity | Field::kLabel);
  for (size_t i = 0; i < c.size(); ++i) {
    c.points[i] = Eigen::Vector3f(0.5f * i, -0.25f * i, 1.0f);
    c.intensity[i] = static_cast<float>(i);
    c.label[i] = static_cast<uint16_t>(i % 3 ? 10 : 50);
  }
  return c;
}

using Parser = Result<PointCloud> (*)(const uint8_t*, size_t, const std::string&, ReadReport*);

void Hammer(const std::vector<uint8_t>& good, Parser parse, const std::string& what) {
  auto ok = parse(good.data(), good.size(), what, nullptr);
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  const size_t n = ok->size();
  // Every strict prefix: either an error or (for ascii, a cut at a line end) fewer points.
  for (size_t len = 0; len < good.size(); ++len) {
    std::vector<uint8_t> cut(good.begin(), good.begin() + static_cast<long>(len));
    auto r = parse(cut.data(), cut.size(), what, nullptr);
    if (r.ok()) {
      EXPECT_LE(r->size(), n) << what << " prefix " << len;
    }
  }
  std::mt19937 rng(11);
  for (int k = 0; k < 3000; ++k) {
    std::vector<uint8_t> bad = good;
    const int flips = 1 + static_cast<int>(rng() % 4);
    for (int f = 0; f < flips; ++f) bad[rng() % bad.size()] = static_cast<uint8_t>(rng());
    auto r = parse(bad.data(), bad.size(), what, nullptr);
    if (!r.ok()) {
      EXPECT_FALSE(r.status().message().empty());
    }
  }
}

Result<PointCloud> LasNoOrigin(const uint8_t* d, size_t s, const std::string& n, ReadReport* r) {
  return ParseLas(d, s, n, r, nullptr);
}

TEST(Robustness, TruncatedAndFlippedFilesNeverCrash) {
  TempDir dir;
  const PointCloud c = Small();
  for (auto enc : {PcdEncoding::kAscii, PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed}) {
    ASSERT_TRUE(WritePcd(dir.File("a.pcd"), c, enc).ok());
    Hammer(Slurp(dir.File("a.pcd")), &ParsePcd, "pcd" + std::to_string(static_cast<int>(enc)));
  }
  for (bool binary : {false, true}) {
    ASSERT_TRUE(WritePly(dir.File("a.ply"), c, binary).ok());
    Hammer(Slurp(dir.File("a.ply")), &ParsePly, binary ? "ply-bin" : "ply-ascii");
  }
  // A minimal LAS 1.2 format 0 file with two points.
  std::vector<uint8_t> las(227 + 40, 0);
  std::memcpy(las.data(), "LASF", 4);
  las[24] = 1; las[25] = 2;
  las[94] = 227; las[96] = 227; las[104] = 0; las[105] = 20; las[107] = 2;
  const double scale = 0.01;
  for (int k = 0; k < 3; ++k) std::memcpy(las.data() + 131 + 8 * k, &scale, 8);
  Hammer(las, &LasNoOrigin, "las");
}

TEST(Robustness, SessionJsonGarbage) {
  const std::string good = SessionJsonText([] {
    SessionMeta m;
    m.robot = "r";
    m.started_at = "2026-01-01T00:00:00Z";
    m.initial_guess = Isometry3d::Identity();
    m.sensor_json = "{\"beams\": [1, 2, {\"a\": null}]}";
    return m;
  }());
  ASSERT_TRUE(ParseSessionJson(good, "s").ok());
  std::mt19937 rng(2);
  for (size_t len = 0; len < good.size(); ++len) (void)ParseSessionJson(good.substr(0, len), "s");
  for (int k = 0; k < 3000; ++k) {
    std::string bad = good;
    bad[rng() % bad.size()] = static_cast<char>(rng());
    auto r = ParseSessionJson(bad, "s");
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find("s"), std::string::npos);
    }
  }
}

}  // namespace
}  // namespace mapkeep::io
