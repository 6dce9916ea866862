// LAS 1.0-1.4 reader (ASPRS LAS specification R15), point data record formats 0-10.
//
// Header fields used (byte offsets in the public header block): 24 version major/minor,
// 94 header size, 96 offset to point data, 104 point data format (bit 7/6 set = LAZ),
// 105 record length, 107 legacy point count, 131 scale xyz, 155 offset xyz, 179 max/min,
// 247 (1.4) 64-bit point count. Record layouts: formats 0-5 start with X Y Z int32,
// intensity uint16, return bits, classification byte (class = low 5 bits), scan angle int8,
// user data, point source id (20 bytes); GPS time float64 at 20 for formats 1, 3, 4, 5.
// Formats 6-10: X Y Z int32, intensity, return bits, flags, classification byte (full 8 bits),
// user data, scan angle int16, point source id, GPS time float64 at 22 (30 bytes).
// Records longer than the format's minimum (extra bytes) are handled by the record length.
//
// ASPRS classification -> SemanticKITTI (documented in cloud_io.h, ReadLas).

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <string>

#include "core/common/semantic.h"
#include "core/io/cloud_io.h"
#include "core/io/io_internal.h"

namespace mapkeep::io {
namespace {

using internal::LoadLe;

constexpr size_t kMinRecordLength[11] = {20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67};

Status Bad(const std::string& name, const std::string& what) {
  return Status::InvalidArgument(name + ": " + what);
}

}  // namespace

uint16_t AsprsToSemanticKitti(uint8_t c) {
  namespace s = semantic;
  switch (c) {
    case 2: return s::kTerrain;          // ground
    case 3: case 4: case 5: return s::kVegetation;  // low / medium / high vegetation
    case 6: return s::kBuilding;
    case 7: case 18: return s::kOutlier;  // low / high noise
    case 9: return s::kOtherGround;       // water
    case 10: return s::kOtherGround;      // rail (track bed)
    case 11: return s::kRoad;             // road surface
    case 13: case 14: case 16: return s::kOtherStructure;  // wires, wire connectors
    case 15: return s::kPole;             // transmission tower
    case 17: case 19: return s::kOtherStructure;  // bridge deck, overhead structure
    case 20: case 21: return s::kOtherGround;     // ignored ground, snow
    default: return s::kUnlabeled;        // 0 never classified, 1 unclassified, 8, 12, 22+
  }
}

uint8_t SemanticKittiToAsprs(uint16_t label) {
  namespace s = semantic;
  switch (label) {
    case s::kTerrain: return 2;
    case s::kVegetation: case s::kTrunk: return 5;
    case s::kBuilding: return 6;
    case s::kOutlier: return 7;
    case s::kRoad: case s::kParking: case s::kSidewalk: case s::kLaneMarking: return 11;
    case s::kOtherGround: return 20;
    case s::kOtherStructure: return 19;
    case s::kPole: return 15;
    default: return 1;
  }
}

Status WriteLas(const std::string& path, const PointCloud& cloud, const LasWriteOptions& o) {
  if (!(o.scale_m > 0) || !std::isfinite(o.scale_m))
    return Status::InvalidArgument(path + ": LAS scale must be positive");
  const std::string problem = cloud.Validate();
  if (!problem.empty()) return Status::InvalidArgument(path + ": inconsistent cloud: " + problem);
  constexpr size_t kHeader = 375, kRecord = 30;
  const size_t n = cloud.size();
  Eigen::Vector3d lo = Eigen::Vector3d::Zero(), hi = Eigen::Vector3d::Zero();
  if (n > 0) {
    const Eigen::AlignedBox3f b = cloud.Bounds();
    lo = b.min().cast<double>() + o.origin;
    hi = b.max().cast<double>() + o.origin;
  }
  const Eigen::Vector3d offset(std::floor(lo.x()), std::floor(lo.y()), std::floor(lo.z()));
  for (int k = 0; k < 3; ++k)
    if ((hi[k] - offset[k]) / o.scale_m > 2.1e9)
      return Status::InvalidArgument(path + ": the cloud spans more than int32 x scale along " +
                                     std::string(1, "xyz"[k]) + "; use a coarser scale");
  const size_t vlr = o.crs_wkt.empty() ? 0 : 54 + o.crs_wkt.size() + 1;
  if (vlr > 54 + 65535) return Status::InvalidArgument(path + ": WKT longer than a VLR holds");
  std::array<uint8_t, kHeader> hdr{};
  uint8_t* h = hdr.data();
  auto put = [](uint8_t* p, auto v) { internal::StoreLe(p, v); };
  std::memcpy(h, "LASF", 4);
  put(h + 6, static_cast<uint16_t>(o.crs_wkt.empty() ? 0 : 0x10));  // global encoding: WKT
  h[24] = 1;
  h[25] = 4;
  std::memcpy(h + 26, "mapkeep", 7);          // system identifier
  std::memcpy(h + 58, "mapkeep export", 14);  // generating software
  put(h + 94, static_cast<uint16_t>(kHeader));
  put(h + 96, static_cast<uint32_t>(kHeader + vlr));
  put(h + 100, static_cast<uint32_t>(vlr ? 1 : 0));
  h[104] = 6;
  put(h + 105, static_cast<uint16_t>(kRecord));
  put(h + 107, static_cast<uint32_t>(0));  // legacy count: 0 for format 6 (LAS 1.4)
  for (int k = 0; k < 3; ++k) {
    put(h + 131 + 8 * k, o.scale_m);
    put(h + 155 + 8 * k, offset[k]);
    put(h + 179 + 16 * k, hi[k]);
    put(h + 187 + 16 * k, lo[k]);
  }
  put(h + 247, static_cast<uint64_t>(n));
  put(h + 255, static_cast<uint64_t>(n));  // all points are return 1 of 1
  internal::ByteWriter out;
  out.bytes.reserve(kHeader + vlr + n * kRecord);
  out.Append(hdr.data(), hdr.size());
  if (vlr) {
    std::array<uint8_t, 54> v{};
    std::memcpy(v.data() + 2, "LASF_Projection", 15);
    put(v.data() + 18, static_cast<uint16_t>(2112));
    put(v.data() + 20, static_cast<uint16_t>(o.crs_wkt.size() + 1));
    std::memcpy(v.data() + 22, "OGC WKT", 7);
    out.Append(v.data(), v.size());
    out.Append(o.crs_wkt);
    const uint8_t nul = 0;
    out.Append(&nul, 1);
  }
  std::array<uint8_t, kRecord> rec{};
  for (size_t i = 0; i < n; ++i) {
    uint8_t* p = rec.data();
    for (int k = 0; k < 3; ++k) {
      const double v = static_cast<double>(cloud.points[i][k]) + o.origin[k] - offset[k];
      put(p + 4 * k, static_cast<int32_t>(std::llround(v / o.scale_m)));
    }
    const float in = cloud.has_intensity() ? cloud.intensity[i] : 0.0f;
    put(p + 12, static_cast<uint16_t>(std::clamp(std::isfinite(in) ? in : 0.0f, 0.0f, 65535.0f)));
    p[14] = 0x11;  // return 1 of 1
    p[16] = SemanticKittiToAsprs(cloud.has_label() ? cloud.label[i] : semantic::kUnlabeled);
    put(p + 22, cloud.has_timestamp() ? cloud.timestamp[i] : 0.0);
    out.Append(p, kRecord);
  }
  return WriteFileAtomic(path, out.bytes.data(), out.bytes.size());
}

namespace internal {

Result<PointCloud> ParseLasImpl(const uint8_t* d, size_t size, const std::string& name,
                                ReadReport* report, Eigen::Vector3d* origin_offset,
                                const DecodeOptions& opts) {
  ReadReport local;
  ReadReport* rep = report ? report : &local;
  *rep = ReadReport{};
  if (size < 227) return Bad(name, "truncated: " + std::to_string(size) +
                                       " bytes, a LAS header needs at least 227");
  if (std::memcmp(d, "LASF", 4) != 0) return Bad(name, "not a LAS file (no LASF signature)");
  const int major = d[24], minor = d[25];
  if (major != 1 || minor > 4)
    return Status::Unsupported(name + ": LAS version " + std::to_string(major) + "." +
                               std::to_string(minor) + " (supported: 1.0-1.4)");
  const size_t header_size = LoadLe<uint16_t>(d + 94);
  const size_t min_header = minor <= 2 ? 227 : (minor == 3 ? 235 : 375);
  if (header_size < min_header)
    return Bad(name, "header size " + std::to_string(header_size) + " is below the " +
                         std::to_string(min_header) + " bytes of LAS 1." + std::to_string(minor));
  if (header_size > size) return Bad(name, "truncated: header size exceeds the file");
  const size_t data_offset = LoadLe<uint32_t>(d + 96);
  const uint8_t raw_format = d[104];
  if (raw_format & 0xC0)
    return Status::Unsupported(name + ": point data format " + std::to_string(raw_format) +
                               " has the LAZ compression bit set; LAZ is compressed and no "
                               "Debian package provides a LAZ decoder; convert with "
                               "`pdal translate in.laz out.las` or `las2las`");
  const int format = raw_format;
  if (format > 10) return Status::Unsupported(name + ": point data format " +
                                              std::to_string(format) + " (supported: 0-10)");
  const size_t record_length = LoadLe<uint16_t>(d + 105);
  if (record_length < kMinRecordLength[format])
    return Bad(name, "point record length " + std::to_string(record_length) +
                         " is below the " + std::to_string(kMinRecordLength[format]) +
                         " bytes of point format " + std::to_string(format));
  uint64_t n = LoadLe<uint32_t>(d + 107);
  if (minor >= 4) {
    const uint64_t n64 = LoadLe<uint64_t>(d + 247);
    if (n64 != 0) n = n64;
  }
  if (data_offset < header_size)
    return Bad(name, "offset to point data " + std::to_string(data_offset) +
                         " lies inside the header (" + std::to_string(header_size) + " bytes)");
  if (data_offset > size) return Bad(name, "truncated: offset to point data is past the end");
  if (n > (size - data_offset) / record_length)
    return Bad(name, "truncated: header says " + std::to_string(n) + " points of " +
                         std::to_string(record_length) + " bytes, only " +
                         std::to_string(size - data_offset) + " bytes of point data");
  double scale[3], offset[3], maxv[3], minv[3];
  for (int k = 0; k < 3; ++k) {
    scale[k] = LoadLe<double>(d + 131 + 8 * k);
    offset[k] = LoadLe<double>(d + 155 + 8 * k);
    maxv[k] = LoadLe<double>(d + 179 + 16 * k);
    minv[k] = LoadLe<double>(d + 187 + 16 * k);
    if (!std::isfinite(scale[k]) || scale[k] == 0.0 || !std::isfinite(offset[k]))
      return Bad(name, "invalid scale or offset for axis " + std::string(1, "xyz"[k]));
  }
  // Local origin: subtracted when the data lies far from zero (float32 keeps ~1 mm up to 16 km).
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  bool far = false;
  for (int k = 0; k < 3; ++k)
    far |= std::isfinite(minv[k]) && std::isfinite(maxv[k]) &&
           std::max(std::fabs(minv[k]), std::fabs(maxv[k])) > 1e4;
  if (far) {
    for (int k = 0; k < 3; ++k) origin[k] = std::isfinite(minv[k]) ? std::floor(minv[k]) : 0.0;
    if (n > 0 && !(origin.array().abs() < 1e12).all()) origin.setZero();
  }
  if (origin_offset) *origin_offset = origin;
  if (far) rep->warnings.push_back("local origin subtracted: " + std::to_string(origin.x()) + " " +
                                   std::to_string(origin.y()) + " " + std::to_string(origin.z()));
  // Variable length records (54-byte header each) between the header and the point data: the
  // OGC WKT of LASF_Projection record 2112 is reported (rep->crs_wkt).
  {
    const size_t num_vlrs = LoadLe<uint32_t>(d + 100);
    size_t at = header_size;
    for (size_t k = 0; k < num_vlrs && at + 54 <= data_offset; ++k) {
      const size_t len = LoadLe<uint16_t>(d + at + 20);
      if (at + 54 + len > data_offset) {
        rep->warnings.push_back("VLR " + std::to_string(k) + " runs into the point data; ignored");
        break;
      }
      const bool projection = std::memcmp(d + at + 2, "LASF_Projection", 15) == 0 && d[at + 17] == 0;
      if (projection && LoadLe<uint16_t>(d + at + 18) == 2112) {
        const char* w = reinterpret_cast<const char*>(d + at + 54);
        rep->crs_wkt.assign(w, strnlen(w, len));
      }
      at += 54 + len;
    }
  }
  const bool has_gps = format == 1 || format >= 3;
  const bool new_layout = format >= 6;
  rep->fields_in_file = {"x", "y", "z", "intensity", "classification"};
  if (has_gps) rep->fields_in_file.push_back("gps_time");
  if (record_length > kMinRecordLength[format]) rep->skipped_fields.push_back("extra_bytes");
  PointCloud cloud;
  AllocateUninit(&cloud.points, static_cast<size_t>(n));
  AllocateUninit(&cloud.intensity, static_cast<size_t>(n));
  AllocateUninit(&cloud.label, static_cast<size_t>(n));
  if (has_gps) AllocateUninit(&cloud.timestamp, static_cast<size_t>(n));
  const uint8_t* p = d + data_offset;
  const double bx = offset[0] - origin[0], by = offset[1] - origin[1], bz = offset[2] - origin[2];
  for (size_t i = 0; i < n; ++i, p += record_length) {
    cloud.points[i] = Eigen::Vector3f(static_cast<float>(LoadLe<int32_t>(p) * scale[0] + bx),
                                      static_cast<float>(LoadLe<int32_t>(p + 4) * scale[1] + by),
                                      static_cast<float>(LoadLe<int32_t>(p + 8) * scale[2] + bz));
    cloud.intensity[i] = LoadLe<uint16_t>(p + 12);
    cloud.label[i] = AsprsToSemanticKitti(new_layout ? p[16] : (p[15] & 0x1F));
    if (has_gps) cloud.timestamp[i] = LoadLe<double>(p + (new_layout ? 22 : 20));
  }
  FinishCloud(&cloud, rep, opts);
  return cloud;
}

}  // namespace internal

Result<PointCloud> ParseLas(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report, Eigen::Vector3d* origin_offset) {
  return internal::ParseLasImpl(data, size, name, report, origin_offset, {});
}

Result<PointCloud> ReadLas(const std::string& path, ReadReport* report,
                           Eigen::Vector3d* origin_offset) {
  if (path.size() >= 4 && internal::Lower(path.substr(path.size() - 4)) == ".laz")
    return Status::Unsupported(path + ": LAZ is compressed and no Debian package provides a LAZ "
                               "decoder; convert with `pdal translate in.laz out.las` or "
                               "`las2las -i in.laz -o out.las`");
  MAPKEEP_ASSIGN_OR_RETURN(auto file, internal::MapFile(path));
  return internal::ParseLasImpl(file.data(), file.size(), path, report, origin_offset, {});
}

}  // namespace mapkeep::io
