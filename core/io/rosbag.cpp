// A ROS 2 recording -> a session directory (rosbag.h).

#include "core/io/rosbag.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>

#include "core/io/io_internal.h"

namespace mapkeep::io::bag {
namespace {

namespace fs = std::filesystem;
using ros::StampedTransform;

bool IsPoseType(const std::string& type) {
  return type == ros::kOdometryType || type == ros::kPoseStampedType;
}

// a at fraction s in [0, 1] towards b (slerp for the rotation, lerp for the translation).
Isometry3d Interpolate(const Isometry3d& a, const Isometry3d& b, double s) {
  const Eigen::Quaterniond qa(a.linear()), qb(b.linear());
  Isometry3d T = Isometry3d::Identity();
  T.linear() = qa.slerp(s, qb).toRotationMatrix();
  T.translation() = (1.0 - s) * a.translation() + s * b.translation();
  return T;
}

std::string Seconds(int64_t ns) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.6f", static_cast<double>(ns) * 1e-9);
  return buf;
}

// A time series of one transform with the interpolation window of rosbag.h.
class PoseSeries {
 public:
  void Add(int64_t t, const Isometry3d& T) { samples_.push_back({t, T}); }
  bool empty() const { return samples_.empty(); }
  size_t size() const { return samples_.size(); }

  void Finish() {
    std::stable_sort(samples_.begin(), samples_.end(),
                     [](const auto& a, const auto& b) { return a.t < b.t; });
    std::vector<int64_t> gaps;
    for (size_t i = 1; i < samples_.size(); ++i) gaps.push_back(samples_[i].t - samples_[i - 1].t);
    if (!gaps.empty()) {
      std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
      median_gap_ns_ = gaps[gaps.size() / 2];
    }
    max_gap_ns_ = std::max<int64_t>(static_cast<int64_t>(kMinPoseGapS * 1e9), 5 * median_gap_ns_);
  }

  // T at t, or an error message (empty optional + *why).
  std::optional<Isometry3d> At(int64_t t, std::string* why) const {
    if (samples_.empty()) {
      *why = "the pose stream is empty";
      return std::nullopt;
    }
    const auto it = std::lower_bound(samples_.begin(), samples_.end(), t,
                                     [](const auto& s, int64_t v) { return s.t < v; });
    if (it != samples_.end() && it->t == t) return it->T;
    if (it == samples_.begin() || it == samples_.end()) {
      const auto& edge = it == samples_.begin() ? samples_.front() : samples_.back();
      if (std::llabs(edge.t - t) <= std::max<int64_t>(median_gap_ns_, 0) && samples_.size() > 1)
        return edge.T;
      *why = "stamp " + Seconds(t) + " s lies outside the pose stream [" +
             Seconds(samples_.front().t) + ", " + Seconds(samples_.back().t) + "] s";
      return std::nullopt;
    }
    const auto& b = *it;
    const auto& a = *(it - 1);
    if (b.t - a.t > max_gap_ns_) {
      *why = "the nearest poses (" + Seconds(a.t) + " s and " + Seconds(b.t) + " s) are " +
             Seconds(b.t - a.t) + " s apart, more than the interpolation window of " +
             Seconds(max_gap_ns_) + " s";
      return std::nullopt;
    }
    return Interpolate(a.T, b.T, static_cast<double>(t - a.t) / static_cast<double>(b.t - a.t));
  }

 private:
  struct Sample {
    int64_t t;
    Isometry3d T;
  };
  std::vector<Sample> samples_;
  int64_t median_gap_ns_ = 0;
  int64_t max_gap_ns_ = 0;
};

// The transform tree of /tf and /tf_static: each child frame has one parent edge, static
// (latest wins) or a time series.
class TfTree {
 public:
  void Add(const StampedTransform& t, bool is_static) {
    Edge& e = edges_[t.child_frame];
    e.parent = t.parent_frame;
    if (is_static) {
      e.is_static = true;
      e.static_T = t.T_parent_child;
    } else {
      e.series.Add(t.stamp_ns, t.T_parent_child);
    }
  }
  void Finish() {
    for (auto& [k, e] : edges_) e.series.Finish();
  }
  bool Knows(const std::string& frame) const {
    if (edges_.count(frame)) return true;
    for (const auto& [k, e] : edges_)
      if (e.parent == frame) return true;
    return false;
  }

  // T_target_source at time t.
  std::optional<Isometry3d> Lookup(const std::string& target, const std::string& source, int64_t t,
                                   bool static_only, std::string* why) const {
    // T_frame_source for `source` and its ancestors (climbing stops at an edge that is not
    // available, e.g. a dynamic edge when static_only, or one outside its time window), then a
    // walk up from `target` to the first frame of that set.
    std::map<std::string, Isometry3d> up;
    Isometry3d T = Isometry3d::Identity();
    std::string f = source;
    up[f] = T;
    std::string blocked;
    for (int depth = 0; depth < 64 && f != target; ++depth) {
      auto it = edges_.find(f);
      if (it == edges_.end()) break;
      std::string w;
      std::optional<Isometry3d> e = EdgeAt(it->second, t, static_only, f, &w);
      if (!e) {
        blocked = w;
        break;
      }
      T = *e * T;
      f = it->second.parent;
      if (up.count(f)) break;  // a cycle
      up[f] = T;
    }
    Isometry3d T_target_f = Isometry3d::Identity();
    f = target;
    for (int depth = 0; depth < 64; ++depth) {
      auto hit = up.find(f);
      if (hit != up.end()) return T_target_f * hit->second;
      auto it = edges_.find(f);
      if (it == edges_.end()) break;
      std::string w;
      std::optional<Isometry3d> e = EdgeAt(it->second, t, static_only, f, &w);
      if (!e) {
        if (blocked.empty()) blocked = w;
        break;
      }
      T_target_f = T_target_f * e->inverse();
      f = it->second.parent;
    }
    if (!blocked.empty()) {
      *why = blocked;
      return std::nullopt;
    }
    *why = "no transform chain from '" + source + "' to '" + target + "' in /tf" +
           (static_only ? "_static" : " and /tf_static");
    return std::nullopt;
  }

 private:
  struct Edge {
    std::string parent;
    bool is_static = false;
    Isometry3d static_T = Isometry3d::Identity();
    PoseSeries series;
  };
  std::optional<Isometry3d> EdgeAt(const Edge& e, int64_t t, bool static_only,
                                   const std::string& child, std::string* why) const {
    if (e.is_static) return e.static_T;
    if (static_only) {
      *why = "'" + e.parent + "' -> '" + child + "' is only in /tf (not static)";
      return std::nullopt;
    }
    std::string w;
    auto T = e.series.At(t, &w);
    if (!T) *why = "/tf '" + e.parent + "' -> '" + child + "': " + w;
    return T;
  }
  std::map<std::string, Edge> edges_;
};

std::string ListTopics(const MessageSource& bag, bool (*pred)(const std::string&)) {
  std::string s;
  for (const auto& t : bag.topics())
    if (pred(t.type))
      s += "\n  " + t.name + " (" + t.type + ", " + std::to_string(t.message_count) + " messages)";
  return s;
}

// Binary PCD of one scan: x y z intensity float32, then t float64 and ring uint16 when present.
Status WriteScanPcd(const std::string& path, const ros::CloudMessage& m) {
  const PointCloud& c = m.cloud;
  const bool has_t = c.has_timestamp(), has_ring = !m.ring.empty();
  std::string header =
      "# .PCD v0.7 - written by mapkeep import-bag\nVERSION 0.7\nFIELDS x y z intensity";
  std::string size = "SIZE 4 4 4 4", type = "TYPE F F F F", count = "COUNT 1 1 1 1";
  size_t rec = 16;
  if (has_t) header += " t", size += " 8", type += " F", count += " 1", rec += 8;
  if (has_ring) header += " ring", size += " 2", type += " U", count += " 1", rec += 2;
  header += "\n" + size + "\n" + type + "\n" + count + "\nWIDTH " + std::to_string(c.size()) +
            "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " + std::to_string(c.size()) +
            "\nDATA binary\n";
  internal::ByteWriter out;
  out.bytes.reserve(header.size() + rec * c.size());
  out.Append(header);
  uint8_t p[32];
  for (size_t i = 0; i < c.size(); ++i) {
    std::memcpy(p, c.points[i].data(), 12);
    const float in = c.has_intensity() ? c.intensity[i] : 0.0f;
    std::memcpy(p + 12, &in, 4);
    size_t o = 16;
    if (has_t) {
      std::memcpy(p + o, &c.timestamp[i], 8);
      o += 8;
    }
    if (has_ring) std::memcpy(p + o, &m.ring[i], 2);
    out.Append(p, rec);
  }
  return WriteFileAtomic(path, out.bytes.data(), out.bytes.size());
}

}  // namespace

int Bag::FindTopic(const std::string& name) const {
  for (size_t i = 0; i < topics.size(); ++i)
    if (topics[i].name == name) return static_cast<int>(i);
  return -1;
}

void Bag::Finish() {
  std::stable_sort(messages.begin(), messages.end(), [](const Message& a, const Message& b) {
    return a.log_time_ns < b.log_time_ns;
  });
  for (auto& t : topics) t.message_count = 0;
  for (const auto& m : messages)
    if (m.topic < topics.size()) ++topics[m.topic].message_count;
}

std::string IsoUtc(int64_t stamp_ns) {
  int64_t sec = stamp_ns >= 0 ? stamp_ns / 1000000000 : -((-stamp_ns + 999999999) / 1000000000);
  const int64_t frac = stamp_ns - sec * 1000000000;
  const std::time_t tt = static_cast<std::time_t>(sec);
  std::tm tm{};
  gmtime_r(&tt, &tm);
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%09lldZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec,
                static_cast<long long>(frac));
  return buf;
}

int MessageSource::FindTopic(const std::string& name) const {
  const auto& t = topics();
  for (size_t i = 0; i < t.size(); ++i)
    if (t[i].name == name) return static_cast<int>(i);
  return -1;
}

Status BagSource::ForEach(const std::vector<bool>& wanted, const MessageFn& fn) const {
  for (const auto& m : bag_.messages) {
    if (m.topic >= wanted.size() || !wanted[m.topic]) continue;
    MAPKEEP_RETURN_IF_ERROR(fn(MessageView{m.topic, m.log_time_ns, m.data.data(), m.data.size()}));
  }
  return Status::Ok();
}

Status ImportToSession(const Bag& bag, const ImportParams& params, const std::string& out_dir,
                       ImportReport* report, const std::function<void(double)>& progress) {
  return ImportToSession(BagSource(bag), params, out_dir, report, progress);
}

Status ImportToSession(const MessageSource& src, const ImportParams& params,
                       const std::string& out_dir, ImportReport* report,
                       const std::function<void(double)>& progress) {
  struct Names {  // what the checks below print
    const MessageSource& s;
    const std::string& path;
    const std::vector<Topic>& topics;
    int FindTopic(const std::string& n) const { return s.FindTopic(n); }
  } bag{src, src.path(), src.topics()};
  ImportReport local;
  ImportReport& rep = report ? *report : local;
  rep = ImportReport{};
  if (params.every < 1)
    return Status::InvalidArgument("--every must be at least 1 (got " +
                                   std::to_string(params.every) + ")");
  // ---- the point topic ----
  int points = -1;
  if (!params.points_topic.empty()) {
    points = bag.FindTopic(params.points_topic);
    if (points < 0)
      return Status::InvalidArgument(bag.path + ": no topic '" + params.points_topic + "'");
    if (bag.topics[points].type != ros::kPointCloud2Type)
      return Status::InvalidArgument(bag.path + ": topic '" + params.points_topic + "' is " +
                                     bag.topics[points].type + ", not " + ros::kPointCloud2Type);
  } else {
    std::vector<int> clouds;
    for (size_t i = 0; i < bag.topics.size(); ++i)
      if (bag.topics[i].type == ros::kPointCloud2Type) clouds.push_back(static_cast<int>(i));
    if (clouds.empty())
      return Status::InvalidArgument(bag.path + ": no sensor_msgs/msg/PointCloud2 topic (topics:" +
                                     ListTopics(src, [](const std::string&) { return true; }) +
                                     ")");
    if (clouds.size() > 1)
      return Status::InvalidArgument(
          bag.path + ": several PointCloud2 topics; choose one with --points-topic:" +
          ListTopics(src, [](const std::string& t) { return t == ros::kPointCloud2Type; }));
    points = clouds[0];
  }
  rep.points_topic = bag.topics[points].name;
  for (const auto& t : bag.topics)
    if (&t == &bag.topics[points] && t.serialization != "cdr")
      return Status::Unsupported(bag.path + ": topic '" + t.name + "' is serialized as '" +
                                 t.serialization + "' (only cdr is read)");

  // ---- the pose source ----
  int pose = -1;
  std::string parent, child;
  if (!params.frame_pair.empty()) {
    const size_t colon = params.frame_pair.find(':');
    if (colon == std::string::npos || colon == 0 || colon + 1 == params.frame_pair.size())
      return Status::InvalidArgument("--frame-pair must be PARENT:CHILD (got '" +
                                     params.frame_pair + "')");
    parent = params.frame_pair.substr(0, colon);
    child = params.frame_pair.substr(colon + 1);
  }
  if (!params.pose_topic.empty()) {
    pose = bag.FindTopic(params.pose_topic);
    if (pose < 0)
      return Status::InvalidArgument(bag.path + ": no topic '" + params.pose_topic + "'");
    const std::string& ty = bag.topics[pose].type;
    if (!IsPoseType(ty) && ty != ros::kTfMessageType)
      return Status::InvalidArgument(bag.path + ": topic '" + params.pose_topic + "' is " + ty +
                                     ", not Odometry, PoseStamped or TFMessage");
    if (ty == ros::kTfMessageType && parent.empty())
      return Status::InvalidArgument(bag.path + ": poses from '" + params.pose_topic +
                                     "' (TFMessage) need --frame-pair PARENT:CHILD");
  } else if (parent.empty()) {
    std::vector<int> cands;
    for (size_t i = 0; i < bag.topics.size(); ++i)
      if (IsPoseType(bag.topics[i].type)) cands.push_back(static_cast<int>(i));
    if (cands.size() != 1) {
      std::string tf = bag.FindTopic("/tf") >= 0
                           ? "\n  /tf with --frame-pair PARENT:CHILD (e.g. odom:base_link)"
                           : "";
      return Status::InvalidArgument(
          bag.path +
          (cands.empty() ? ": no nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped topic"
                         : ": several pose topics") +
          "; choose the pose source with --pose-topic or --frame-pair:" +
          ListTopics(src, [](const std::string& t) { return IsPoseType(t); }) + tf);
    }
    pose = cands[0];
  }

  // ---- pass 1: the pose stream and the tf tree ----
  TfTree tf;
  PoseSeries series;
  std::string series_parent, series_child;
  const int tf_topic = bag.FindTopic("/tf"), tf_static_topic = bag.FindTopic("/tf_static");
  const bool pose_is_tf = pose < 0 || bag.topics[pose].type == ros::kTfMessageType;
  std::vector<bool> wanted(bag.topics.size(), false);
  for (int t : {tf_topic, tf_static_topic, pose})
    if (t >= 0) wanted[static_cast<size_t>(t)] = true;
  std::vector<size_t> seen(bag.topics.size(), 0);
  MAPKEEP_RETURN_IF_ERROR(src.ForEach(wanted, [&](const MessageView& m) -> Status {
    const int t = static_cast<int>(m.topic);
    const std::string where =
        bag.path + ": " + bag.topics[m.topic].name + " message " + std::to_string(seen[m.topic]++);
    if (t == tf_topic || t == tf_static_topic || (pose_is_tf && t == pose)) {
      if (bag.topics[m.topic].type != ros::kTfMessageType) return Status::Ok();
      MAPKEEP_ASSIGN_OR_RETURN(auto ts, ros::DecodeTfMessage(m.data, m.size, where));
      for (const auto& x : ts) tf.Add(x, t == tf_static_topic);
    } else if (t == pose) {
      Result<StampedTransform> st = bag.topics[m.topic].type == ros::kOdometryType
                                        ? ros::DecodeOdometry(m.data, m.size, where)
                                        : ros::DecodePoseStamped(m.data, m.size, where);
      if (!st.ok()) return st.status();
      series.Add(st->stamp_ns, st->T_parent_child);
      if (series_parent.empty()) series_parent = st->parent_frame, series_child = st->child_frame;
    }
    return Status::Ok();
  }));
  tf.Finish();
  series.Finish();
  if (pose_is_tf) {
    if (!tf.Knows(parent) || !tf.Knows(child))
      return Status::InvalidArgument(bag.path + ": --frame-pair " + params.frame_pair +
                                     ": frame '" + (tf.Knows(parent) ? child : parent) +
                                     "' does not appear in /tf or /tf_static");
    rep.pose_topic = "/tf " + parent + ":" + child;
  } else {
    if (series.empty())
      return Status::InvalidArgument(bag.path + ": pose topic '" + bag.topics[pose].name +
                                     "' has no messages");
    rep.pose_topic = bag.topics[pose].name;
    parent = series_parent;
    child = series_child;
  }

  // ---- pass 2: clouds -> scans ----
  std::error_code ec;
  fs::create_directories(out_dir + "/scans", ec);
  if (ec) return Status::IoError(out_dir + ": cannot create scans/: " + ec.message());
  std::vector<Isometry3d> poses;
  std::vector<double> times;
  int64_t first_stamp = 0;
  std::optional<Isometry3d> T_child_sensor;
  size_t cloud_index = 0;
  std::vector<bool> want_points(bag.topics.size(), false);
  want_points[static_cast<size_t>(points)] = true;
  const size_t total_clouds = std::max<size_t>(1, bag.topics[points].message_count);
  MAPKEEP_RETURN_IF_ERROR(src.ForEach(want_points, [&](const MessageView& m) -> Status {
    const size_t this_cloud = cloud_index++;
    ++rep.clouds_in_bag;
    if (this_cloud % static_cast<size_t>(params.every) != 0) return Status::Ok();
    const std::string where =
        bag.path + ": " + rep.points_topic + " message " + std::to_string(this_cloud);
    MAPKEEP_ASSIGN_OR_RETURN(ros::CloudMessage cm, ros::DecodePointCloud2(m.data, m.size, where));
    // T_parent_child at the cloud's stamp.
    std::string why;
    std::optional<Isometry3d> T_pc = pose_is_tf ? tf.Lookup(parent, child, cm.stamp_ns, false, &why)
                                                : series.At(cm.stamp_ns, &why);
    if (!T_pc)
      return Status::InvalidArgument(where +
                                     ": no pose within the interpolation window for the cloud "
                                     "stamped " +
                                     Seconds(cm.stamp_ns) + " s (" + rep.pose_topic + "): " + why);
    if (!T_child_sensor) {
      rep.sensor_frame = cm.frame_id;
      if (cm.frame_id.empty() || cm.frame_id == child || child.empty()) {
        T_child_sensor = Isometry3d::Identity();
      } else {
        std::string w;
        // The extrinsic is static by nature; a moving lidar (in /tf) is looked up per cloud below.
        T_child_sensor = tf.Lookup(child, cm.frame_id, cm.stamp_ns, true, &w);
        if (T_child_sensor) {
          rep.extrinsic_from_tf = true;
        } else {
          T_child_sensor = Isometry3d::Identity();
          rep.warnings.push_back("no /tf_static chain from '" + child + "' to the cloud frame '" +
                                 cm.frame_id + "' (" + w + "); the clouds are taken as given in '" +
                                 child + "'");
        }
      }
      first_stamp = cm.stamp_ns;
    }
    char stem[32];
    std::snprintf(stem, sizeof(stem), "%06zu", poses.size());
    MAPKEEP_RETURN_IF_ERROR(WriteScanPcd(out_dir + "/scans/" + stem + ".pcd", cm));
    poses.push_back(*T_pc * *T_child_sensor);
    times.push_back(static_cast<double>(cm.stamp_ns - first_stamp) * 1e-9);
    rep.points_written += cm.cloud.size();
    rep.dropped_non_finite += cm.dropped_non_finite;
    rep.has_ring |= !cm.ring.empty();
    rep.has_point_time |= cm.cloud.has_timestamp();
    if (progress) progress(static_cast<double>(cloud_index) / static_cast<double>(total_clouds));
    return Status::Ok();
  }));
  if (poses.empty())
    return Status::InvalidArgument(bag.path + ": topic '" + rep.points_topic + "' has no messages");
  rep.scans_written = poses.size();
  MAPKEEP_RETURN_IF_ERROR(WriteKittiPoses(out_dir + "/poses.txt", poses));
  std::string text;
  char buf[40];
  for (double t : times) {
    std::snprintf(buf, sizeof(buf), "%.9f\n", t);
    text += buf;
  }
  MAPKEEP_RETURN_IF_ERROR(WriteFileAtomic(out_dir + "/times.txt", text.data(), text.size()));
  SessionMeta meta;
  meta.robot = params.robot.empty() ? fs::path(bag.path).filename().string() : params.robot;
  meta.started_at = IsoUtc(first_stamp);
  nlohmann::json source = {{"bag", bag.path},
                           {"storage", src.storage()},
                           {"points_topic", rep.points_topic},
                           {"pose_topic", rep.pose_topic},
                           {"session_frame", parent},
                           {"sensor_frame", rep.sensor_frame}};
  meta.extra_json = nlohmann::json{{"source", source}}.dump(
      -1, ' ', false, nlohmann::json::error_handler_t::replace);
  return WriteSessionJson(out_dir + "/session.json", meta);
}

}  // namespace mapkeep::io::bag
