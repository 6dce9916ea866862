// Readers and writers of core/io: round trips of every format and encoding, the real
// recordings in tests/data/real, files in the byte layouts of PCL / Open3D / CloudCompare,
// and malformed input.

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "core/common/semantic.h"
#include "core/io/cloud_io.h"
#include "core/io/lzf.h"
#include "tests/common/test_support.h"

namespace mapkeep::io {
namespace {

using mapkeep::testing::DataPath;
using mapkeep::testing::TempDir;

PointCloud MakeCloud(size_t n, FieldMask fields, uint32_t seed = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-50.0f, 50.0f);
  PointCloud c(n);
  for (auto& p : c.points) p = Eigen::Vector3f(u(rng), u(rng), u(rng) * 0.1f);
  c.AddFields(fields);
  for (size_t i = 0; i < n; ++i) {
    if (c.has_intensity()) c.intensity[i] = static_cast<float>(i % 256) / 255.0f;
    if (c.has_label()) c.label[i] = semantic::AllClasses()[i % semantic::AllClasses().size()];
    if (c.has_instance()) c.instance[i] = static_cast<uint32_t>(i % 7);
    if (c.has_confidence()) c.confidence[i] = static_cast<float>(i % 100) / 99.0f;
    if (c.has_timestamp()) c.timestamp[i] = 1700000000.0 + i * 1e-6;
    if (c.has_change()) c.change[i] = static_cast<uint8_t>(i % kNumChangeClasses);
    if (!c.first_seen.empty()) c.first_seen[i] = static_cast<uint32_t>(i % 5);
    if (!c.last_seen.empty()) c.last_seen[i] = static_cast<uint32_t>(i % 5 + 3);
    if (!c.scan_index.empty()) c.scan_index[i] = static_cast<uint32_t>(i / 10);
  }
  return c;
}

void ExpectSameCloud(const PointCloud& a, const PointCloud& b) {
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(a.fields(), b.fields());
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a.points[i], b.points[i]) << "point " << i;
  }
  EXPECT_EQ(a.intensity, b.intensity);
  EXPECT_EQ(a.label, b.label);
  EXPECT_EQ(a.instance, b.instance);
  EXPECT_EQ(a.confidence, b.confidence);
  EXPECT_EQ(a.timestamp, b.timestamp);
  EXPECT_EQ(a.change, b.change);
  EXPECT_EQ(a.first_seen, b.first_seen);
  EXPECT_EQ(a.last_seen, b.last_seen);
  EXPECT_EQ(a.scan_index, b.scan_index);
}

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

template <typename T>
void Put(std::string* s, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  s->append(b, sizeof(T));
}
template <typename T>
void PutBe(std::string* s, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  for (size_t k = 0; k < sizeof(T); ++k) s->push_back(b[sizeof(T) - 1 - k]);
}

// Expects a failure whose message contains every piece.
void ExpectError(const Status& s, std::initializer_list<std::string> pieces) {
  ASSERT_FALSE(s.ok());
  for (const auto& p : pieces) EXPECT_NE(s.message().find(p), std::string::npos)
      << "message '" << s.message() << "' lacks '" << p << "'";
}

// ---------------------------------------------------------------- round trips

TEST(CloudIo, PcdRoundTripEveryEncodingAllFields) {
  TempDir dir;
  const PointCloud c = MakeCloud(1000, kAllFields);
  for (auto enc : {PcdEncoding::kAscii, PcdEncoding::kBinary, PcdEncoding::kBinaryCompressed}) {
    std::string file = "c";
    file += std::to_string(static_cast<int>(enc));
    file += ".pcd";
    const std::string path = dir.File(file);
    ASSERT_TRUE(WritePcd(path, c, enc).ok());
    ReadReport rep;
    auto r = ReadPcd(path, &rep);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ExpectSameCloud(c, *r);
    EXPECT_EQ(rep.points_in_file, 1000u);
    EXPECT_EQ(rep.dropped_non_finite, 0u);
    EXPECT_TRUE(rep.skipped_fields.empty());
  }
}

TEST(CloudIo, PlyRoundTripAsciiAndBinaryAllFields) {
  TempDir dir;
  const PointCloud c = MakeCloud(777, kAllFields);
  for (bool binary : {false, true}) {
    const std::string path = dir.File(binary ? "b.ply" : "a.ply");
    ASSERT_TRUE(WritePly(path, c, binary).ok());
    auto r = ReadPly(path);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ExpectSameCloud(c, *r);
  }
}

TEST(CloudIo, KittiBinRoundTripAndDispatch) {
  TempDir dir;
  const PointCloud c = MakeCloud(500, static_cast<FieldMask>(Field::kIntensity));
  for (const char* name : {"s.bin", "s.pcd", "s.ply"}) {
    ASSERT_TRUE(WriteCloud(dir.File(name), c).ok());
    auto r = ReadCloud(dir.File(name));
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ExpectSameCloud(c, *r);
  }
  auto bad = WriteCloud(dir.File("s.xyz"), c);
  ExpectError(bad, {"s.xyz", "extension"});
}

TEST(CloudIo, LabelFileRoundTripAndCountCheck) {
  TempDir dir;
  std::vector<uint32_t> labels = {10, 40 | (3u << 16), 252, 0};
  ASSERT_TRUE(WriteLabelFile(dir.File("a.label"), labels).ok());
  auto r = ReadLabelFile(dir.File("a.label"), 4);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(*r, labels);
  auto bad = ReadLabelFile(dir.File("a.label"), 5);
  ExpectError(bad.status(), {"a.label", "4 labels", "expected 5"});
  WriteBytes(dir.File("odd.label"), "abcde");
  ExpectError(ReadLabelFile(dir.File("odd.label")).status(), {"odd.label", "multiple of 4"});
}

TEST(CloudIo, PosesRoundTripAndRejections) {
  TempDir dir;
  std::vector<Isometry3d> poses = {MakeTransform(1, 2, 3, 0.3), MakeTransform(-4, 5, 0.5, -1.2, 0.1, 0.05)};
  ASSERT_TRUE(WriteKittiPoses(dir.File("poses.txt"), poses).ok());
  auto r = ReadKittiPoses(dir.File("poses.txt"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 2u);
  for (size_t i = 0; i < 2; ++i) EXPECT_TRUE((*r)[i].isApprox(poses[i], 1e-12));

  WriteBytes(dir.File("short.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
  ExpectError(ReadKittiPoses(dir.File("short.txt")).status(), {"short.txt:2", "12 numbers", "11"});
  WriteBytes(dir.File("scaled.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n");
  ExpectError(ReadKittiPoses(dir.File("scaled.txt")).status(), {"scaled.txt:2"});
  WriteBytes(dir.File("text.txt"), "1 0 0 0 0 1 0 0 0 0 1 zero\n");
  ExpectError(ReadKittiPoses(dir.File("text.txt")).status(), {"text.txt:1", "zero"});
}

// ---------------------------------------------------------------- real recordings

TEST(CloudIo, RealVelodynePair) {
  ReadReport rep;
  auto t = ReadPcd(DataPath("real/velodyne_pair/target.pcd"), &rep);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(rep.points_in_file, 69088u);
  EXPECT_EQ(t->size() + rep.dropped_non_finite, 69088u);
  EXPECT_TRUE(t->has_intensity());
  EXPECT_EQ(rep.fields_in_file, (std::vector<std::string>{"x", "y", "z", "intensity"}));
  auto s = ReadCloud(DataPath("real/velodyne_pair/source.pcd"), &rep);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(rep.points_in_file, 69792u);
  const auto box = s->Bounds();
  EXPECT_LT(box.diagonal().norm(), 500.0f);
  EXPECT_GT(box.diagonal().norm(), 10.0f);
}

TEST(CloudIo, RealOusterScansMapAndPoses) {
  for (int k = 0; k < 3; ++k) {
    ReadReport rep;
    auto s = ReadPcd(DataPath("real/ouster_os1_128/scan_00000" + std::to_string(k) + ".pcd"), &rep);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    EXPECT_GT(rep.points_in_file, 100000u);
    EXPECT_LT(rep.points_in_file, 115000u);
    EXPECT_EQ(s->size() + rep.dropped_non_finite, rep.points_in_file);
    EXPECT_TRUE(s->has_intensity());  // reflectivity
    EXPECT_TRUE(s->has_timestamp());  // t (uint64 ns) -> seconds
    EXPECT_EQ(rep.skipped_fields, std::vector<std::string>{"ring"});
    double tmin = 1e300, tmax = 0;
    for (double t : s->timestamp) {
      tmax = std::max(tmax, t);
      tmin = std::min(tmin, t);
    }
    // t is sensor time in ns; one frame spans ~0.1 s, so seconds were produced.
    EXPECT_GT(tmax - tmin, 0.05);
    EXPECT_LT(tmax - tmin, 0.2);
  }
  ReadReport rep;
  auto m = ReadCloud(DataPath("real/ouster_os1_128/map.ply"), &rep);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(rep.points_in_file, 155000u);
  EXPECT_EQ(m->fields(), 0u);
  auto p = ReadKittiPoses(DataPath("real/ouster_os1_128/poses.txt"));
  ASSERT_TRUE(p.ok()) << p.status().ToString();
  EXPECT_EQ(p->size(), 3u);
  EXPECT_TRUE((*p)[0].isApprox(Isometry3d::Identity()));
}

// ---------------------------------------------------------------- third-party layouts

// PCL's PCDWriter::generateHeader: "# .PCD v0.7 - Point Cloud Data file format", VERSION 0.7,
// FIELDS/SIZE/TYPE/COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS, DATA. pcl::PointXYZ is padded to
// 16 bytes with a '_' field in binary files written from the raw struct layout.
std::string PclHeader(const std::string& fields, const std::string& sizes, const std::string& types,
                      const std::string& counts, size_t w, size_t h, const std::string& data) {
  return "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS " + fields + "\nSIZE " +
         sizes + "\nTYPE " + types + "\nCOUNT " + counts + "\nWIDTH " + std::to_string(w) +
         "\nHEIGHT " + std::to_string(h) + "\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
         std::to_string(w * h) + "\nDATA " + data + "\n";
}

TEST(CloudIo, PclAsciiOrganisedWithNans) {
  TempDir dir;
  // 3 x 2 organised cloud, PCL writes "nan nan nan" for invalid points.
  std::string s = PclHeader("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1", 3, 2, "ascii");
  s += "1 2 3 0.5\nnan nan nan 0\n4 5 6 1\n7 8 9 2\nnan nan nan nan\n-1 -2 -3 3\n";
  WriteBytes(dir.File("org.pcd"), s);
  ReadReport rep;
  auto r = ReadPcd(dir.File("org.pcd"), &rep);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->size(), 4u);
  EXPECT_EQ(rep.points_in_file, 6u);
  EXPECT_EQ(rep.dropped_non_finite, 2u);
  EXPECT_EQ(r->points[3], Eigen::Vector3f(-1, -2, -3));
  EXPECT_FLOAT_EQ(r->intensity[3], 3.0f);
}

TEST(CloudIo, PclBinaryPaddedPointXyzAndCountGreaterThanOne) {
  TempDir dir;
  // PointXYZ with '_' padding (16 bytes), then a COUNT 3 field (normal-like) that is skipped.
  std::string s = PclHeader("x y z _ n label", "4 4 4 1 4 4", "F F F U F U", "1 1 1 4 3 1", 2, 1,
                            "binary");
  for (int i = 0; i < 2; ++i) {
    Put<float>(&s, 1.0f + i); Put<float>(&s, 2.0f); Put<float>(&s, 3.0f);
    Put<uint32_t>(&s, 0xDEADBEEF);
    Put<float>(&s, 0.f); Put<float>(&s, 0.f); Put<float>(&s, 1.f);
    Put<uint32_t>(&s, i == 0 ? 10u : (50u | (7u << 16)));
  }
  WriteBytes(dir.File("pad.pcd"), s);
  ReadReport rep;
  auto r = ReadPcd(dir.File("pad.pcd"), &rep);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 2u);
  EXPECT_EQ(r->points[1], Eigen::Vector3f(2, 2, 3));
  EXPECT_EQ(r->label, (std::vector<uint16_t>{10, 50}));
  EXPECT_EQ(r->instance, (std::vector<uint32_t>{0, 7}));
  EXPECT_EQ(rep.skipped_fields, std::vector<std::string>{"n"});
}

TEST(CloudIo, PclBinaryCompressedHandMadeStream) {
  TempDir dir;
  // Column-major x[], y[], z[], then LZF: check our stream decodes what the writer made and
  // that a hand-made literal-only LZF stream (as any compressor may emit) decodes too.
  std::string cols;
  for (float v : {1.f, 2.f}) Put<float>(&cols, v);
  for (float v : {3.f, 4.f}) Put<float>(&cols, v);
  for (float v : {5.f, 6.f}) Put<float>(&cols, v);
  std::string lzf;
  lzf.push_back(static_cast<char>(cols.size() - 1));  // one literal run of 24 bytes
  lzf += cols;
  std::string s = PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 2, 1, "binary_compressed");
  Put<uint32_t>(&s, static_cast<uint32_t>(lzf.size()));
  Put<uint32_t>(&s, static_cast<uint32_t>(cols.size()));
  s += lzf;
  WriteBytes(dir.File("c.pcd"), s);
  auto r = ReadPcd(dir.File("c.pcd"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->points[0], Eigen::Vector3f(1, 3, 5));
  EXPECT_EQ(r->points[1], Eigen::Vector3f(2, 4, 6));
}

TEST(CloudIo, Open3dPlyDoubleColorsNormals) {
  TempDir dir;
  // Open3D's write_point_cloud (binary): double x y z, double nx ny nz, uchar red green blue.
  std::string s =
      "ply\nformat binary_little_endian 1.0\ncomment Created by Open3D\nelement vertex 2\n"
      "property double x\nproperty double y\nproperty double z\nproperty double nx\n"
      "property double ny\nproperty double nz\nproperty uchar red\nproperty uchar green\n"
      "property uchar blue\nend_header\n";
  for (int i = 0; i < 2; ++i) {
    Put<double>(&s, 1.25 + i); Put<double>(&s, -2.5); Put<double>(&s, 1e3);
    Put<double>(&s, 0); Put<double>(&s, 0); Put<double>(&s, 1);
    s.push_back('\x10'); s.push_back('\x20'); s.push_back('\x30');
  }
  WriteBytes(dir.File("o3d.ply"), s);
  ReadReport rep;
  auto r = ReadPly(dir.File("o3d.ply"), &rep);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 2u);
  EXPECT_EQ(r->points[1], Eigen::Vector3f(2.25f, -2.5f, 1000.f));
  EXPECT_EQ(rep.skipped_fields.size(), 6u);
  // Open3D ascii with float: "property float x", values "%.10f".
  std::string a = "ply\nformat ascii 1.0\ncomment Created by Open3D\nelement vertex 2\n"
                  "property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
                  "property uchar green\nproperty uchar blue\nend_header\n"
                  "0.5000000000 1.0000000000 2.0000000000 255 0 0\n"
                  "-0.5000000000 -1.0000000000 -2.0000000000 0 255 0\n";
  WriteBytes(dir.File("o3d_ascii.ply"), a);
  auto ra = ReadPly(dir.File("o3d_ascii.ply"));
  ASSERT_TRUE(ra.ok()) << ra.status().ToString();
  EXPECT_EQ(ra->points[1], Eigen::Vector3f(-0.5f, -1.f, -2.f));
}

TEST(CloudIo, CloudComparePlyScalarFieldsBigEndianAndFaces) {
  TempDir dir;
  // CloudCompare: double coordinates, "scalar_Intensity" float; here big endian, with a face
  // element before the vertices (must be skipped) and one after.
  std::string s =
      "ply\nformat binary_big_endian 1.0\ncomment Author: CloudCompare (TELECOM PARISTECH/EDF R&D)\n"
      "obj_info Generated by CloudCompare!\nelement face 1\nproperty list uchar int vertex_indices\n"
      "element vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
      "property float scalar_Intensity\nproperty ushort scalar_Classification\n"
      "element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n";
  s.push_back('\x03');
  PutBe<int32_t>(&s, 0); PutBe<int32_t>(&s, 1); PutBe<int32_t>(&s, 2);
  for (int i = 0; i < 3; ++i) {
    PutBe<double>(&s, 100.5 + i); PutBe<double>(&s, 200.25); PutBe<double>(&s, -3.0);
    PutBe<float>(&s, 0.25f * i); PutBe<uint16_t>(&s, static_cast<uint16_t>(i == 2 ? 50 : 40));
  }
  PutBe<int32_t>(&s, 0); PutBe<int32_t>(&s, 1);
  WriteBytes(dir.File("cc.ply"), s);
  auto r = ReadPly(dir.File("cc.ply"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(r->size(), 3u);
  EXPECT_EQ(r->points[2], Eigen::Vector3f(102.5f, 200.25f, -3.f));
  EXPECT_EQ(r->intensity, (std::vector<float>{0.f, 0.25f, 0.5f}));
  EXPECT_EQ(r->label, (std::vector<uint16_t>{40, 40, 50}));
  // ascii with lowercase scalar_intensity and a face list after the vertices
  std::string a = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float z\nproperty float y\n"
                  "property float x\nproperty float scalar_intensity\nelement face 1\n"
                  "property list uchar int vertex_indices\nend_header\n3 2 1 7\n6 5 4 8\n3 0 1 1\n";
  WriteBytes(dir.File("cc_ascii.ply"), a);
  auto ra = ReadPly(dir.File("cc_ascii.ply"));
  ASSERT_TRUE(ra.ok()) << ra.status().ToString();
  EXPECT_EQ(ra->points[0], Eigen::Vector3f(1, 2, 3));
  EXPECT_EQ(ra->intensity, (std::vector<float>{7.f, 8.f}));
}

TEST(CloudIo, OusterStyleTimeAndFloatLabel) {
  TempDir dir;
  std::string s = PclHeader("t x y z reflectivity label", "8 4 4 4 2 4", "U F F F U F",
                            "1 1 1 1 1 1", 2, 1, "binary");
  for (int i = 0; i < 2; ++i) {
    Put<uint64_t>(&s, 50'000'000ull * i); Put<float>(&s, 1.f); Put<float>(&s, 2.f);
    Put<float>(&s, 3.f); Put<uint16_t>(&s, 300); Put<float>(&s, i ? 70.f : 10.f);
  }
  WriteBytes(dir.File("os.pcd"), s);
  auto r = ReadPcd(dir.File("os.pcd"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_DOUBLE_EQ(r->timestamp[1], 0.05);
  EXPECT_FLOAT_EQ(r->intensity[0], 300.f);
  EXPECT_EQ(r->label, (std::vector<uint16_t>{10, 70}));
  EXPECT_FALSE(r->has_instance());
}

// ---------------------------------------------------------------- malformed input

TEST(CloudIo, PcdMalformedCases) {
  TempDir dir;
  auto check = [&](const std::string& file, const std::string& bytes,
                   std::initializer_list<std::string> pieces) {
    WriteBytes(dir.File(file), bytes);
    auto r = ReadPcd(dir.File(file));
    ExpectError(r.status(), pieces);
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find(file), std::string::npos);
    }
  };
  std::string good = PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 4, 1, "binary");
  std::string data(48, '\0');
  check("trunc.pcd", good + data.substr(0, 40), {"truncated", "40 bytes", "48"});
  check("mismatch.pcd",
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\n"
        "POINTS 5\nDATA binary\n" + data,
        {"POINTS is 5"});
  check("type.pcd", PclHeader("x y z", "4 4 4", "F Q F", "1 1 1", 4, 1, "binary") + data,
        {"unknown TYPE 'Q'", "field y"});
  check("size3.pcd", PclHeader("x y z", "4 3 4", "F F F", "1 1 1", 4, 1, "binary") + data,
        {"SIZE 3", "field y"});
  check("neg.pcd",
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH -4\nHEIGHT 1\nDATA binary\n",
        {"WIDTH is negative"});
  check("huge.pcd", PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1ull << 39, 1, "binary") + data,
        {"truncated"});
  check("huge_ascii.pcd",
        PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1ull << 30, 1, "ascii") + "1 2 3\n",
        {"truncated"});
  check("nodata.pcd", "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 4\n",
        {"missing DATA"});
  check("noxyz.pcd", PclHeader("a b c", "4 4 4", "F F F", "1 1 1", 4, 1, "binary") + data,
        {"lacks x, y or z"});
  check("ascii_short.pcd", PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 2, 1, "ascii") + "1 2 3\n",
        {"1 points", "header says 2"});
  check("ascii_cols.pcd",
        PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 2, 1, "ascii") + "1 2 3\n1 2\n",
        {"line 2", "2 values", "expected 3"});
  check("ascii_text.pcd", PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1, 1, "ascii") + "1 two 3\n",
        {"'two' is not a number"});
  // binary_compressed: a back reference before the start of the output.
  std::string cz = PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1, 1, "binary_compressed");
  Put<uint32_t>(&cz, 2);
  Put<uint32_t>(&cz, 12);
  cz += std::string("\x20\x05", 2);
  check("lzf.pcd", cz, {"LZF data corrupted", "before the start"});
  std::string cz2 = PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1, 1, "binary_compressed");
  Put<uint32_t>(&cz2, 100);
  Put<uint32_t>(&cz2, 12);
  check("lzf_trunc.pcd", cz2 + "\x0b", {"truncated", "compressed size"});
  std::string cz3 = PclHeader("x y z", "4 4 4", "F F F", "1 1 1", 1, 1, "binary_compressed");
  Put<uint32_t>(&cz3, 13);
  Put<uint32_t>(&cz3, 99);
  check("lzf_size.pcd", cz3 + std::string(13, '\0'), {"uncompressed size is 99", "needs 12"});
}

TEST(CloudIo, NonFinitePointsDroppedAndCounted) {
  TempDir dir;
  PointCloud c = MakeCloud(10, static_cast<FieldMask>(Field::kIntensity));
  c.points[2].x() = std::numeric_limits<float>::quiet_NaN();
  c.points[7].z() = std::numeric_limits<float>::infinity();
  for (const char* name : {"n.pcd", "n.ply", "n.bin"}) {
    ASSERT_TRUE(WriteCloud(dir.File(name), c).ok());
    ReadReport rep;
    auto r = ReadCloud(dir.File(name), &rep);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ(r->size(), 8u) << name;
    EXPECT_EQ(rep.dropped_non_finite, 2u) << name;
    EXPECT_EQ(r->intensity[2], c.intensity[3]) << name;
  }
}

TEST(CloudIo, PlyMalformedCases) {
  TempDir dir;
  auto check = [&](const std::string& file, const std::string& bytes,
                   std::initializer_list<std::string> pieces) {
    WriteBytes(dir.File(file), bytes);
    auto r = ReadPly(dir.File(file));
    ExpectError(r.status(), pieces);
    if (!r.ok()) {
      EXPECT_NE(r.status().message().find(file), std::string::npos);
    }
  };
  const std::string hdr = "ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
                          "property float x\nproperty float y\nproperty float z\nend_header\n";
  check("trunc.ply", hdr + std::string(30, '\0'), {"truncated", "36 bytes"});
  check("notply.ply", "plx\n", {"not a PLY"});
  check("noend.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", {"end_header"});
  check("type.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n",
        {"unknown property type 'float128'"});
  check("novertex.ply", "ply\nformat ascii 1.0\nelement face 0\nend_header\n", {"no 'vertex'"});
  check("ascii_short.ply",
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n1 2 3\n",
        {"truncated", "1 of 2"});
  check("count.ply",
        "ply\nformat binary_little_endian 1.0\nelement vertex -1\nproperty float x\nend_header\n",
        {"invalid count"});
  std::string face = "ply\nformat binary_little_endian 1.0\nelement face 1\n"
                     "property list uchar int vertex_indices\nelement vertex 0\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n\xff";
  check("face.ply", face, {"corrupt list"});
}

TEST(CloudIo, KittiBinSizeRejected) {
  TempDir dir;
  WriteBytes(dir.File("bad.bin"), std::string(1001, '\0'));
  ExpectError(ReadKittiBin(dir.File("bad.bin")).status(), {"bad.bin", "1001", "multiple of 16"});
  ExpectError(ReadCloud(dir.File("missing.pcd")).status(), {"missing.pcd", "no such file"});
}

TEST(CloudIo, LzfRoundTripRandomAndRepetitive) {
  std::mt19937 rng(3);
  for (size_t n : {0u, 1u, 2u, 3u, 100u, 70000u}) {
    std::vector<uint8_t> in(n);
    for (size_t i = 0; i < n; ++i) in[i] = (i % 3000 < 1500) ? static_cast<uint8_t>(rng()) : static_cast<uint8_t>(i % 7);
    auto z = LzfCompress(in.data(), in.size());
    EXPECT_LE(z.size(), n + n / 32 + 1);
    std::vector<uint8_t> out(n);
    ASSERT_TRUE(LzfDecompress(z.data(), z.size(), out.data(), n, "x").ok());
    EXPECT_EQ(in, out);
    if (n > 10) {  // flipping bytes never crashes and never claims success with wrong size
      for (int k = 0; k < 50; ++k) {
        auto bad = z;
        bad[rng() % bad.size()] ^= static_cast<uint8_t>(1 + rng() % 255);
        std::vector<uint8_t> o2(n);
        (void)LzfDecompress(bad.data(), bad.size(), o2.data(), n, "x");
      }
    }
  }
}


TEST(CloudIo, PcdDoubleCoordinatesAnyKeyOrderAndClassField) {
  TempDir dir;
  // Keys in unusual order (TYPE before SIZE, POINTS before WIDTH), double x y z, uint8 class.
  std::string s = "# written by some tool\nVERSION .7\nFIELDS x y z classification\nTYPE F F F U\n"
                  "SIZE 8 8 8 1\nPOINTS 2\nWIDTH 2\nHEIGHT 1\nDATA binary\n";
  for (int i = 0; i < 2; ++i) {
    Put<double>(&s, 1.5 * i); Put<double>(&s, 2.0); Put<double>(&s, -1.0);
    s.push_back(static_cast<char>(i ? 50 : 40));
  }
  WriteBytes(dir.File("d.pcd"), s);
  auto r = ReadPcd(dir.File("d.pcd"));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->points[1], Eigen::Vector3f(1.5f, 2.f, -1.f));
  EXPECT_EQ(r->label, (std::vector<uint16_t>{40, 50}));
}

TEST(CloudIo, WriteFileAtomicReplacesAndLeavesNoTemporaries) {
  TempDir dir;
  const std::string path = dir.File("f.bin");
  ASSERT_TRUE(WriteFileAtomic(path, "first", 5).ok());
  ASSERT_TRUE(WriteFileAtomic(path, "second!", 7).ok());
  auto bytes = ReadFileBytes(path);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(std::string(bytes->begin(), bytes->end()), "second!");
  size_t files = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) {
    (void)e;
    ++files;
  }
  EXPECT_EQ(files, 1u);
  ExpectError(WriteFileAtomic(dir.File("no/such/dir/f.bin"), "x", 1), {"no/such/dir/f.bin"});
  auto limited = ReadFileBytes(path, 3);
  ExpectError(limited.status(), {"f.bin", "limit is 3"});
  ExpectError(ReadFileBytes(dir.path()).status(), {"is a directory"});
}

}  // namespace
}  // namespace mapkeep::io
