#pragma once
// Decoders for the ROS 2 messages a robot records (CDR, as rosbag2 stores them):
// sensor_msgs/msg/PointCloud2, nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped and
// tf2_msgs/msg/TFMessage.
//
// Encoding (OMG XTypes 1.3, 7.4.3.5 and DDS-RTPS 10.2): a 4-byte encapsulation header
// {0x00, kind, options[2]}, then the message as plain CDR (XCDR1). Kind 0x01 = CDR_LE is read;
// 0x00 = CDR_BE and the XCDR2 kinds (0x06-0x0b) are refused with a message saying so. Each
// primitive is aligned to its own size (8 for 64-bit) relative to the byte after the header;
// strings are uint32 length (with the NUL) + bytes; sequences uint32 count + elements.
// Every read is bounds-checked: truncated or inconsistent bytes give InvalidArgument naming
// `where` and the byte offset, never a crash or an allocation larger than the message.

#include <cstdint>
#include <string>
#include <vector>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::io::ros {

/// A stamped rigid transform T_parent_child (Odometry: T_{header.frame_id}_{child_frame_id};
/// PoseStamped: T_{header.frame_id}_{pose}, child_frame_id empty).
struct StampedTransform {
  int64_t stamp_ns = 0;  // header.stamp, nanoseconds since the epoch
  std::string parent_frame;
  std::string child_frame;
  Isometry3d T_parent_child = Isometry3d::Identity();
};

/// A PointCloud2 as a mapkeep cloud. Field mapping as in cloud_io.h (x y z, intensity |
/// reflectivity, t | time | timestamp -> timestamp); integer time fields are nanoseconds and
/// become seconds, float ones are seconds; both stay as the driver wrote them (usually relative
/// to header.stamp). `ring` (any integer type) is kept beside the cloud. Organised clouds
/// (height > 1) are read row by row with row_step; NaN/Inf points (the holes of an organised
/// cloud) are dropped, with their ring entries.
struct CloudMessage {
  int64_t stamp_ns = 0;
  std::string frame_id;
  uint32_t height = 0, width = 0;
  PointCloud cloud;                 // sensor frame (frame_id)
  std::vector<uint16_t> ring;       // empty unless the message has a ring field
  std::vector<std::string> fields;  // the message's field names, in order
  size_t dropped_non_finite = 0;
};

Result<CloudMessage> DecodePointCloud2(const uint8_t* data, size_t size, const std::string& where);
Result<StampedTransform> DecodeOdometry(const uint8_t* data, size_t size, const std::string& where);
Result<StampedTransform> DecodePoseStamped(const uint8_t* data, size_t size,
                                           const std::string& where);
Result<std::vector<StampedTransform>> DecodeTfMessage(const uint8_t* data, size_t size,
                                                      const std::string& where);

inline constexpr const char* kPointCloud2Type = "sensor_msgs/msg/PointCloud2";
inline constexpr const char* kOdometryType = "nav_msgs/msg/Odometry";
inline constexpr const char* kPoseStampedType = "geometry_msgs/msg/PoseStamped";
inline constexpr const char* kTfMessageType = "tf2_msgs/msg/TFMessage";

}  // namespace mapkeep::io::ros
