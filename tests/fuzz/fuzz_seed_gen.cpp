// fuzz_seed_gen KIND DIR: writes valid inputs, produced by mapkeep's own encoders, as seeds for
// the fuzz targets whose formats have no real recording in tests/data:
//   las       LAS 1.2 point formats 0-3 and LAS 1.4 formats 6-8 (tests/io/las_builder.h), with
//             and without a VLR
//   blob      tile blobs (zstd and raw, with every point field), a bytes blob, an empty cloud
//   place_db  a serialized place database built from a small synthetic site
// run_fuzzer.sh calls it (when built) after make_seeds.sh.
#include <cstdio>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "core/common/semantic.h"
#include "core/place/place_db.h"
#include "storage/blob_format.h"
#include "tests/io/las_builder.h"

namespace {

using namespace mapkeep;

void Write(const std::string& path, const void* data, size_t n) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(static_cast<const char*>(data), static_cast<std::streamsize>(n));
}
void Write(const std::string& path, const std::string& s) { Write(path, s.data(), s.size()); }
void Write(const std::string& path, const std::vector<uint8_t>& v) { Write(path, v.data(), v.size()); }

int Las(const std::string& dir) {
  using namespace mapkeep::testing::las;
  struct Fmt {
    int minor;
    uint8_t format;
    uint16_t record_length;
  };
  const Fmt fmts[] = {{2, 0, 20}, {2, 1, 28}, {2, 2, 26}, {2, 3, 34}, {4, 6, 30}, {4, 7, 36}, {4, 8, 38}};
  const double scale[3] = {0.001, 0.001, 0.01}, offset[3] = {1000.0, -2000.0, 0.0};
  const double mn[3] = {990, -2010, -1}, mx[3] = {1010, -1990, 5};
  std::mt19937 rng(1);
  int written = 0;
  for (const auto& f : fmts) {
    for (int with_vlr = 0; with_vlr < 2; ++with_vlr) {
      std::string vlr;
      if (with_vlr) {
        Put<uint16_t>(&vlr, 0);
        PutChars(&vlr, "LASF_Projection", 16);
        Put<uint16_t>(&vlr, 2112);
        Put<uint16_t>(&vlr, 8);
        PutChars(&vlr, "seed", 32);
        vlr += std::string(8, 'w');
      }
      const uint64_t n = 5;
      std::string s = LasHeader(f.minor, f.format, f.record_length, n, with_vlr ? 1 : 0,
                                static_cast<uint32_t>(vlr.size()), scale, offset, mn, mx);
      s += vlr;
      for (uint64_t i = 0; i < n; ++i) {
        const size_t start = s.size();
        Put<int32_t>(&s, Quantize(995.0 + static_cast<double>(i), scale[0], offset[0]));
        Put<int32_t>(&s, Quantize(-2005.0 + 2.0 * static_cast<double>(i), scale[1], offset[1]));
        Put<int32_t>(&s, Quantize(0.5 * static_cast<double>(i), scale[2], offset[2]));
        Put<uint16_t>(&s, static_cast<uint16_t>(100 * i));
        s.push_back(0x11);                                     // returns
        s.push_back(f.format >= 6 ? 0 : static_cast<char>(2));  // class (0-5) / flags (6+)
        while (s.size() < start + f.record_length) s.push_back(static_cast<char>(rng() % 7));
      }
      char name[64];
      std::snprintf(name, sizeof name, "/las1%d_fmt%d%s.las", f.minor, f.format, with_vlr ? "_vlr" : "");
      Write(dir + name, s);
      ++written;
    }
  }
  return written;
}

PointCloud SeedCloud(size_t n, bool all_fields) {
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> u(-10.f, 10.f);
  PointCloud c(n);
  for (auto& p : c.points) p = Eigen::Vector3f(u(rng), u(rng), u(rng) * 0.2f);
  c.intensity.assign(n, 0.5f);
  c.label.assign(n, semantic::kBuilding);
  if (all_fields) {
    c.instance.assign(n, 7);
    c.confidence.assign(n, 0.9f);
    c.timestamp.assign(n, 1.5);
    c.change.assign(n, 2);
    c.first_seen.assign(n, 1);
    c.last_seen.assign(n, 3);
    c.scan_index.assign(n, 4);
  }
  return c;
}

int Blob(const std::string& dir) {
  int written = 0;
  const Eigen::Vector3d origin(20.0, -40.0, 0.0);
  for (int raw = 0; raw < 2; ++raw) {
    storage::EncodeOptions o;
    o.codec = raw ? storage::BlobCodec::kNone : storage::BlobCodec::kZstd;
    for (int all = 0; all < 2; ++all) {
      auto b = storage::EncodePointBlob(SeedCloud(all ? 40 : 12, all), origin, o);
      if (!b.ok()) return -1;
      Write(dir + "/points_" + (raw ? "raw" : "zstd") + (all ? "_all" : "") + ".blob", *b);
      ++written;
    }
    const std::string text = "{\"attachment\": \"seed\", \"bytes\": [1, 2, 3]}";
    auto bytes = storage::EncodeBytesBlob(std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(text.data()), text.size()), o);
    if (!bytes.ok()) return -1;
    Write(dir + "/bytes_" + (raw ? "raw" : "zstd") + ".blob", *bytes);
    ++written;
  }
  auto empty = storage::EncodePointBlob(PointCloud(), origin);
  if (!empty.ok()) return -1;
  Write(dir + "/points_empty.blob", *empty);
  return written + 1;
}

int PlaceDb(const std::string& dir) {
  // A 24 m x 24 m yard: ground, four walls, two boxes.
  PointCloud map;
  auto add = [&](float x, float y, float z) { map.points.emplace_back(x, y, z); };
  for (float x = 0; x <= 24; x += 0.25f)
    for (float y = 0; y <= 24; y += 0.25f) add(x, y, 0);
  for (float t = 0; t <= 24; t += 0.2f)
    for (float z = 0; z <= 3; z += 0.2f) {
      add(t, 0, z);
      add(t, 24, z);
      add(0, t, z);
      add(24, t, z);
    }
  for (float x = 6; x <= 8; x += 0.2f)
    for (float z = 0; z <= 1.5f; z += 0.2f) { add(x, 10, z); add(x + 9, 16, z); }
  place::PlaceDbParams p;
  p.grid_spacing_m = 8.0f;
  auto db = place::PlaceDatabase::Build(map, p);
  auto bytes = db.Serialize();
  Write(dir + "/yard.placedb", bytes);
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: fuzz_seed_gen las|blob|place_db DIR\n");
    return 2;
  }
  const std::string kind = argv[1], dir = argv[2];
  int n = kind == "las" ? Las(dir) : kind == "blob" ? Blob(dir) : kind == "place_db" ? PlaceDb(dir) : 0;
  if (n <= 0) {
    std::fprintf(stderr, "fuzz_seed_gen: no seeds for '%s'\n", kind.c_str());
    return kind == "las" || kind == "blob" || kind == "place_db" ? 1 : 0;
  }
  std::printf("fuzz_seed_gen: %d %s seeds in %s\n", n, kind.c_str(), dir.c_str());
  return 0;
}
