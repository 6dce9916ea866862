#pragma once
// A test double that records ROS 2 bags the way rosbag2 does, to test the readers against
// bytes built independently of them: a CDR (XCDR1 LE) serializer for the four message types,
// an MCAP writer (chunked with zstd / lz4 / none, or unchunked; Message Index, Chunk Index and
// Statistics in the summary optional) and a rosbag2 sqlite3 writer (schema versions 1-4).

#include <Eigen/Geometry>
#include <cstdint>
#include <string>
#include <vector>

namespace mapkeep::testing::bag {

// ---- CDR ----
class CdrWriter {
 public:
  CdrWriter();  // writes the CDR_LE encapsulation header
  template <typename T>
  void Put(T v) {
    Align(sizeof(T));
    const auto* p = reinterpret_cast<const uint8_t*>(&v);
    bytes.insert(bytes.end(), p, p + sizeof(T));
  }
  void String(const std::string& s);
  void Align(size_t a);
  void Raw(const uint8_t* p, size_t n) { bytes.insert(bytes.end(), p, p + n); }
  void Header(int64_t stamp_ns, const std::string& frame);
  void Pose(const Eigen::Isometry3d& T);
  std::vector<uint8_t> bytes;
};

struct PointField {
  std::string name;
  uint32_t offset;
  uint8_t datatype;  // 1..8 as sensor_msgs/PointField
  uint32_t count = 1;
};

/// A PointCloud2 from raw point records (point_step bytes each, row_step = width * point_step
/// + row_padding).
std::vector<uint8_t> PointCloud2(int64_t stamp_ns, const std::string& frame, uint32_t height,
                                 uint32_t width, const std::vector<PointField>& fields,
                                 uint32_t point_step, const std::vector<uint8_t>& records,
                                 uint32_t row_padding = 0);
/// The common layout x y z intensity float32 (+ t uint32 ns at 16, ring uint16 at 20 when
/// `extras`), point_step 24 (or 16).
std::vector<uint8_t> SimpleCloud(int64_t stamp_ns, const std::string& frame,
                                 const std::vector<Eigen::Vector4f>& xyzi, bool extras);
std::vector<uint8_t> Odometry(int64_t stamp_ns, const std::string& parent, const std::string& child,
                              const Eigen::Isometry3d& T);
std::vector<uint8_t> PoseStamped(int64_t stamp_ns, const std::string& frame,
                                 const Eigen::Isometry3d& T);
struct Tf {
  int64_t stamp_ns;
  std::string parent, child;
  Eigen::Isometry3d T;
};
std::vector<uint8_t> TfMessage(const std::vector<Tf>& transforms);

// ---- recordings ----
struct Msg {
  std::string topic, type;
  int64_t log_time_ns;
  std::vector<uint8_t> data;
};

struct McapOptions {
  std::string compression = "zstd";  // "zstd", "lz4", "" (none)
  bool chunked = true;
  size_t chunk_messages = 4;  // messages per chunk
  bool summary = true;        // Schema/Channel/Chunk Index/Statistics after Data End
  bool crc = true;            // chunk and data-section CRCs
};
std::vector<uint8_t> WriteMcap(const std::vector<Msg>& msgs, const McapOptions& o = {});

/// A rosbag2 sqlite3 .db3 of `schema_version` (1-4) at path.
void WriteDb3(const std::string& path, const std::vector<Msg>& msgs, int schema_version = 3);
/// metadata.yaml of a bag directory with one file.
void WriteMetadataYaml(const std::string& dir, const std::string& storage, const std::string& file);

/// A robot drive: Odometry (odom -> base_link) at 50 Hz on a path with constant velocity and
/// yaw rate (so linear/slerp interpolation is exact), PointCloud2 clouds in base_link at 10 Hz
/// stamped between odometry messages (5 ms after one). `truth` gets the clouds (x y z
/// intensity), their stamps and T_odom_base at each stamp.
struct Truth {
  std::vector<std::vector<Eigen::Vector4f>> clouds;
  std::vector<int64_t> stamps_ns;
  std::vector<Eigen::Isometry3d> T_odom_base;
};
inline constexpr int64_t kT0 = 1700000000000000000;  // 2023-11-14T22:13:20Z
Eigen::Isometry3d DrivePose(double t_s);
std::vector<Msg> MakeDrive(int clouds, int points, uint32_t seed, Truth* truth,
                           bool point_extras = false);

/// The record offsets of an MCAP file (opcode, offset, length) at the top level.
struct RecordSpan {
  uint8_t op;
  size_t offset, length;
};
std::vector<RecordSpan> McapRecords(const std::vector<uint8_t>& file);

}  // namespace mapkeep::testing::bag
