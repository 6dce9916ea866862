#pragma once
// Point-cloud file readers and writers. Every reader validates sizes against the file before
// allocating, returns a Status naming the file and what is wrong, and drops NaN/Inf points
// (counted in ReadReport) instead of returning them.
//
// Field mapping (files -> PointCloud): x y z; intensity | reflectivity | scalar_intensity ->
// intensity; label (uint32 SemanticKITTI: class = v & 0xFFFF, instance = v >> 16) or class /
// classification -> label; instance; confidence | score -> confidence; t | time | timestamp |
// gps_time -> timestamp (seconds; Ouster's uint64 ns are converted); change; first_seen;
// last_seen; scan_index (written by our writers). ring is NOT mapped (ignored). Unknown fields
// are skipped (listed in ReadReport::skipped_fields); when two file fields map to one cloud
// field (e.g. intensity and reflectivity) the first wins. Names are matched case-insensitively.
// 64-bit integer time fields are nanoseconds; float ones seconds. A uint32 `label` without an
// `instance` field also yields instance = v >> 16 (kept only when some instance is nonzero).
// x y z may be float or double (CloudCompare, Open3D). COUNT > 1 fields and PCD `_` padding
// are skipped.

#include <cstdint>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::io {

struct ReadReport {
  size_t points_in_file = 0;
  size_t dropped_non_finite = 0;
  std::vector<std::string> fields_in_file;   // names as written in the file
  std::vector<std::string> skipped_fields;   // present in the file, not mapped
  std::vector<std::string> warnings;
  std::string crs_wkt;  // LAS: the OGC WKT of the LASF_Projection VLR (record 2112), if any
};

enum class PcdEncoding { kAscii, kBinary, kBinaryCompressed };

// ---- generic, dispatching on the extension (.pcd .ply .bin .las .laz) ----
Result<PointCloud> ReadCloud(const std::string& path, ReadReport* report = nullptr);
/// .pcd (binary), .ply (binary little endian), .bin (KITTI x y z intensity).
Status WriteCloud(const std::string& path, const PointCloud& cloud);

// ---- PCD (ascii, binary, binary_compressed) ----
Result<PointCloud> ReadPcd(const std::string& path, ReadReport* report = nullptr);
Status WritePcd(const std::string& path, const PointCloud& cloud,
                PcdEncoding encoding = PcdEncoding::kBinary);
/// Parses from memory (for fuzzing and network payloads); `name` is used in messages.
Result<PointCloud> ParsePcd(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report = nullptr);

// ---- PLY (ascii, binary_little_endian, binary_big_endian; any property order) ----
Result<PointCloud> ReadPly(const std::string& path, ReadReport* report = nullptr);
Status WritePly(const std::string& path, const PointCloud& cloud, bool binary = true);
Result<PointCloud> ParsePly(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report = nullptr);

// ---- KITTI ----
/// float32 x y z intensity per point; size must be a multiple of 16.
Result<PointCloud> ReadKittiBin(const std::string& path, ReadReport* report = nullptr);
Status WriteKittiBin(const std::string& path, const PointCloud& cloud);
/// SemanticKITTI .label: uint32 per point; `expected_count` (if nonzero) must match.
Result<std::vector<uint32_t>> ReadLabelFile(const std::string& path, size_t expected_count = 0);
Status WriteLabelFile(const std::string& path, const std::vector<uint32_t>& labels);
/// KITTI poses: one 3x4 row-major matrix per line; rejects non-rigid matrices with the line.
Result<std::vector<Isometry3d>> ReadKittiPoses(const std::string& path);
Status WriteKittiPoses(const std::string& path, const std::vector<Isometry3d>& poses);

// ---- LAS 1.2-1.4, point formats 0-10 (scale/offset applied, classification -> label) ----
/// `origin_offset` (optional out): LAS coordinates are often georeferenced far from zero; the
/// reader subtracts a local origin (the header's min, rounded to 1 m) so float32 keeps mm
/// precision, and reports it here. .laz gives kUnsupported with a message saying why.
Result<PointCloud> ReadLas(const std::string& path, ReadReport* report = nullptr,
                           Eigen::Vector3d* origin_offset = nullptr);
/// ASPRS class -> SemanticKITTI: 2 ground -> terrain 72; 3/4/5 low/medium/high vegetation ->
/// vegetation 70; 6 building -> 50; 7 low noise and 18 high noise -> outlier 1; 9 water,
/// 10 rail, 20 ignored ground, 21 snow -> other-ground 49; 11 road surface -> road 40;
/// 13/14/16 wires, 17 bridge deck, 19 overhead structure -> other-structure 52;
/// 15 transmission tower -> pole 80; everything else (0, 1, 8, 12, 22+) -> unlabeled 0.
/// The local origin is subtracted only when the header bounds lie farther than 10 km from zero
/// (else origin_offset = 0). Intensity is the raw uint16; gps_time (formats 1, 3-10) ->
/// timestamp. Records longer than the format's size (extra bytes) are read by record length.
uint16_t AsprsToSemanticKitti(uint8_t asprs_class);
Result<PointCloud> ParseLas(const uint8_t* data, size_t size, const std::string& name,
                            ReadReport* report = nullptr, Eigen::Vector3d* origin_offset = nullptr);

/// LAS 1.4, point data record format 6 (30 bytes): X Y Z int32 with `scale_m` and an offset
/// at the cloud's minimum (floored to 1 m) plus `origin`, intensity (clamped to uint16),
/// classification from the SemanticKITTI label (SemanticKittiToAsprs), gps_time from the
/// timestamp. A non-empty crs_wkt is written as the OGC WKT VLR (LASF_Projection 2112) with the
/// header's WKT global-encoding bit set (LAS 1.4 R15, 2.5 and 2.6).
struct LasWriteOptions {
  std::string crs_wkt;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();  // added to every point (a local origin)
  double scale_m = 0.001;  // 1 mm: LiDAR maps are accurate to a few mm
};
Status WriteLas(const std::string& path, const PointCloud& cloud, const LasWriteOptions& options = {});
/// SemanticKITTI -> ASPRS: terrain 72 -> 2 ground; vegetation 70 / trunk 71 -> 5 high
/// vegetation; building 50 -> 6; outlier 1 -> 7 low noise; road 40, parking 44, sidewalk 48,
/// lane marking 60 -> 11 road surface; other-ground 49 -> 20 ignored ground; other-structure 52
/// -> 19 overhead structure; pole 80 -> 15 transmission tower; everything else (cars, people,
/// unlabeled) -> 1 unclassified. AsprsToSemanticKitti inverts 72 70 50 1 40 49 52 80 exactly.
uint8_t SemanticKittiToAsprs(uint16_t label);

/// Reads a whole file into memory with a size limit; clear errors for missing/unreadable.
Result<std::vector<uint8_t>> ReadFileBytes(const std::string& path,
                                           size_t max_bytes = size_t{64} << 30);
/// Writes via temp file + fsync + rename (never leaves a half-written file at `path`).
Status WriteFileAtomic(const std::string& path, const void* data, size_t size);

}  // namespace mapkeep::io
