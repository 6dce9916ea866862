#pragma once
// A ROS 2 recording as mapkeep reads it: topics and their CDR messages in log-time order,
// whatever the rosbag2 storage was (MCAP here in core/io/mcap.cpp; sqlite3 .db3 in the client,
// which may link SQLite: client/bag_db3.cpp), and the conversion of a recording to a session
// directory (points + poses interpolated at each cloud's stamp).

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/common/status.h"
#include "core/io/cdr.h"
#include "core/io/session.h"

namespace mapkeep::io::bag {

struct Topic {
  std::string name;  // "/ouster/points"
  std::string type;  // "sensor_msgs/msg/PointCloud2"
  std::string serialization = "cdr";
  size_t message_count = 0;
};

struct Message {
  uint32_t topic = 0;  // index into Bag::topics
  int64_t log_time_ns = 0;
  std::vector<uint8_t> data;  // serialized (CDR) bytes
};

struct Bag {
  std::string path;
  std::string storage;  // "mcap" or "sqlite3"
  std::vector<Topic> topics;
  std::vector<Message> messages;  // sorted by log_time_ns (stable)
  /// Index of `name` in topics, or -1.
  int FindTopic(const std::string& name) const;
  /// Sorts messages by log time (stable) and fills Topic::message_count.
  void Finish();
};

/// One message as a source streams it (data valid only during the callback).
struct MessageView {
  uint32_t topic = 0;  // index into MessageSource::topics()
  int64_t log_time_ns = 0;
  const uint8_t* data = nullptr;
  size_t size = 0;
};
using MessageFn = std::function<Status(const MessageView&)>;

/// A recording read in passes without holding its messages in memory (a recording of an hour
/// holds tens of GB of clouds): topics() with message counts are known up front; ForEach
/// streams the messages of the topics with wanted[i] set, in file order (rosbag2 writes in
/// receive order). An error returned by `fn` stops the pass and is returned.
class MessageSource {
 public:
  virtual ~MessageSource() = default;
  virtual const std::string& path() const = 0;
  virtual const std::string& storage() const = 0;
  virtual const std::vector<Topic>& topics() const = 0;
  virtual Status ForEach(const std::vector<bool>& wanted, const MessageFn& fn) const = 0;
  /// Index of `name` in topics(), or -1.
  int FindTopic(const std::string& name) const;
};

/// A MessageSource over a Bag held in memory.
class BagSource : public MessageSource {
 public:
  explicit BagSource(const Bag& bag) : bag_(bag) {}
  const std::string& path() const override { return bag_.path; }
  const std::string& storage() const override { return bag_.storage; }
  const std::vector<Topic>& topics() const override { return bag_.topics; }
  Status ForEach(const std::vector<bool>& wanted, const MessageFn& fn) const override;

 private:
  const Bag& bag_;
};

// ---- conversion to a session ----

struct ImportParams {
  std::string points_topic;  // "" = the only PointCloud2 topic
  std::string pose_topic;    // "" = the only Odometry / PoseStamped topic, else /tf with frame_pair
  /// "PARENT:CHILD": poses are T_PARENT_CHILD looked up through /tf (+ /tf_static) at each
  /// cloud's stamp; required when the bag has no Odometry/PoseStamped topic.
  std::string frame_pair;
  int every = 1;      // keep every N-th cloud (recordings at 10-20 Hz are dense)
  std::string robot;  // session.json "robot" ("" = the bag's directory name)
};

struct ImportReport {
  std::string points_topic, pose_topic;  // what was used ("/tf PARENT:CHILD" for tf)
  size_t clouds_in_bag = 0;
  size_t scans_written = 0;
  size_t points_written = 0;
  size_t dropped_non_finite = 0;
  bool has_ring = false, has_point_time = false;
  std::string sensor_frame;        // the clouds' frame_id
  bool extrinsic_from_tf = false;  // T_child_sensor came from /tf_static (else identity)
  std::vector<std::string> warnings;
};

/// The scans' pose source time window: a cloud gets a pose when its stamp lies between two
/// poses of the stream that are at most max(kMinPoseGapS, 5 x the median pose interval) apart
/// (a few dropped messages are bridged, a stalled odometry is not), or within one median
/// interval of the stream's first or last pose (clouds stamped at scan start often precede the
/// first odometry message by part of a sweep). The floor of 0.2 s is two sweeps of a 10 Hz
/// lidar: interpolating over more than that on a turning robot is no longer a pose.
inline constexpr double kMinPoseGapS = 0.2;

/// Writes a session directory at out_dir: scans/NNNNNN.pcd (binary: x y z intensity, plus `t`
/// float64 seconds relative to the stamp and `ring` uint16 when the clouds have them),
/// poses.txt (T_session_scan with the session frame = the pose stream's parent frame and the
/// scan frame = the cloud frame, via /tf_static when the pose child frame differs), times.txt
/// (seconds since the first kept cloud) and session.json (started_at = first cloud stamp, UTC).
/// Errors name the problem: no PointCloud2 topic, several candidates (listed), a cloud with no
/// pose within the window (with its stamp and the nearest poses), undecodable messages (topic,
/// index and byte offset). `progress` (optional) gets the fraction done.
/// Three passes over the source (poses and /tf, then the clouds one at a time), so memory
/// stays at one cloud plus the pose streams.
Status ImportToSession(const MessageSource& source, const ImportParams& params,
                       const std::string& out_dir, ImportReport* report,
                       const std::function<void(double)>& progress = nullptr);
Status ImportToSession(const Bag& bag, const ImportParams& params, const std::string& out_dir,
                       ImportReport* report, const std::function<void(double)>& progress = nullptr);

/// "2023-05-04T12:34:56.789012345Z" for nanoseconds since the epoch.
std::string IsoUtc(int64_t stamp_ns);

}  // namespace mapkeep::io::bag
